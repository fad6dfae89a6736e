"""Rendered sensor datasets: synthetic samples rendered once into shards, read many times.

A rendered folder holds ``manifest.json`` and shards ``shard-00000/``, ``shard-00001/``, ...,
each a folder of one uncompressed ``.npy`` file per array (the samples of the shard stacked
along dim 0; a variable-length array, the LiDAR points, concatenated with an ``_offsets``
array of ``n + 1`` row offsets) and ``shard.json`` (frame range, sample seeds and tokens, the
sha256 of every file). Why this layout: ``numpy.load(mmap_mode="r")`` maps a shard without
reading or decoding it, so DataLoader workers share the page cache and copy only the sample
they return (webdataset tar shards would be decoded sample by sample and read sequentially;
zarr adds a dependency and per-chunk compression to undo), and the files are plain NumPy.

A sample holds what :meth:`geomap.engine.inputs.InputBuilder.sample` returned for its frame
and seed (``images``, ``intrinsics``, ``cam_to_ego``, ``bev``, ``points`` as the input option
has them) and, where the synthetic cameras rendered, ``depth`` ``(C, 1, h, w)`` and the
perspective-view ground truth ``pv_mask`` ``(C, K, h, w)`` (:func:`pv_ground_truth`).

Each shard is written into a temporary folder and moved into place with one ``os.replace``:
a killed render leaves whole shards and temporary folders only, which the next run removes;
a resumed render keeps the shards whose checksums match and renders the others.

The manifest's ``fingerprint`` records what the samples depend on (world, appearance, rig,
image size, classes, canvas, seed scheme, ...); :meth:`RenderedDataset.check` compares it
with a run's and refuses a mismatch naming the keys.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

__all__ = ["config_fingerprint", "pv_ground_truth", "render_sample", "view_truth", "real_view_truth", "crop_truth", "render_shards", "RenderedDataset", "fingerprint_differences",
           "FORMAT", "PV_LINE_WIDTH_M", "PV_RESOLUTION_M"]

FORMAT = {"format": "geomap-rendered", "version": 1}
PV_LINE_WIDTH_M = 0.4  # width of a line class (divider, boundary) in the perspective-view ground truth
PV_RESOLUTION_M = 0.05  # pixel size of the BEV class raster looked up at the ground hits
_VARLEN = ("points",)  # arrays of a sample whose first dim varies between samples


def _bev_classes(frame, canvas, classes, line_width_m: float, resolution_m: float):
    """``(K, H', W')`` uint8 masks of the frame's ground truth per class on a fine copy of ``canvas``."""
    from geomap.render.hard import hard_polygon, hard_polyline

    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    fine = canvas.resized(max(1, round((y1 - y0) / resolution_m)), max(1, round((x1 - x0) / resolution_m)))
    h, w = fine.size
    thick = max(1, round(line_width_m / resolution_m))
    out = np.zeros((len(classes.ids), h, w), np.uint8)
    for el in frame.gt:
        if el.class_id not in classes or len(el.points) == 0:
            continue
        px = fine.to_pixels(np.asarray(el.points, dtype=np.float64)) - 0.5  # OpenCV: integer = pixel centre
        k = classes.ids.index(el.class_id)
        if classes.is_polygon(el.class_id):
            m = hard_polygon(px, (h, w), shift=4)
        else:
            m = hard_polyline(px, (h, w), thickness=thick, shift=4)
        out[k] |= m
    return out, fine


