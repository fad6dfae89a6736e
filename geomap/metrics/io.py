"""Readers and writers of the public evaluators' file layouts.

- Toolkit JSON (AP_raster): ``[{"gt": [{"class", "pts"}], "dt": [{"class", "pts", "score"}]}, ...]``.
- MapTR (AP_Chamfer): predictions ``{"meta": {...}, "results": {token: {"vectors": [...]}}}``
  (or ``"results": [{"sample_token", "vectors"}]``) with vectors ``{"pts", "pts_num",
  "cls_name", "type", "confidence_level"}``, and ground truth ``{"GTs": [{"sample_token",
  "vectors": [{"pts", "pts_num", "cls_name", "type"}]}]}``; frames are paired by sample token.

:func:`read_packed` reads the toolkit layout straight into the metrics' packed frames.

Errors name the file, the frame (index or token), the instance and the field. Writers never
leave a half-written file (:func:`geomap._io.atomic_path`). The toolkit reader and writer are
:func:`geomap._io.read_frames` / :func:`geomap._io.write_frames`, re-exported here as
``load_frames`` / ``save_frames`` (and in ``geomap.data`` as ``read_frames`` / ``write_frames``).

>>> import tempfile, os
>>> from geomap.data import MapElement, MapFrame
>>> d = tempfile.mkdtemp()
>>> f = MapFrame(gt=[MapElement(0, [[0, 0], [1, 1]])], dt=[MapElement(0, [[0, 0], [1, 1]], 0.5)], sample_token="t0")
>>> save_frames([f], os.path.join(d, "frames.json"))
1
>>> load_frames(os.path.join(d, "frames.json"))[0].dt[0].score
0.5
>>> write_maptr([f], os.path.join(d, "pred.json"), os.path.join(d, "gt.json"))
>>> load_maptr(os.path.join(d, "pred.json"), os.path.join(d, "gt.json"))[0].sample_token
't0'
"""
from __future__ import annotations

import math

from .._io import FileFormatError, gc_paused, read_frame_list, read_json, write_json
from .._io import read_frames as load_frames
from .._io import write_frames as save_frames
from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapElement, MapFrame
from ._frames import PackedFrame, pack_frame, pack_toolkit_fast, pack_toolkit_many

__all__ = ["load_frames", "read_packed", "save_frames", "load_maptr", "write_maptr", "write_json", "read_json"]


def _as_frame(f, i):
    if isinstance(f, MapFrame):
        return f
    if isinstance(f, dict):
        return MapFrame.from_toolkit(f, i)
    raise TypeError(f"frame {i}: expected a MapFrame or a toolkit dict, got {type(f).__name__}")


@gc_paused()  # hundreds of thousands of new lists and arrays, none garbage
def read_packed(path, table: ClassTable = DEFAULT_CLASSES, *, allow_empty: bool = False) -> list[PackedFrame]:
    """Read a toolkit frames file straight into :class:`~geomap.metrics._frames.PackedFrame` s.

    The same checks, errors and arrays as packing :func:`load_frames`' frames with
    ``table``, without building elements on the way (``pack_toolkit``'s fast path, for files
    without any ``true``/``false`` token). What only the packing finds (an unknown class id,
    a prediction whose score is ``null``) is reported after the rest of the file is read, as
    when the frames were read first and packed by a metric.

    Args:
        path: the frames file.
        table: the class table; unknown class ids are an error.
        allow_empty: accept a file with no frames.

    Returns:
        One packed frame per frame of the file, in file order.

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: malformed content, or an unknown class id (naming the file, frame,
            instance and field).

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "frames.json")
        >>> write_json([{"gt": [{"class": 2, "pts": [[0, 0], [4, 3]]}], "dt": []}], p)
        >>> f, = read_packed(p)
        >>> f.gt_cls.tolist(), f.gt_pts.tolist()
        ([2], [[0.0, 0.0], [4.0, 3.0]])
    """
    state = {"bools": None, "pending": None}

    def build_all(ds, raw):  # called first, once: a boolean mixed into numbers would pass numpy
        state["bools"] = b"true" in raw or b"false" in raw
        return pack_toolkit_many(ds, table, not state["bools"])

    def build(d, i, raw):
        f = pack_toolkit_fast(d, i, table, not state["bools"])
        if f is None:
            frame = MapFrame.from_toolkit(d, i)
            try:
                f = pack_frame(frame, i, table)
            except ValueError as e:  # an unknown class: after the file's own checks, as before
                state["pending"] = state["pending"] or e
        return f, d.get("sample_token")

    frames = read_frame_list(path, build, allow_empty=allow_empty, build_all=build_all)
    if state["pending"] is not None:
        raise FileFormatError(f"{path}: {state['pending']}")
    return frames


