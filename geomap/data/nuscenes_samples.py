"""nuScenes keyframes -> :class:`~geomap.data.samples.CameraSample` (six cameras + map frame).

Reads the dataset's JSON tables directly from ``<dataroot>/<version>/`` (``scene``, ``log``,
``sample``, ``sample_data``, ``calibrated_sensor``, ``sensor``, ``ego_pose``), so the
nuscenes-devkit is not needed; a devkit ``NuScenes`` object can be passed instead (its tables
are the same lists of records). The map expansion is ``<dataroot>/maps/expansion/<location>.json``
(:func:`geomap.data.nuscenes.load_nuscenes_map`).

Per keyframe ``sample``: the six ``CAM_*`` key-frame ``sample_data`` (image file, width,
height), their ``calibrated_sensor`` (``camera_intrinsic``; ``rotation [w, x, y, z]`` and
``translation``: sensor -> ego) and ``ego_pose`` (ego -> global at the camera's timestamp).
The sample's ego frame is the **level** ego pose of the ``LIDAR_TOP`` key frame (the
sample's timestamp; ``CAM_FRONT`` when there is no lidar record), position and yaw only, as
:func:`~geomap.data.nuscenes.pose_from_record` uses for the map: camera ``c`` maps to it by
``A @ inv(level(E_ref)) @ E_c @ S_c`` with ``A`` the axis change to geomap (x right, y forward).
The map frame is extracted at the same pose, so images and ground truth share one frame.
The ``LIDAR_TOP`` key frame (and ``lidar_sweeps - 1`` sweeps before it, along ``prev``) is
referenced in the sample's ``lidar`` record by the same chain
(:func:`~geomap.data.lidar.nuscenes_sweep_record`); the files are read when used.
(MapTR centres its map on the lidar, about 0.94 m ahead of this ego origin.)

Splits are MapTR's (the nuscenes-devkit's split lists, by scene name): ``train``/``val`` of
``v1.0-trainval`` (700/150 scenes) and ``mini_train``/``mini_val`` of ``v1.0-mini``
(8/2 scenes); ``--split train|val`` of ``v1.0-mini`` means ``mini_train|mini_val``. The lists
ship as data in ``geomap/data/splits``.

>>> len(split_scenes("v1.0-mini", "val")), split_scenes("v1.0-trainval", "train")[:2]
(2, ['scene-0001', 'scene-0002'])
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .._io import read_json
from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .nuscenes import load_nuscenes_map, nuscenes_frame, pose_from_record
from .samples import CameraSample, se3

__all__ = ["NUSCENES_TABLES", "split_scenes", "load_nuscenes_tables", "nuscenes_samples"]

NUSCENES_TABLES = ("scene", "log", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose")
"""The JSON tables read from ``<dataroot>/<version>/``."""

_SPLITS_DIR = Path(__file__).resolve().parent / "splits"
_SPLIT_FILES = {"train": "nuscenes_train.txt", "val": "nuscenes_val.txt", "mini_train": "nuscenes_mini_train.txt",
                "mini_val": "nuscenes_mini_val.txt"}
_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def split_scenes(version: str, split: str) -> list[str]:
    """Scene names of a MapTR split (see the module docstring).

    Args:
        version: ``v1.0-mini`` or ``v1.0-trainval``.
        split: ``train``, ``val``, ``mini_train``, ``mini_val`` or ``all`` (every scene: ``[]``
            is returned and means no filter).

    Returns:
        The scene names (``scene.name``).

    Example:
        >>> split_scenes("v1.0-mini", "train")[:3], len(split_scenes("v1.0-trainval", "val"))
        (['scene-0061', 'scene-0553', 'scene-0655'], 150)
    """
    if split == "all":
        return []
    if version == "v1.0-mini" and split in ("train", "val"):
        split = "mini_" + split
    if split not in _SPLIT_FILES:
        raise ValueError(f"split: expected one of {['all', *_SPLIT_FILES]}, got {split!r}")
    if version not in ("v1.0-mini", "v1.0-trainval"):
        raise ValueError(f"version: expected 'v1.0-mini' or 'v1.0-trainval' for split {split!r}, got {version!r}")
    return (_SPLITS_DIR / _SPLIT_FILES[split]).read_text().split()


def load_nuscenes_tables(dataroot, version: str = "v1.0-mini") -> dict:
    """The tables :data:`NUSCENES_TABLES` of ``<dataroot>/<version>/`` as ``{name: [records]}``.

    Args:
        dataroot: the nuScenes root folder, or a devkit ``NuScenes`` object.
        version: the table folder.

    Raises:
        FileNotFoundError: a table file is missing (named in the message).
        ValueError: a table is not a JSON list (named in the message).

    Example:
        >>> load_nuscenes_tables("/no/nuscenes")
        Traceback (most recent call last):
        ...
        FileNotFoundError: nuScenes table folder not found: /no/nuscenes/v1.0-mini (dataroot /no/nuscenes, version v1.0-mini)
    """
    if not isinstance(dataroot, (str, Path)):  # a devkit NuScenes
        return {name: list(getattr(dataroot, name)) for name in NUSCENES_TABLES}
    folder = Path(dataroot) / version
    if not folder.is_dir():
        raise FileNotFoundError(f"nuScenes table folder not found: {folder} (dataroot {dataroot}, version {version})")
    out = {}
    for name in NUSCENES_TABLES:
        path = folder / f"{name}.json"
        tab = read_json(path, "nuScenes table")
        if not isinstance(tab, list):
            raise ValueError(f"{path}: expected a JSON list of records, got {type(tab).__name__}")
        out[name] = tab
    return out


def _index(tables, name):
    return {r["token"]: r for r in tables[name]}


def _keyframes(tables) -> dict:
    """``{sample_token: {channel: sample_data}}`` of the key frames."""
    calib, sensor = _index(tables, "calibrated_sensor"), _index(tables, "sensor")
    out: dict = {}
    for sd in tables["sample_data"]:
        if not sd.get("is_key_frame", False):
            continue
        try:
            channel = sensor[calib[sd["calibrated_sensor_token"]]["sensor_token"]]["channel"]
        except KeyError as e:
            raise ValueError(f"sample_data {sd.get('token')!r}: dangling token {e}") from None
        out.setdefault(sd["sample_token"], {})[channel] = sd
    return out


def _camera(sd, calib, poses, ref_inv, root, where):
    """(path, (h, w), K, cam_to_ego) of one camera's sample_data."""
    from ..bev.rig import av2_to_geomap

    cs = calib[sd["calibrated_sensor_token"]]
    if "ego_pose_token" not in sd or sd["ego_pose_token"] not in poses:
        raise ValueError(f"{where}: sample_data {sd['token']!r} refers to an unknown ego_pose")
    ep = poses[sd["ego_pose_token"]]
    _check_record(ep, "ego_pose", where)
    _check_record(cs, "calibrated_sensor", where)
    k = np.asarray(cs.get("camera_intrinsic") or [], dtype=np.float64)
    if k.shape != (3, 3):
        raise ValueError(f"{where}: calibrated_sensor {cs['token']!r} has no 3 x 3 camera_intrinsic")
    a = av2_to_geomap().numpy()
    t = a @ ref_inv @ se3(ep["rotation"], ep["translation"]) @ se3(cs["rotation"], cs["translation"])
    path = Path(root) / sd["filename"]
    if not path.is_file():
        raise FileNotFoundError(f"camera image not found: {path} ({where}, sample_data {sd['token']!r})")
    w = f"{where}, sample_data {sd['token']!r}"
    return str(path), (_integer(sd, "height", w), _integer(sd, "width", w)), k, t


