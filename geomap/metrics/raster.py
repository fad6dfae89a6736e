"""AP_raster: the MapVR paper's rasterization-based metric (``spec/ap_raster.md``), exact and fast.

Every number equals the public toolkit's (``MapVectorizationEvalToolkit``): the same OpenCV
scanline masks, the same 5 x 5 dilation, plain mask IoU, COCO-style greedy matching (ties to
the later ground truth), stable sorts and the toolkit's 101-point sampling quirk. What differs
is the cost: each instance is rendered only inside its dilated bounding box
(:func:`geomap.render.hard_render_local`), IoU is computed only for boxes that overlap, and
frames are independent (``workers`` processes).

>>> from geomap.data import MapElement, MapFrame
>>> gt = [MapElement(0, [[-5.0, -10.0], [-5.0, 10.0]])]
>>> dt = [MapElement(0, [[-5.0, -10.0], [-5.0, 10.0]], score=0.9)]
>>> res = ap_raster([MapFrame(gt=gt, dt=dt)])
>>> res["line"]["AP,0.25:0.50,divider,100"], res["line"]["AP,0.25:0.50,boundary,100"]
(1.0, -1)
>>> raster_summary(res)
{'divider': 1.0, 'mean': 1.0}
"""
from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass

import cv2
import numpy as np
from tqdm.auto import tqdm

from ..render.hard import _render_local
from ._frames import PackedFrame, chunked, frame_count, iter_packed
from .config import RasterConfig

__all__ = ["ap_raster", "raster_summary", "RasterEvaluator", "FAMILIES"]

FAMILIES = ("line", "polygon")
_INT_LIMIT = 2**29


@dataclass
class _ClassFrame:
    """Per frame and class: what the accumulation needs."""

    scores: np.ndarray  # (D,) sorted descending (stable), cut at maxDet
    matched: np.ndarray  # (T, D) bool
    n_gt: int
    frame_iou: float


def _pixels(pts, cfg: RasterConfig):
    """The toolkit's metres -> int pixel mapping (numpy.around, no centre offset)."""
    x = (pts[:, 0] - cfg.x_range[0]) / (cfg.x_range[1] - cfg.x_range[0]) * cfg.width
    y = (pts[:, 1] - cfg.y_range[0]) / (cfg.y_range[1] - cfg.y_range[0]) * cfg.height
    out = np.empty((len(pts), 2), np.float64)
    out[:, 0] = np.around(x)
    out[:, 1] = np.around(y)
    return out


def _render_all(pix, off, idx, is_polygon, dilation, h, w, where, key):
    """Render instances ``idx``; returns lists of (crop, r0, c0, area)."""
    out = []
    for k in idx:
        p = pix[off[k]:off[k + 1]]
        if len(p) and (np.abs(p).max() > _INT_LIMIT):
            raise ValueError(f"{where}, {key}[{k}], field 'pts': coordinates too far off the canvas for "
                             f"OpenCV's int32 rasterizer (|pixel| > {_INT_LIMIT})")
        crop, (r0, c0) = _render_local(p.astype(np.int32), h, w, is_polygon, dilation, 1, cv2.LINE_8, 0, tight=False)
        out.append((crop, r0, c0, int(np.count_nonzero(crop)) if crop.size else 0))
    return out


def _iou_pair(a, b):
    ca, ra, xa, na = a
    cb, rb, xb, nb = b
    if na == 0 or nb == 0:
        return 0.0
    r0 = max(ra, rb)
    r1 = min(ra + ca.shape[0], rb + cb.shape[0])
    if r0 >= r1:
        return 0.0
    c0 = max(xa, xb)
    c1 = min(xa + ca.shape[1], xb + cb.shape[1])
    if c0 >= c1:
        return 0.0
    inter = int(np.count_nonzero(ca[r0 - ra:r1 - ra, c0 - xa:c1 - xa] & cb[r0 - rb:r1 - rb, c0 - xb:c1 - xb]))
    if inter == 0:
        return 0.0
    return inter / float(na + nb - inter)