# ---------------------------------------------------------------------------------------------
# MapTR
# ---------------------------------------------------------------------------------------------
def _vector(v, where, table, need_score):
    if not isinstance(v, dict):
        raise FileFormatError(f"{where}: expected an object, got {type(v).__name__}")
    if "pts" not in v:
        raise FileFormatError(f"{where}: missing field 'pts'")
    if "type" in v:
        cid = v["type"]
        if isinstance(cid, bool) or not isinstance(cid, int):
            raise FileFormatError(f"{where}, field 'type': expected an int class id, got {cid!r}")
        if cid not in table:
            raise FileFormatError(f"{where}, field 'type': unknown class id {cid} "
                                  f"(the class table has {list(table.ids)})")
        if "cls_name" in v and v["cls_name"] != table.name(cid):
            raise FileFormatError(f"{where}, field 'cls_name': {v['cls_name']!r} does not match type {cid} "
                             f"({table.name(cid)!r})")
    elif "cls_name" in v:
        try:
            cid = table.id_of(v["cls_name"])
        except ValueError:
            raise FileFormatError(f"{where}, field 'cls_name': unknown class {v['cls_name']!r}") from None
    else:
        raise FileFormatError(f"{where}: missing field 'type' (or 'cls_name')")
    score = None
    if need_score:
        if "confidence_level" not in v:
            raise FileFormatError(f"{where}: missing field 'confidence_level'")
        score = v["confidence_level"]
        if isinstance(score, bool) or not isinstance(score, (int, float)) or not math.isfinite(score):
            raise FileFormatError(f"{where}, field 'confidence_level': expected a finite number, got {score!r}")
        if not 0.0 <= score <= 1.0:
            raise FileFormatError(f"{where}, field 'confidence_level': expected a confidence in [0, 1], got {score!r} "
                                  f"(a raw logit? apply a sigmoid first)")
    try:
        el = MapElement(cid, v["pts"], score)
    except (TypeError, ValueError) as e:
        raise FileFormatError(f"{where}, field 'pts': {e}") from None
    if "pts_num" in v:
        n = v["pts_num"]
        if isinstance(n, bool) or not isinstance(n, int) or n != len(el.points):
            raise FileFormatError(f"{where}, field 'pts_num': {n!r} does not match the {len(el.points)} points "
                                  f"of 'pts'")
    return el


def _token(tok, where):
    if not isinstance(tok, str):
        raise FileFormatError(f"{where}, field 'sample_token': expected a string, got {type(tok).__name__} {tok!r}")
    return tok


def _records(results, path):
    """Normalize MapTR's results (dict by token, or list of records) to [(token, vectors)]."""
    if isinstance(results, dict):
        items = []
        for tok, rec in results.items():
            vec = rec.get("vectors") if isinstance(rec, dict) else rec
            items.append((tok, vec))
        return items
    if isinstance(results, list):
        items = []
        for i, rec in enumerate(results):
            if not isinstance(rec, dict) or "sample_token" not in rec:
                raise FileFormatError(f"{path}: results[{i}]: missing field 'sample_token'")
            items.append((_token(rec["sample_token"], f"{path}: results[{i}]"), rec.get("vectors")))
        return items
    raise FileFormatError(f"{path}: field 'results' must be an object or a list, got {type(results).__name__}")