def _project_lines(frame, classes, canvas, rig, surface, step_m: float, shape) -> np.ndarray:
    """``(C, K, h, w)`` bool: the pixels that the line classes' polylines (densified to
    ``step_m``, on the ground surface) project to."""
    out = np.zeros((shape[0], len(classes.ids), *shape[1:]), bool)
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    for el in frame.gt:
        if el.class_id not in classes or classes.is_polygon(el.class_id) or len(el.points) < 2:
            continue
        p = np.asarray(el.points, dtype=np.float64)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        ts = np.linspace(0.0, cum[-1], max(2, int(np.ceil(cum[-1] / step_m)) + 1))
        xy = np.stack([np.interp(ts, cum, p[:, 0]), np.interp(ts, cum, p[:, 1])], 1)
        xy = xy[(xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)]
        if not len(xy):
            continue
        pts = torch.as_tensor(xy, dtype=rig.dtype, device=rig.device)
        z = surface.height(pts) if surface is not None else torch.zeros(len(pts), dtype=rig.dtype)
        uv, ok = rig.project(torch.cat([pts, torch.as_tensor(z, dtype=rig.dtype).reshape(-1, 1)], 1))
        px = torch.round(uv).long().cpu().numpy()
        # CameraRig.project's valid range is -0.5 <= u <= w - 0.5 (and v): a point on the far edge
        # (u = w - 0.5 exactly) rounds half to even, to w; it belongs to the last pixel
        px[..., 0] = px[..., 0].clip(0, shape[2] - 1)
        px[..., 1] = px[..., 1].clip(0, shape[1] - 1)
        ok = ok.cpu().numpy()
        k = classes.ids.index(el.class_id)
        for c in range(shape[0]):
            q = px[c, ok[c]]
            out[c, k, q[:, 1], q[:, 0]] = True
    return out


def pv_ground_truth(frame, ground_xy, ground_mask, canvas, classes, *, rig=None, surface=None,
                    line_width_m: float = PV_LINE_WIDTH_M, resolution_m: float = PV_RESOLUTION_M) -> np.ndarray:
    """Perspective-view segmentation of a frame's map elements in every camera.

    The ground truth is rasterized per class on a fine copy of ``canvas`` (``resolution_m``
    pixels; line classes ``line_width_m`` wide, polygons filled) and looked up at each pixel's
    ground hit where the ground is visible (``ground_mask``: on the canvas, not occluded). With
    the ``rig``, a line also marks every pixel its polyline (on the ``surface``) projects to,
    where the ground is visible: far away, where a pixel's footprint is wider than the line,
    the line still shows.

    Args:
        frame: a :class:`geomap.data.MapFrame` (its ``gt``).
        ground_xy: ``(C, h, w, 2)`` ground hits in metres (``render_views(...)["ground_xy"]``).
        ground_mask: ``(C, 1, h, w)`` or ``(C, h, w)`` bool, the visible canvas ground.
        canvas: the BEV :class:`geomap.render.Canvas` of the ground truth.
        classes: the :class:`geomap.classes.ClassTable`; channel ``k`` is ``classes.ids[k]``.
        rig: optional :class:`geomap.bev.CameraRig` the views were rendered with.
        surface: with ``rig``: the ground surface (``height(xy)``; ``None``: the plane z = 0).
        line_width_m: width of line classes in metres.
        resolution_m: pixel size of the BEV raster in metres.

    Returns:
        ``(C, K, h, w)`` bool numpy array.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> f = MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]])])
        >>> xy = torch.tensor([[[[0.05, 10.0], [3.0, 10.0]]]])  # one camera, one row, two pixels
        >>> pv_ground_truth(f, xy, torch.ones(1, 1, 2, dtype=torch.bool), Canvas(), DEFAULT_CLASSES)[0, :, 0].tolist()
        [[True, False], [False, False], [False, False]]
    """
    xy = torch.as_tensor(ground_xy).detach().cpu().to(torch.float64).numpy()
    vis = torch.as_tensor(ground_mask).detach().cpu().numpy().astype(bool)
    vis = vis[:, 0] if vis.ndim == 4 else vis
    if xy.ndim != 4 or xy.shape[-1] != 2 or vis.shape != xy.shape[:3]:
        raise ValueError(f"ground_xy, ground_mask: expected shapes (C, h, w, 2) and (C, [1,] h, w), got "
                         f"{tuple(xy.shape)} and {tuple(np.shape(ground_mask))}")
    if not (line_width_m > 0 and resolution_m > 0):
        raise ValueError(f"line_width_m, resolution_m: expected > 0, got {line_width_m}, {resolution_m}")
    masks, fine = _bev_classes(frame, canvas, classes, line_width_m, resolution_m)
    h, w = fine.size
    uv = fine.to_pixels(xy.reshape(-1, 2))
    col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    ok = vis.reshape(-1) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros((len(classes.ids), xy.shape[0] * xy.shape[1] * xy.shape[2]), bool)
    out[:, ok] = masks[:, row[ok], col[ok]] > 0
    out = out.reshape(len(classes.ids), *xy.shape[:3]).transpose(1, 0, 2, 3)
    if rig is not None:
        out = out | (_project_lines(frame, classes, canvas, rig, surface, resolution_m, xy.shape[:3]) & vis[:, None])
    return np.ascontiguousarray(out)