def _union_iou(gts, dts):
    """IoU of the union of ``gts`` masks against the union of ``dts`` masks."""
    items = [g for g in gts if g[3]] + [d for d in dts if d[3]]
    if not items:
        return 0.0
    r0 = min(i[1] for i in items)
    c0 = min(i[2] for i in items)
    r1 = max(i[1] + i[0].shape[0] for i in items)
    c1 = max(i[2] + i[0].shape[1] for i in items)
    a = np.zeros((r1 - r0, c1 - c0), np.uint8)
    b = np.zeros_like(a)
    for buf, side in ((a, gts), (b, dts)):
        for crop, r, c, n in side:
            if n:
                v = buf[r - r0:r - r0 + crop.shape[0], c - c0:c - c0 + crop.shape[1]]
                np.bitwise_or(v, crop, out=v)
    inter = int(np.count_nonzero(a & b))
    if inter == 0:
        return 0.0
    return inter / float(np.count_nonzero(a | b))


def _match(ious, thresholds, n_gt):
    """Greedy COCO matching per threshold; ties go to the later ground truth (the toolkit's ``<``)."""
    d_count = ious.shape[0]
    matched = np.zeros((len(thresholds), d_count), bool)
    if d_count == 0 or n_gt == 0:
        return matched
    dense = min(thresholds) <= 0
    rows = [list(range(n_gt)) if dense else np.flatnonzero(ious[d] > 0).tolist() for d in range(d_count)]
    vals = ious.tolist()
    for t_i, t in enumerate(thresholds):
        taken = [False] * n_gt
        base = min(t, 1 - 1e-10)
        mrow = matched[t_i]
        for d in range(d_count):
            best = base
            m = -1
            row = vals[d]
            for g in rows[d]:
                if taken[g]:
                    continue
                v = row[g]
                if v < best:
                    continue
                best = v
                m = g
            if m >= 0:
                taken[m] = True
                mrow[d] = True
    return matched


class _Compiled:
    """Per-family settings resolved once (picklable for worker processes)."""

    def __init__(self, cfg: RasterConfig):
        self.cfg = cfg
        self.max_det = max(cfg.max_dets)
        self.families = {}
        for fam in FAMILIES:
            classes = cfg.family_classes(fam)
            dil = cfg.dilation_line if fam == "line" else cfg.dilation_polygon
            thr = cfg.iou_thresholds_line if fam == "line" else cfg.iou_thresholds_polygon
            score = cfg.score_threshold_line if fam == "line" else cfg.score_threshold_polygon
            self.families[fam] = (classes, max(1, int(dil)), thr, score)


def _evaluate_frame(f: PackedFrame, comp: _Compiled):
    """Per family: ``{class_id: _ClassFrame | None}``."""
    cfg = comp.cfg
    h, w = cfg.height, cfg.width
    gpix = _pixels(f.gt_pts, cfg) if len(f.gt_pts) else f.gt_pts
    dpix = _pixels(f.dt_pts, cfg) if len(f.dt_pts) else f.dt_pts
    dt_len = np.diff(f.dt_off)
    out = {}
    for fam, (classes, dil, thr, score_thr) in comp.families.items():
        res = {}
        is_poly = fam == "polygon"
        keep = (f.dt_score >= score_thr) & (dt_len >= 2)
        for cid in classes.values():
            g_idx = np.flatnonzero(f.gt_cls == cid)
            d_idx = np.flatnonzero((f.dt_cls == cid) & keep)
            if len(g_idx) == 0 and len(d_idx) == 0:
                res[cid] = None
                continue
            order = np.argsort(-f.dt_score[d_idx], kind="mergesort")[:comp.max_det]
            d_idx = d_idx[order]
            scores = f.dt_score[d_idx]
            gts = _render_all(gpix, f.gt_off, g_idx, is_poly, dil, h, w, f.where, "gt")
            dts = _render_all(dpix, f.dt_off, d_idx, is_poly, dil, h, w, f.where, "dt")
            ious = np.zeros((len(dts), len(gts)))
            for i, d in enumerate(dts):
                for j, g in enumerate(gts):
                    ious[i, j] = _iou_pair(d, g)
            matched = _match(ious, thr, len(gts))
            fiou = _union_iou(gts, dts) if (gts and dts) else 0.0
            res[cid] = _ClassFrame(scores, matched, len(gts), fiou)
        out[fam] = res
    return out


def _evaluate_chunk(args):
    frames, comp = args
    return [_evaluate_frame(f, comp) for f in frames]