@gc_paused()  # building frames creates hundreds of thousands of objects, none garbage
def load_maptr(pred_path, gt_path, classes: ClassTable | None = None) -> list[MapFrame]:
    """Read MapTR's submission and ground-truth files into frames paired by sample token.

    Args:
        pred_path: predictions ``{"results": ...}``.
        gt_path: ground truth ``{"GTs": [...]}``.
        classes: class table (``type`` ids are checked against it; default MapTR's three).

    Returns:
        One :class:`~geomap.data.MapFrame` per ground-truth record, in the ground-truth file's order.

    Raises:
        ValueError: malformed files, duplicated or unmatched sample tokens, bad vectors.
    """
    table = ClassTable.from_config(classes) if classes is not None else DEFAULT_CLASSES
    pred = read_json(pred_path)
    gt = read_json(gt_path)
    if not isinstance(pred, dict) or "results" not in pred:
        raise FileFormatError(f"{pred_path}: missing field 'results' (MapTR's submission layout)")
    if not isinstance(gt, dict) or "GTs" not in gt:
        raise FileFormatError(f"{gt_path}: missing field 'GTs' (MapTR's ground-truth layout)")
    if not isinstance(gt["GTs"], list):
        raise FileFormatError(f"{gt_path}: field 'GTs' must be a list, got {type(gt['GTs']).__name__}")
    if not gt["GTs"]:
        raise FileFormatError(f"{gt_path}: field 'GTs': no frames (an empty list)")
    preds = {}
    for tok, vec in _records(pred["results"], pred_path):
        if tok in preds:
            raise FileFormatError(f"{pred_path}: duplicated sample_token {tok!r}")
        preds[tok] = vec
    frames = []
    seen = set()
    for i, rec in enumerate(gt["GTs"]):
        if not isinstance(rec, dict) or "sample_token" not in rec:
            raise FileFormatError(f"{gt_path}: GTs[{i}]: missing field 'sample_token'")
        tok = _token(rec["sample_token"], f"{gt_path}: GTs[{i}]")
        if tok in seen:
            raise FileFormatError(f"{gt_path}: duplicated sample_token {tok!r}")
        seen.add(tok)
        if tok not in preds:
            raise FileFormatError(f"{pred_path}: field 'results' has no predictions for sample_token {tok!r} "
                                  f"(GTs[{i}] of {gt_path})")
        gvec, pvec = rec.get("vectors", []), preds[tok]
        if not isinstance(gvec, list):
            raise FileFormatError(f"{gt_path}: frame {i} ({tok}): field 'vectors' must be a list")
        if not isinstance(pvec, list):
            raise FileFormatError(f"{pred_path}: frame {tok}: field 'vectors' must be a list")
        g = [_vector(v, f"{gt_path}: frame {i} ({tok}), vectors[{k}]", table, False) for k, v in enumerate(gvec)]
        d = [_vector(v, f"{pred_path}: frame {tok}, vectors[{k}]", table, True) for k, v in enumerate(pvec)]
        frames.append(MapFrame(gt=g, dt=d, sample_token=tok))
    extra = [t for t in preds if t not in seen]
    if extra:
        raise FileFormatError(f"{pred_path}: sample_token {extra[0]!r} has no ground truth in field 'GTs' of "
                              f"{gt_path} ({len(extra)} unmatched)")
    return frames


def write_maptr(frames, pred_path, gt_path, classes: ClassTable | None = None, meta: dict | None = None) -> None:
    """Write frames as MapTR's submission and ground-truth files (readable by MapTR's evaluator).

    Frames without ``sample_token`` get ``"frame_<index>"``.

    Args:
        frames: iterable of :class:`~geomap.data.MapFrame` or toolkit dicts.
        pred_path: predictions file to write.
        gt_path: ground-truth file to write.
        classes: class table for ``cls_name`` (default MapTR's three).
        meta: the submission's ``"meta"`` (default camera-only modality).
    """
    table = ClassTable.from_config(classes) if classes is not None else DEFAULT_CLASSES
    results, gts = {}, []
    for i, f in enumerate(frames):
        f = _as_frame(f, i)
        tok = f.sample_token if f.sample_token is not None else f"frame_{i:06d}"
        if tok in results:
            raise ValueError(f"frame {i}: duplicated sample_token {tok!r}")
        for e in f.gt + f.dt:
            if e.class_id not in table:
                raise ValueError(f"frame {i} ({tok}): unknown class id {e.class_id}")
        results[tok] = {"vectors": [{"pts": e.points.tolist(), "pts_num": len(e.points),
                                     "cls_name": table.name(e.class_id), "type": e.class_id,
                                     "confidence_level": e.score} for e in f.dt]}
        gts.append({"sample_token": tok, "vectors": [{"pts": e.points.tolist(), "pts_num": len(e.points),
                                                       "cls_name": table.name(e.class_id), "type": e.class_id}
                                                      for e in f.gt]})
    if meta is None:
        meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    write_json({"meta": meta, "results": results}, pred_path)
    write_json({"GTs": gts}, gt_path)