def render_sample(builder, frame, seed: int) -> dict:
    """One rendered sample: ``builder.sample(frame, seed)`` as numpy arrays, plus ``depth`` and
    ``pv_mask`` (:func:`pv_ground_truth`) where the synthetic cameras rendered.

    Args:
        builder: a :class:`geomap.engine.inputs.InputBuilder`.
        frame: the synthetic :class:`geomap.data.MapFrame`.
        seed: the sample's seed.

    Returns:
        ``{name: numpy array}``.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.engine.inputs import InputBuilder
        >>> from geomap.render import Canvas
        >>> b = InputBuilder("camera", Canvas().resized(32, 16), image_size=(16, 28))
        >>> s = render_sample(b, MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]])]), seed=1)
        >>> sorted(s), s["pv_mask"].shape
        (['cam_to_ego', 'depth', 'images', 'intrinsics', 'pv_mask'], (6, 3, 16, 28))
    """
    views: dict = {}
    out = {k: v.numpy() for k, v in builder.sample(frame, seed, views=views).items()}
    if views:
        out.update(view_truth(builder, frame, views))
    return out


def view_truth(builder, frame, views: dict) -> dict:
    """The perspective-view truth of one sample's synthetic views, at the rendered size (a
    real sample's, ``views["real"]``: :func:`real_view_truth`).

    Args:
        builder: the :class:`geomap.engine.inputs.InputBuilder` (its canvas and classes).
        frame: the sample's :class:`geomap.data.MapFrame`.
        views: the ``views`` dict :meth:`InputBuilder.sample` filled.

    Returns:
        ``{"depth": (C, 1, h, w) float32, "pv_mask": (C, K, h, w) bool}`` numpy arrays
        (:func:`pv_ground_truth`), before any training crop (see :func:`crop_truth`).

    Example:
        >>> from geomap.data import MapFrame
        >>> from geomap.engine.inputs import InputBuilder
        >>> from geomap.render import Canvas
        >>> b, views = InputBuilder("camera", Canvas().resized(32, 16), image_size=(8, 14)), {}
        >>> _ = b.sample(MapFrame(), 0, views=views)
        >>> {k: v.shape for k, v in view_truth(b, MapFrame(), views).items()}
        {'depth': (6, 1, 8, 14), 'pv_mask': (6, 3, 8, 14)}
    """
    if views.get("real"):
        return real_view_truth(builder, frame, views["rig"], points=views.get("points"))
    return {"depth": views["depth"].detach().cpu().to(torch.float32).numpy(),
            "pv_mask": pv_ground_truth(frame, views["ground_xy"], views["ground_mask"], builder.canvas,
                                       builder.classes, rig=views["rig"], surface=views["relief"])}