class RasterEvaluator:
    """Streaming AP_raster: ``add`` frames (packed or not), then ``result()``.

    Args:
        config: the :class:`RasterConfig`.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> ev = RasterEvaluator()
        >>> ev.add_result(ev.evaluate(MapFrame(gt=[MapElement(1, [[0, 0], [2, 0], [2, 2]])])))
        >>> ev.result()["polygon"]["AP,0.50:0.75,ped_crossing,100"]
        0.0
    """

    def __init__(self, config: RasterConfig | None = None):
        if config is None:
            config = RasterConfig()
        if not isinstance(config, RasterConfig):
            raise TypeError(f"config: expected a RasterConfig, got {type(config).__name__}")
        self.config = config
        self._comp = _Compiled(config)
        self._per_class = {fam: {cid: [] for cid in self._comp.families[fam][0].values()} for fam in FAMILIES}
        self._count = 0

    def evaluate(self, frame, index: int | None = None):
        """Evaluate one frame (``MapFrame``, toolkit dict or ``PackedFrame``); see :meth:`add_result`."""
        from ._frames import pack_frame
        if not isinstance(frame, PackedFrame):
            frame = pack_frame(frame, self._count if index is None else index, self.config.classes)
        return _evaluate_frame(frame, self._comp)

    def add_result(self, frame_result) -> None:
        """Add the output of :meth:`evaluate` (in frame order)."""
        for fam, res in frame_result.items():
            for cid, cf in res.items():
                if cf is not None:
                    self._per_class[fam][cid].append(cf)
        self._count += 1

    # -- accumulation (the toolkit's _accumulate / summarize) -----------------------------
    def _accumulate(self, fam):
        classes, _, thr, _ = self._comp.families[fam]
        thr_arr = np.asarray(thr, dtype=np.float64)
        rec_thrs = np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1)
        T, R, K, M = len(thr), len(rec_thrs), len(classes), len(self.config.max_dets)
        precision = -np.ones((T, R, K, M))
        recall = -np.ones((T, K, M))
        for k, cid in enumerate(classes.values()):
            E = self._per_class[fam][cid]
            if not E:
                continue
            npig = sum(e.n_gt for e in E)
            for m, max_det in enumerate(self.config.max_dets):
                if npig == 0:
                    continue
                scores = np.concatenate([e.scores[:max_det] for e in E])
                inds = np.argsort(-scores, kind="mergesort")
                dtm = np.concatenate([e.matched[:, :max_det] for e in E], axis=1)[:, inds]
                tps = np.cumsum(dtm, axis=1).astype(np.float64)
                fps = np.cumsum(~dtm, axis=1).astype(np.float64)
                nd = tps.shape[1]
                for t in range(T):
                    tp, fp = tps[t], fps[t]
                    rc = tp / npig
                    pr = tp / (fp + tp + np.spacing(1))
                    recall[t, k, m] = rc[-1] if nd else 0
                    q = np.zeros(R)
                    if nd:
                        pr = np.maximum.accumulate(pr[::-1])[::-1]
                        pi = np.searchsorted(rc, rec_thrs, side="left")
                        ok = pi < nd
                        q[ok] = pr[pi[ok]]
                    precision[t, :, k, m] = q
        return precision, recall, thr_arr

    def curves(self) -> dict:
        """Precision sampled at the 101 recall points, per family and class, at the largest
        maxDet: ``{family: {class_name: (recall_points (101,), precision (T, 101), thresholds)}}``
        (classes without ground truth are left out)."""
        out = {}
        rec_thrs = np.linspace(0.0, 1.00, 101)
        for fam in FAMILIES:
            classes = self._comp.families[fam][0]
            if not classes:
                continue
            precision, _, thr = self._accumulate(fam)
            m = self.config.max_dets.index(max(self.config.max_dets))
            out[fam] = {name: (rec_thrs, precision[:, :, k, m].copy(), thr)
                        for k, name in enumerate(classes) if (precision[:, :, k, m] > -1).any()}
        return out

    def result(self) -> dict:
        """The toolkit's result layout ``{"line": {...}, "polygon": {...}}``."""
        out = {}
        for fam in FAMILIES:
            classes = self._comp.families[fam][0]
            if not classes:
                continue
            precision, recall, thr = self._accumulate(fam)
            cat_ids = list(classes.values())
            res = {}
            for kind, iou_thr, cat, max_det in self.config.query(fam):
                if cat != "all" and cat not in classes:
                    raise ValueError(f"{fam}_query: class {cat!r} is not a {fam} class of the table ({list(classes)})")
                if max_det not in self.config.max_dets:
                    raise ValueError(f"{fam}_query: maxDet {max_det} not in max_dets {self.config.max_dets}")
                mind = [i for i, md in enumerate(self.config.max_dets) if md == max_det]
                if iou_thr == "all":
                    t_sel = None
                    thr_str = "{:0.2f}:{:0.2f}".format(thr[0], thr[-1])
                else:
                    t_sel = np.flatnonzero(np.abs(thr - float(iou_thr)) <= 1e-9)
                    if len(t_sel) == 0:
                        raise ValueError(f"{fam}_query: IoU threshold {iou_thr} is not one of {thr.tolist()}")
                    thr_str = "{:0.2f}".format(float(iou_thr))
                s = precision if kind == "AP" else recall
                if t_sel is not None:
                    s = s[t_sel]
                if cat != "all":
                    kk = [cat_ids.index(classes[cat])]
                    s = s[:, :, kk, :] if kind == "AP" else s[:, kk, :]
                s = s[..., mind]
                sel = s[s > -1]
                val = -1 if len(sel) == 0 else float(np.mean(sel))
                res[",".join([kind, thr_str, cat, str(max_det)])] = val
            for name, cid in classes.items():
                ious = [e.frame_iou for e in self._per_class[fam][cid]]
                res[f"Frame mIoU,{name}"] = float(np.mean(ious)) if ious else -1
            out[fam] = res
        return out