def _check_record(rec, kind, where) -> None:
    """A finite ``translation`` and a unit ``rotation`` quaternion; an error names the record
    (its token and timestamp)."""
    name = f"{where}: {kind} {rec.get('token')!r}" + (f" (timestamp {rec['timestamp']})" if "timestamp" in rec else "")
    for key, n in (("translation", 3), ("rotation", 4)):
        try:
            v = np.asarray(rec[key], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{name}: field {key!r}: expected {n} numbers, got {rec.get(key)!r}") from None
        if v.shape != (n,) or not np.isfinite(v).all():
            raise ValueError(f"{name}: field {key!r}: expected {n} finite numbers, got {rec[key]!r}")
    norm = float(np.linalg.norm(np.asarray(rec["rotation"], dtype=np.float64)))
    if not abs(norm - 1.0) < 0.1:
        raise ValueError(f"{name}: field 'rotation': expected a unit quaternion [w, x, y, z], got {rec['rotation']!r} "
                         f"(norm {norm:.3g})")


def _integer(rec, key, where) -> int:
    """``rec[key]`` as an int; a string or float names the record and the field."""
    v = rec.get(key)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{where}: field {key!r}: expected an integer, got {type(v).__name__} {v!r}")
    return v


def _sample(rec, frames, tables_idx, nmap_of, root, canvas, classes, lidar_sweeps=1) -> CameraSample:
    from .lidar import nuscenes_sweep_record

    calib, poses, scenes, logs, sd_index = tables_idx
    where = f"sample {rec['token']!r}"
    sds = frames.get(rec["token"], {})
    missing = [c for c in _CAMERAS if c not in sds]
    if missing:
        raise ValueError(f"{where}: no key-frame sample_data for {missing}")
    ref_sd = sds.get("LIDAR_TOP", sds["CAM_FRONT"])
    if ref_sd.get("ego_pose_token") not in poses:
        raise ValueError(f"{where}: sample_data {ref_sd.get('token')!r} refers to an unknown ego_pose")
    _check_record(poses[ref_sd["ego_pose_token"]], "ego_pose", where)
    ref = pose_from_record(poses[ref_sd["ego_pose_token"]])
    cams = [_camera(sds[c], calib, poses, np.linalg.inv(ref), root, where) for c in _CAMERAS]
    scene = scenes[rec["scene_token"]]
    location = logs[scene["log_token"]]["location"]
    frame = nuscenes_frame(nmap_of(location), ref, sample_token=rec["token"], canvas=canvas, classes=classes)
    tokens = {"scene_token": scene["token"], "scene_name": scene["name"], "location": location,
              "timestamp": _integer(rec, "timestamp", where), "sample_data": {c: sds[c]["token"] for c in _CAMERAS}}
    frame.meta.update({"scene_name": scene["name"]})
    lidar = None
    if "LIDAR_TOP" in sds and lidar_sweeps > 0:
        lidar = nuscenes_sweep_record(root, sds["LIDAR_TOP"]["token"], sd_index, calib, poses, ref, sweeps=lidar_sweeps)
        for k, sw in enumerate(lidar["sweeps"]):
            if not Path(sw["path"]).is_file():
                raise FileNotFoundError(f"LiDAR sweep not found: {sw['path']} ({where}, sweep {k} of its LIDAR_TOP "
                                        f"record)")
        tokens["lidar_sample_data"] = sds["LIDAR_TOP"]["token"]
    return CameraSample(rec["token"], _CAMERAS, [c[0] for c in cams], [c[1] for c in cams],
                        np.stack([c[2] for c in cams]), np.stack([c[3] for c in cams]), ref, frame, tokens, lidar)


def nuscenes_samples(dataroot, version: str = "v1.0-mini", split: str = "val", *, nusc=None,
                     canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
                     progress: bool = False, lidar_sweeps: int = 1) -> list[CameraSample]:
    """The keyframes of a nuScenes split as camera samples, scene by scene in time order.

    Args:
        dataroot: the nuScenes root (``<version>/*.json``, ``samples/CAM_*/``, ``maps/expansion/``).
        version: ``v1.0-mini`` or ``v1.0-trainval``.
        split: see :func:`split_scenes`.
        nusc: optional devkit ``NuScenes`` whose tables are used instead of the JSON files.
        canvas: BEV range of the map frames.
        classes: class table (e.g. :meth:`ClassTable.nuscenes_extended`).
        progress: show a tqdm bar.
        lidar_sweeps: ``LIDAR_TOP`` sweeps in each sample's ``lidar`` record (the key frame and
            the ones before it; ``0``: no record).

    Returns:
        list of :class:`CameraSample`; image paths are ``<dataroot>/<sample_data.filename>``.

    Raises:
        FileNotFoundError: a table, map expansion or image file is missing (named in the message).
        ValueError: a split scene is absent from the tables, or a record is incomplete.

    Example:
        >>> from geomap.classes import ClassTable
        >>> samples = nuscenes_samples("data/nuscenes", "v1.0-mini", "val",
        ...                            classes=ClassTable.nuscenes_extended())  # doctest: +SKIP
        >>> samples[0].cameras[0], samples[0].intrinsics.shape  # doctest: +SKIP
        ('CAM_FRONT', (6, 3, 3))
    """
    tables = load_nuscenes_tables(nusc if nusc is not None else dataroot, version)
    wanted = split_scenes(version, split)
    scenes = _index(tables, "scene")
    by_name = {s["name"]: s for s in scenes.values()}
    absent = [n for n in wanted if n not in by_name]
    if absent:
        raise ValueError(f"split {split!r}: scenes {absent[:5]}{'...' if len(absent) > 5 else ''} are not in the "
                         f"{version} tables of {dataroot}")
    chosen = [by_name[n] for n in wanted] if wanted else sorted(scenes.values(), key=lambda s: s["name"])
    samples = {s["token"]: s for s in tables["sample"]}
    keyframes = _keyframes(tables)
    maps: dict = {}

    def nmap_of(location):
        if location not in maps:
            maps[location] = load_nuscenes_map(Path(dataroot) / "maps" / "expansion" / f"{location}.json")
        return maps[location]

    recs = []
    for sc in chosen:
        tok = sc["first_sample_token"]
        while tok:
            if tok not in samples:
                raise ValueError(f"scene {sc['name']!r}: unknown sample token {tok!r}")
            recs.append(samples[tok])
            tok = samples[tok].get("next") or ""
    if isinstance(lidar_sweeps, bool) or not isinstance(lidar_sweeps, int) or lidar_sweeps < 0:
        raise ValueError(f"lidar_sweeps: expected an int >= 0, got {lidar_sweeps!r}")
    idx = (_index(tables, "calibrated_sensor"), _index(tables, "ego_pose"), scenes, _index(tables, "log"),
           _index(tables, "sample_data"))
    it = recs
    if progress:
        from tqdm import tqdm
        it = tqdm(recs, desc=f"nuscenes {version} {split}", unit="sample")
    return [_sample(r, keyframes, idx, nmap_of, dataroot, canvas, classes, lidar_sweeps) for r in it]