def real_view_truth(builder, frame, rig, *, points=None) -> dict:
    """The perspective-view truth of a real camera sample, which has no rendered views.

    ``pv_mask``: :func:`pv_ground_truth` at the pixels' hits of the flat ground ``z = 0``
    (:func:`geomap.bev.ground_hits` of the sample's own ``rig``; no occlusion is known: a
    marking behind a car is labelled where the ground would be). ``depth``: the sample's LiDAR
    sweep seen from each camera (:func:`geomap.bev.points_depth`: sparse, ``inf`` where no point
    lands; all ``inf`` when the sample has no sweep).

    Args:
        builder: the :class:`geomap.engine.inputs.InputBuilder` (its canvas and classes).
        frame: the real sample's :class:`geomap.data.MapFrame` (its ground truth and sample).
        rig: the sample's :class:`geomap.bev.CameraRig` at its preprocessed image size
            (``views["rig"]`` of :meth:`InputBuilder.sample`).
        points: the sample's sweep ``(N, >=3)`` when already read (``views["points"]``);
            ``None``: read here if the sample has one.

    Returns:
        ``{"depth": (C, 1, h, w) float32, "pv_mask": (C, K, h, w) bool}`` numpy arrays, as
        :func:`view_truth`.

    Example:
        >>> from geomap.bev import CameraRig
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.engine.inputs import InputBuilder
        >>> from geomap.render import Canvas
        >>> b = InputBuilder("camera", Canvas().resized(32, 16))
        >>> t = real_view_truth(b, MapFrame(gt=[MapElement(0, [[0.0, 2.0], [0.0, 30.0]])]), CameraRig.nuscenes((18, 32)))
        >>> t["pv_mask"].shape, bool(t["pv_mask"][0, 0].any()), bool(np.isinf(t["depth"]).all())
        ((6, 3, 18, 32), True, True)
    """
    from geomap.bev import ground_hits, ground_visibility, points_depth
    from geomap.data.samples import CameraSample

    _, xy = ground_hits(rig)
    mask = ground_visibility(rig, builder.canvas)
    pv = pv_ground_truth(frame, xy, mask, builder.canvas, builder.classes, rig=rig)
    if points is None and CameraSample.has_sample(frame):
        sample = CameraSample.from_frame(frame)
        points = sample.load_lidar().model_points() if sample.lidar is not None else None
    h, w = rig.image_size
    depth = (np.full((len(rig), 1, h, w), np.inf, np.float32) if points is None
             else points_depth(points, rig).numpy())
    return {"depth": depth, "pv_mask": pv}


def crop_truth(truth: dict, crop, out_size) -> dict:
    """The truth of :func:`view_truth` under the images' training resize + crop.

    ``pv_mask`` and ``depth`` go through the same window as the images
    (:func:`geomap.bev.resize_crop_nearest`, nearest: a mask stays a mask, a depth stays
    metric); pixels of the window outside the resized image get ``False`` and ``inf`` (no hit).

    Args:
        truth: ``{"depth": (C, 1, h, w), "pv_mask": (C, K, h, w)}`` (numpy or tensors).
        crop: ``(scale, (x0, y0))`` (:meth:`InputBuilder.augmentation`) or ``None`` (no crop).
        out_size: ``(h_out, w_out)``, the images' size.

    Returns:
        ``{"depth": (C, 1, h_out, w_out) float32, "pv_mask": (C, K, h_out, w_out) bool}`` tensors.

    Example:
        >>> t = {"depth": np.ones((1, 1, 4, 4), np.float32), "pv_mask": np.ones((1, 3, 4, 4), bool)}
        >>> c = crop_truth(t, (1.0, (2, 0)), (4, 4))
        >>> c["pv_mask"][0, 0, 0].tolist(), c["depth"][0, 0, 0].tolist()
        ([True, True, False, False], [1.0, 1.0, inf, inf])
    """
    from geomap.bev import resize_crop_nearest

    depth = torch.as_tensor(np.asarray(truth["depth"]), dtype=torch.float32)
    mask = torch.as_tensor(np.asarray(truth["pv_mask"])).bool()
    if crop is None:
        return {"depth": depth, "pv_mask": mask}
    scale, offset = crop
    return {"depth": resize_crop_nearest(depth, scale, offset, out_size, fill=float("inf")),
            "pv_mask": resize_crop_nearest(mask, scale, offset, out_size, fill=False)}