def ap_raster(frames, config: RasterConfig | None = None, *, progress: bool = False, workers: int = 1,
              evaluator: RasterEvaluator | None = None) -> dict:
    """AP_raster over an iterable of frames, with the toolkit's result layout.

    Args:
        frames: iterable of :class:`~geomap.data.MapFrame` or toolkit dicts
            (``{"gt": [{"class", "pts"}], "dt": [{"class", "pts", "score"}]}``), streamed.
        config: :class:`RasterConfig` (default: the published settings).
        progress: show a tqdm progress bar.
        workers: processes over frames (1 = in this process).
        evaluator: optional :class:`RasterEvaluator` to fill (e.g. to get :meth:`~RasterEvaluator.curves`).

    Returns:
        ``{"line": {"AP,0.25:0.50,all,100": ap, ..., "Frame mIoU,divider": miou, ...},
        "polygon": {...}}``; values in [0, 1], ``-1`` for a class without ground truth.

    Example:
        >>> ap_raster([{"gt": [{"class": 2, "pts": [[0, 0], [0, 20]]}], "dt": []}])["line"]["AR,0.25:0.50,all,100"]
        0.0
    """
    ev = evaluator if evaluator is not None else RasterEvaluator(config)
    if evaluator is not None and config is not None and evaluator.config != config:
        raise ValueError("config: differs from the evaluator's config")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    total = frame_count(frames)
    packed = iter_packed(frames, ev.config.classes)
    bar = tqdm(total=total, disable=not progress, desc="AP_raster", unit="frame")
    try:
        if workers == 1:
            for f in packed:
                ev.add_result(_evaluate_frame(f, ev._comp))
                bar.update(1)
        else:
            ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
            with ctx.Pool(workers) as pool:
                jobs = ((chunk, ev._comp) for chunk in chunked(packed, 64))
                for results in pool.imap(_evaluate_chunk, jobs):
                    for r in results:
                        ev.add_result(r)
                    bar.update(len(results))
    finally:
        bar.close()
    return ev.result()


def raster_summary(result: dict) -> dict:
    """The paper's per-class AP_raster (AP over all thresholds, largest maxDet) and their mean.

    Args:
        result: the output of :func:`ap_raster`.

    Returns:
        ``{class_name: ap, ..., "mean": m}`` over classes with ground truth (``-1`` entries
        are left out; ``mean`` is ``-1`` when none is present).

    Example:
        >>> raster_summary({"line": {"AP,0.25:0.50,divider,100": 0.5, "AP,0.25:0.50,all,100": 0.5,
        ...                          "AP,0.25:0.50,boundary,100": -1},
        ...                 "polygon": {"AP,0.50:0.75,ped_crossing,100": 0.25}})
        {'divider': 0.5, 'ped_crossing': 0.25, 'mean': 0.375}
    """
    if not isinstance(result, dict):
        raise TypeError(f"result: expected the dict of ap_raster, got {type(result).__name__}")
    best = {}
    for fam in FAMILIES:
        for key, val in result.get(fam, {}).items():
            parts = key.split(",")
            if len(parts) == 4 and parts[0] == "AP" and ":" in parts[1] and parts[2] != "all" and val != -1:
                md = int(parts[3])
                if parts[2] not in best or md > best[parts[2]][0]:
                    best[parts[2]] = (md, float(val))
    out = {name: v for name, (_, v) in best.items()}
    vals = list(out.values())
    out["mean"] = float(np.mean(vals)) if vals else -1
    return out
