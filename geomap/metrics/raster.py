"""AP_raster: the MapVR paper's rasterization-based metric, exact and fast.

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

from dataclasses import dataclass

import cv2
import numpy as np

from ._pool import worker_pool
from ._frames import PackedFrame, begin_evaluation, chunked
from .config import RasterConfig, config_or_default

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


def _pixels(pts, canvas):
    """The toolkit's metres -> int pixel mapping: :meth:`geomap.render.Canvas.toolkit_pixels`
    (numpy.around half to even, no centre offset, no y flip), as float64 for the range check.
    Points beyond 1e15 m are reported as off-canvas before the integer cast could overflow."""
    if np.abs(pts).max() > 1e15:
        return np.full(pts.shape, np.inf)
    return canvas.toolkit_pixels(pts).astype(np.float64)


_KERNELS: dict = {}
if hasattr(np, "bitwise_count"):  # numpy >= 2.0

    def _popcount(a) -> int:
        return int(np.bitwise_count(a).sum(dtype=np.int64))
else:  # pragma: no cover
    _POP8 = np.array([bin(i).count("1") for i in range(256)], np.int64)

    def _popcount(a) -> int:
        return int(_POP8[a].sum())


def _side_pixels(pts, off, canvas, where, key):
    """Toolkit int pixels of all points of one side, and per-instance point bounds."""
    n = len(off) - 1
    if len(pts) == 0:
        return np.zeros((0, 2), np.int32), [0] * n, [0] * n, [0] * n, [0] * n
    pix = _pixels(pts, canvas)
    big = np.abs(pix).max(axis=1) > _INT_LIMIT
    if big.any():
        k = int(np.searchsorted(off, np.flatnonzero(big)[0], side="right") - 1)
        raise ValueError(f"{where}, {key}[{k}], field 'pts': coordinates too far off the canvas for "
                         f"OpenCV's int32 rasterizer (|pixel| > {_INT_LIMIT})")
    pix = pix.astype(np.int32)
    starts = off[:-1]
    ne = np.flatnonzero(off[1:] > starts)
    x0 = np.zeros(n, np.int64)
    x1 = np.zeros(n, np.int64)
    y0 = np.zeros(n, np.int64)
    y1 = np.zeros(n, np.int64)
    if len(ne):
        st = starts[ne]
        x0[ne] = np.minimum.reduceat(pix[:, 0], st)
        x1[ne] = np.maximum.reduceat(pix[:, 0], st)
        y0[ne] = np.minimum.reduceat(pix[:, 1], st)
        y1[ne] = np.maximum.reduceat(pix[:, 1], st)
    return pix, x0.tolist(), x1.tolist(), y0.tolist(), y1.tolist()


def _render_side(side, off, idx, is_polygon, dil, h, w):
    """Render instances ``idx`` in their dilated boxes as row-packed bits.

    Returns a list of ``(bits (rows, bytes) uint8, row0, byte0, area)`` or ``None`` (no pixel).
    Boxes start on a canvas column that is a multiple of 8, so the packed bytes of all
    instances line up with the canvas bytes. The pixels are exactly the full-canvas toolkit
    masks (see :func:`geomap.render.hard_render_local` for why a box reproduces OpenCV's
    clipping)."""
    pix, x0, x1, y0, y1 = side
    m = dil // 2 + 2
    a = (dil - 1) // 2
    kern = _KERNELS.get(dil)
    if kern is None:
        kern = _KERNELS[dil] = np.ones((dil, dil), np.uint8)
    out = []
    offl = off.tolist()
    for k in idx.tolist():
        s, e = offl[k], offl[k + 1]
        if e == s or (e - s == 1 and not is_polygon):
            out.append(None)
            continue
        c0 = max(0, x0[k] - m) & ~7
        c1 = min(w - 1, (x1[k] + m) | 7)
        r0 = max(0, y0[k] - m)
        r1 = min(h - 1, y1[k] + m)
        if c0 > c1 or r0 > r1:
            out.append(None)
            continue
        buf = np.zeros((r1 - r0 + 1, c1 - c0 + 1), np.uint8)
        local = pix[s:e]
        if c0 or r0:
            local = local - (c0, r0)
            local = local.astype(np.int32, copy=False)
        if is_polygon:
            cv2.fillPoly(buf, [local], 1)
        else:
            cv2.polylines(buf, [local], False, 1, 1)
        if dil > 1:
            buf = cv2.dilate(buf, kern, anchor=(a, a), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        area = cv2.countNonZero(buf)
        out.append((np.packbits(buf, axis=1), r0, c0 >> 3, area) if area else None)
    return out


def _inter(a, b) -> int:
    A, ra, ba, _ = a
    B, rb, bb, _ = b
    r_lo = max(ra, rb)
    r_hi = min(ra + A.shape[0], rb + B.shape[0])
    if r_lo >= r_hi:
        return 0
    b_lo = max(ba, bb)
    b_hi = min(ba + A.shape[1], bb + B.shape[1])
    if b_lo >= b_hi:
        return 0
    return _popcount(A[r_lo - ra:r_hi - ra, b_lo - ba:b_hi - ba] & B[r_lo - rb:r_hi - rb, b_lo - bb:b_hi - bb])


def _ious_and_frame_iou(dts, gts, h, w):
    """IoU matrix (D, G) of the dilated masks and the frame IoU of their unions (packed bits)."""
    D, G = len(dts), len(gts)
    ious = np.zeros((D, G))
    live_g = [(j, gts[j]) for j in range(G) if gts[j] is not None]
    live_d = [(i, dts[i]) for i in range(D) if dts[i] is not None]
    if not live_g or not live_d:
        return ious, 0.0
    # only boxes that overlap can intersect
    gb = np.array([(g[1], g[1] + g[0].shape[0], g[2], g[2] + g[0].shape[1]) for _, g in live_g])
    db = np.array([(d[1], d[1] + d[0].shape[0], d[2], d[2] + d[0].shape[1]) for _, d in live_d])
    ov = ((db[:, None, 0] < gb[None, :, 1]) & (gb[None, :, 0] < db[:, None, 1])
          & (db[:, None, 2] < gb[None, :, 3]) & (gb[None, :, 2] < db[:, None, 3]))
    for a, b in zip(*np.nonzero(ov)):
        i, d = live_d[a]
        j, g = live_g[b]
        it = _inter(d, g)
        if it:
            ious[i, j] = it / float(d[3] + g[3] - it)
    nb = (w + 7) // 8
    gu = np.zeros((h, nb), np.uint8)
    du = np.zeros((h, nb), np.uint8)
    for canvas, items in ((gu, live_g), (du, live_d)):
        for _, (bits, r, b, _) in items:
            v = canvas[r:r + bits.shape[0], b:b + bits.shape[1]]
            np.bitwise_or(v, bits, out=v)
    inter = _popcount(gu & du)
    if inter == 0:
        return ious, 0.0
    return ious, inter / float(_popcount(gu | du))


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
        self.canvas = cfg.canvas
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
    gside = _side_pixels(f.gt_pts, f.gt_off, comp.canvas, f.where, "gt")
    dside = _side_pixels(f.dt_pts, f.dt_off, comp.canvas, f.where, "dt")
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
            gts = _render_side(gside, f.gt_off, g_idx, is_poly, dil, h, w)
            dts = _render_side(dside, f.dt_off, d_idx, is_poly, dil, h, w)
            ious, fiou = _ious_and_frame_iou(dts, gts, h, w)
            matched = _match(ious, thr, len(gts))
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
        self.config = config = config_or_default(config, RasterConfig)
        self._comp = _Compiled(config)
        self._per_class = {fam: {cid: [] for cid in self._comp.families[fam][0].values()} for fam in FAMILIES}
        self._count = 0

    def evaluate(self, frame, index: int | None = None):
        """Evaluate one frame without adding it.

        Args:
            frame: a ``MapFrame``, a toolkit dict or a ``PackedFrame``.
            index: frame index for error messages (default: the number of frames added so far).

        Returns:
            Per family ``{class_id: per-class record or None}``, to pass to :meth:`add_result`.
        """
        from ._frames import pack_frame
        if not isinstance(frame, PackedFrame):
            frame = pack_frame(frame, self._count if index is None else index, self.config.classes)
        return _evaluate_frame(frame, self._comp)

    def add_result(self, frame_result) -> None:
        """Add the output of :meth:`evaluate` (frames must be added in order).

        Args:
            frame_result: the value returned by :meth:`evaluate` for one frame.
        """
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
        """Accumulate and summarize, as the toolkit's ``summarize``.

        Returns:
            ``{"line": {...}, "polygon": {...}}`` with the toolkit's keys (see :func:`ap_raster`).
        """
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

    Raises:
        ValueError: no frames (as :func:`~geomap.metrics.ap_chamfer`), or a malformed frame.

    Example:
        >>> ap_raster([{"gt": [{"class": 2, "pts": [[0, 0], [0, 20]]}], "dt": []}])["line"]["AR,0.25:0.50,all,100"]
        0.0
    """
    ev = evaluator if evaluator is not None else RasterEvaluator(config)
    if evaluator is not None and config is not None and evaluator.config != config:
        raise ValueError("config: differs from the evaluator's config")
    packed, bar = begin_evaluation(frames, ev.config.classes, workers, progress, "AP_raster")
    n = 0
    try:
        if workers == 1:
            for f in packed:
                ev.add_result(_evaluate_frame(f, ev._comp))
                bar.update(1)
                n += 1
        else:
            with worker_pool(workers, preload=("geomap.metrics.raster",)) as pool:
                jobs = ((chunk, ev._comp) for chunk in chunked(packed, 64))
                for results in pool.imap(_evaluate_chunk, jobs):
                    for r in results:
                        ev.add_result(r)
                    bar.update(len(results))
                    n += len(results)
    finally:
        bar.close()
    if n == 0:
        raise ValueError("frames: expected at least one frame, got none (AP of no frames is undefined)")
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