def config_fingerprint(cfg, split: str = "train") -> dict:
    """What the rendered samples of a training config's ``split`` depend on.

    The synthetic world (``source``, ``seed``, ``split``, the canvas ``x_range`` / ``y_range``
    / ``input_size``, the classes), the input option, the rig and images (``image_size``,
    ``image_scale``, ``rig_jitter``), the ground ``relief``, the ``appearance``, the LiDAR (its
    options only), the seed scheme and the perspective-view ground truth's settings; with
    ``model.lifting.pixel_surface='lidar'`` the measured ground's source and its LiDAR.

    Args:
        cfg: a :class:`geomap.engine.config.TrainConfig`.
        split: ``"train"`` or ``"val"``.

    Returns:
        A JSON-serialisable dict.

    Example:
        >>> from geomap.engine.config import TrainConfig
        >>> fp = config_fingerprint(TrainConfig.from_dict({"data": {"input": "camera", "image_size": [64, 112]}}))
        >>> fp["image_size"], fp["input"], fp["seed_scheme"]
        ([64, 112], 'camera', 'sample_seed(seed, i)')
    """
    import dataclasses

    if split not in ("train", "val"):
        raise ValueError(f"split: expected 'train' or 'val', got {split!r}")
    d = cfg.data
    fp = {"source": d.source if split == "train" else d.val_source, "split": split, "seed": int(cfg.seed),
          "x_range": list(d.x_range), "y_range": list(d.y_range), "input_size": list(d.input_size),
          "classes": cfg.class_table().to_config(), "input": d.input, "image_size": list(d.image_size),
          "image_scale": list(d.image_scale), "rig_jitter": list(d.rig_jitter), "relief": float(d.relief),
          "appearance": dataclasses.asdict(cfg.appearance_config()), "seed_scheme": "sample_seed(seed, i)",
          "pv_line_width_m": PV_LINE_WIDTH_M, "pv_resolution_m": PV_RESOLUTION_M}
    if d.input in ("lidar", "fusion"):
        fp["lidar"] = dataclasses.asdict(cfg.lidar_config())
    if d.input in ("camera", "fusion") and getattr(cfg.model_config().lifting, "pixel_surface", "flat") == "lidar":
        fp["ground"] = "lidar"  # the samples store the ground measured from a sweep of this LiDAR
        fp["lidar"] = dataclasses.asdict(cfg.lidar_config())
    return json.loads(json.dumps(fp))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _shard_name(j: int) -> str:
    return f"shard-{j:05d}"


def _write_shard(out: Path, j: int, samples: list[dict], meta: dict) -> dict:
    """Write shard ``j`` atomically (temporary folder + ``os.replace``); returns its record."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{_shard_name(j)}.tmp", dir=out))
    try:
        files = {}
        for key in samples[0]:
            arrays = [s[key] for s in samples]
            if key in _VARLEN:
                offsets = np.cumsum([0] + [len(a) for a in arrays]).astype(np.int64)
                np.save(tmp / f"{key}_offsets.npy", offsets)
                files[f"{key}_offsets.npy"] = None
                data = np.concatenate(arrays) if arrays else np.zeros((0,), np.float32)
            else:
                data = np.stack(arrays)
            np.save(tmp / f"{key}.npy", np.ascontiguousarray(data))
            files[f"{key}.npy"] = None
        record = {"name": _shard_name(j), **meta, "files": {n: _sha256(tmp / n) for n in sorted(files)}}
        (tmp / "shard.json").write_text(json.dumps(record, indent=1))
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # as a plain mkdir would make it (mkdtemp makes 0700)
        final = out / _shard_name(j)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        return record
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _shard_ok(folder: Path, meta: dict) -> dict | None:
    """The record of a complete shard whose files match their checksums and ``meta``; else None."""
    try:
        record = json.loads((folder / "shard.json").read_text())
        if {k: record.get(k) for k in meta} != meta:
            return None
        if all(_sha256(folder / n) == h for n, h in record["files"].items()):
            return record
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return None


def _shard_meta(seeds, start: int, stop: int) -> dict:
    return {"start": int(start), "count": int(stop - start), "seeds": [int(s) for s in seeds[start:stop]]}


def _render_one_shard(args, bar=None) -> dict:
    """Render and write one shard (a top-level function, for process pools)."""
    out, j, builder, frames, seeds, start, stop = args
    if bar is None:
        torch.set_num_threads(1)  # a pool worker: one core each
    samples, tokens = [], []
    for i in range(start, stop):
        frame = frames[i]
        samples.append(render_sample(builder, frame, seeds[i]))
        tokens.append(str(getattr(frame, "sample_token", "")))
        if bar is not None:
            bar.update(1)
    return _write_shard(Path(out), j, samples, {**_shard_meta(seeds, start, stop), "tokens": tokens})


def fingerprint_differences(saved: dict, current: dict) -> list[str]:
    """``"key: rendered A, config B"`` for each fingerprint key whose values differ (sorted).

    Example:
        >>> fingerprint_differences({"image_size": [64, 112], "seed": 0}, {"image_size": [96, 160], "seed": 0})
        ['image_size: rendered [64, 112], config [96, 160]']
    """
    norm = json.loads(json.dumps({"a": saved, "b": current}))  # tuples -> lists, as stored
    a, b = norm["a"], norm["b"]
    return [f"{k}: rendered {a.get(k)!r}, config {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def _start_manifest(out: Path, fingerprint: dict, n: int, shard_size: int) -> dict:
    """The folder's manifest, new or (resume) the existing one, which must describe the same render."""
    from geomap._io import write_json

    head = {**FORMAT, "fingerprint": json.loads(json.dumps(fingerprint)), "frames": int(n),
            "shard_size": int(shard_size)}
    path = out / "manifest.json"
    if path.is_file():
        old = json.loads(path.read_text())
        diff = fingerprint_differences({k: old.get(k) for k in ("format", "version", "frames", "shard_size")},
                                       {k: head[k] for k in ("format", "version", "frames", "shard_size")})
        diff += fingerprint_differences(old.get("fingerprint") or {}, head["fingerprint"])
        if diff:
            raise ValueError(f"--out {out}: holds another render ({'; '.join(diff)}); resume it with the same "
                             f"settings, or choose another folder")
    elif out.exists() and any(p for p in out.iterdir() if not p.name.startswith(".shard-")):
        raise ValueError(f"--out {out}: is a folder that holds no rendered dataset (no manifest.json); choose "
                         f"an empty or new folder")
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(".shard-*.tmp*"):  # what a killed render left
        shutil.rmtree(stale, ignore_errors=True)
    manifest = {**head, "complete": False, "shards": []}
    write_json(manifest, path)
    return manifest


def _check_render_args(frames, seeds, shard_size, workers) -> int:
    """The sample count of :func:`render_shards`' arguments, or a ValueError naming the bad one."""
    n = len(frames)
    if len(seeds) != n or n == 0:
        raise ValueError(f"frames, seeds: expected the same non-zero length, got {n} and {len(seeds)}")
    for name, v in (("shard_size", shard_size), ("workers", workers)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: expected an integer >= 1, got {v!r}")
    return n


def render_shards(out, frames: Sequence, builder, seeds: Sequence[int], fingerprint: dict, *,
                  shard_size: int = 64, workers: int = 1, progress: bool = True) -> dict:
    """Render ``frames`` (with their ``seeds``) into the shards of folder ``out``, resuming.

    Shards already complete (files present, checksums right) are kept; the others are rendered
    (in ``workers`` processes of one thread each) and written atomically; ``manifest.json`` lists the shards done
    and says ``complete`` at the end.

    Args:
        out: the output folder (new, empty, or an earlier render of the same fingerprint).
        frames: indexable frames (``len(frames)`` samples).
        builder: the :class:`geomap.engine.inputs.InputBuilder` that makes a sample.
        seeds: ``len(frames)`` sample seeds.
        fingerprint: what the samples depend on (JSON-serialisable dict), stored in the manifest.
        shard_size: samples per shard.
        workers: rendering processes (1: this one).
        progress: a tqdm bar (stderr).

    Returns:
        The manifest written.

    Example:
        >>> import tempfile
        >>> from geomap.data import MapFrame
        >>> from geomap.engine.inputs import InputBuilder
        >>> from geomap.render import Canvas
        >>> b = InputBuilder("camera", Canvas().resized(32, 16), image_size=(8, 14))
        >>> m = render_shards(tempfile.mkdtemp(), [MapFrame()] * 3, b, [0, 1, 2], {"k": 1}, shard_size=2, progress=False)
        >>> m["complete"], [s["count"] for s in m["shards"]]
        (True, [2, 1])
    """
    from tqdm import tqdm

    from geomap._io import write_json

    n = _check_render_args(frames, seeds, shard_size, workers)
    out = Path(out)
    manifest = _start_manifest(out, fingerprint, n, shard_size)
    ranges = [(j, a, min(a + shard_size, n)) for j, a in enumerate(range(0, n, shard_size))]
    done = {}
    for j, a, b in ranges:
        record = _shard_ok(out / _shard_name(j), _shard_meta(seeds, a, b))
        if record is not None:
            done[j] = record
    todo = [(str(out), j, builder, frames, seeds, a, b) for j, a, b in ranges if j not in done]
    bar = tqdm(total=n, initial=sum(r["count"] for r in done.values()), desc=f"render {out.name}",
               unit="frame", disable=not progress, dynamic_ncols=True)

    def finish(record):
        done[int(record["name"].split("-")[1])] = record
        manifest["shards"] = [done[j] for j in sorted(done)]
        write_json(manifest, out / "manifest.json")

    threads = torch.get_num_threads()
    try:
        if workers == 1 or len(todo) <= 1:
            # one thread per process: the renderer's many small tensor ops wait on each other's
            # threads (measured 40 x slower with two threads on a busy 2-core machine)
            torch.set_num_threads(1)
            for job in todo:
                finish(_render_one_shard(job, bar))
        else:
            import concurrent.futures as cf
            import multiprocessing as mp

            with cf.ProcessPoolExecutor(min(workers, len(todo)), mp_context=mp.get_context("spawn")) as pool:
                for fut in cf.as_completed([pool.submit(_render_one_shard, job) for job in todo]):
                    record = fut.result()
                    finish(record)
                    bar.update(record["count"])
    finally:
        torch.set_num_threads(threads)
        bar.close()
    manifest["shards"] = [done[j] for j in sorted(done)]
    manifest["complete"] = len(done) == len(ranges)
    write_json(manifest, out / "manifest.json")
    return manifest


class RenderedDataset(torch.utils.data.Dataset):
    """The samples of a rendered folder (:func:`render_shards`), memory-mapped.

    ``ds[i]`` is sample ``i`` as the input dict of :meth:`InputBuilder.sample
    <geomap.engine.inputs.InputBuilder.sample>` (float32 tensors, equal bit for bit to a fresh
    build of the same frame and seed); :meth:`get` also returns ``depth`` and ``pv_mask``.
    The shards are opened lazily in each process (a DataLoader worker maps them itself).

    Args:
        folder: the rendered folder (its ``manifest.json`` must say ``complete``).

    Example:
        >>> import tempfile
        >>> from geomap.data import MapFrame
        >>> from geomap.engine.inputs import InputBuilder
        >>> from geomap.render import Canvas
        >>> b = InputBuilder("camera", Canvas().resized(32, 16), image_size=(8, 14))
        >>> d = tempfile.mkdtemp()
        >>> _ = render_shards(d, [MapFrame()] * 3, b, [5, 6, 7], {"k": 1}, shard_size=2, progress=False)
        >>> ds = RenderedDataset(d)
        >>> len(ds), bool(torch.equal(ds[2]["images"], b.sample(MapFrame(), 7)["images"]))
        (3, True)
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        path = self.folder / "manifest.json"
        if not path.is_file():
            raise FileNotFoundError(f"{self.folder}: not a rendered dataset (no manifest.json); make one with "
                                    f"`geomap data render --config CONFIG --frames N --out {self.folder}`")
        from geomap._io import read_json

        self.manifest = read_json(path, "rendered dataset manifest")
        if not isinstance(self.manifest, dict) or self.manifest.get("format") != FORMAT["format"]:
            raise ValueError(f"{path}: not a {FORMAT['format']} manifest")
        if self.manifest.get("version") != FORMAT["version"]:
            raise ValueError(f"{path}: format version {self.manifest.get('version')!r}, this reader reads "
                             f"{FORMAT['version']}")
        if not self.manifest.get("complete"):
            raise ValueError(f"{self.folder}: the render is incomplete ({len(self.manifest.get('shards', []))} "
                             f"shards done); resume it with the same `geomap data render` command")
        self.shards = self.manifest["shards"]
        self._starts = np.array([s["start"] for s in self.shards] + [self.manifest["frames"]], np.int64)
        self._open: dict = {}

    @property
    def fingerprint(self) -> dict:
        """What the samples depend on (the manifest's ``fingerprint``)."""
        return self.manifest["fingerprint"]

    def check(self, fingerprint: dict, *, frames: int | None = None) -> None:
        """Refuse a render made for other settings (and, with ``frames``, one with fewer samples).

        Raises:
            ValueError: naming the folder, each differing key and both values.
        """
        diff = fingerprint_differences(self.fingerprint, fingerprint)
        if diff:
            raise ValueError(f"data.rendered {str(self.folder)!r}: rendered for other settings than this config's: "
                             f"{'; '.join(diff)} (render it again for this config)")
        if frames is not None and len(self) < frames:
            raise ValueError(f"data.rendered {str(self.folder)!r}: holds {len(self)} frames, the config asks for "
                             f"{frames} (render more with --frames)")

    def token(self, index: int) -> str | None:
        """The ``sample_token`` of frame ``index`` as recorded at render time (None if not recorded)."""
        j, r = self._locate(index)
        tokens = self.shards[j].get("tokens") or []
        return tokens[r] if r < len(tokens) else None

    def seed(self, index: int) -> int:
        """The sample seed frame ``index`` was rendered with (its training crop follows from it,
        :meth:`geomap.engine.inputs.InputBuilder.augmentation`)."""
        j, r = self._locate(index)
        return int(self.shards[j]["seeds"][r])

    def _locate(self, index: int) -> tuple[int, int]:
        """``(shard, row)`` of sample ``index`` (negative counts from the end)."""
        n = len(self)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not -n <= index < n:
            raise IndexError(f"index: expected an integer in [{-n}, {n}), got {index!r}")
        index = int(index) % n
        j = int(np.searchsorted(self._starts, index, side="right") - 1)
        return j, index - int(self._starts[j])

    def verify(self) -> list[str]:
        """Names of the shards whose files are missing or do not match their checksums."""
        return [s["name"] for s in self.shards
                if _shard_ok(self.folder / s["name"], {k: s[k] for k in ("start", "count", "seeds")}) is None]

    def __len__(self) -> int:
        return int(self.manifest["frames"])

    def __getstate__(self):
        return {**self.__dict__, "_open": {}}  # workers map the files themselves

    def _arrays(self, j: int) -> dict:
        if j not in self._open:
            folder = self.folder / self.shards[j]["name"]
            self._open[j] = {n[:-4]: np.load(folder / n, mmap_mode="r") for n in self.shards[j]["files"]}
        return self._open[j]

    def get(self, index: int, *, truth: bool = True) -> dict:
        """Sample ``index``: its input tensors and, with ``truth``, ``depth`` and ``pv_mask``."""
        j, r = self._locate(index)
        arrays = self._arrays(j)
        out = {}
        for key, a in arrays.items():
            if key.endswith("_offsets") or (not truth and key in ("depth", "pv_mask")):
                continue
            if key in _VARLEN:
                off = arrays[f"{key}_offsets"]
                a = a[int(off[r]):int(off[r + 1])]
            else:
                a = a[r]
            out[key] = torch.from_numpy(np.array(a))
        return out

    def __getitem__(self, index: int) -> dict:
        return self.get(index, truth=False)
