"""Slow, obviously-correct implementations of both protocols, written from the specs.

``spec/ap_raster.md``: full-canvas float masks per instance, OpenCV polylines/fillPoly,
scikit-image grey dilation, pycocotools RLE IoU, per-frame Python loops.
``spec/ap_chamfer.md``: shapely resampling per instance (``LineString.interpolate``), shapely
buffers + intersects per pair, scipy ``cdist`` per pair, NumPy quicksort accumulation.

Inputs are toolkit frame dicts ``{"gt": [{"class", "pts"}], "dt": [{"class", "pts", "score"}]}``.
Nothing here is imported by the library; the tests compare the library against it.
"""
from __future__ import annotations

import cv2
import numpy as np
from pycocotools import mask as mask_utils
from scipy.spatial import distance
from shapely.geometry import CAP_STYLE, JOIN_STYLE, LineString
from skimage.morphology import dilation

try:  # scikit-image >= 0.25
    from skimage.morphology import footprint_rectangle

    def _square(k):
        return footprint_rectangle((k, k))
except ImportError:  # pragma: no cover
    from skimage.morphology import square as _square

LINE_CLASSES = {"divider": 0, "boundary": 2}
POLYGON_CLASSES = {"ped_crossing": 1}
PC_RANGE = (-15.0, -30.0, 15.0, 30.0)


# ---------------------------------------------------------------------------------------------
# AP_raster
# ---------------------------------------------------------------------------------------------
def rasterize(pts, is_polygon, height=480, width=240, pc_range=PC_RANGE, dil=5):
    p = np.array(pts, dtype=np.float64).reshape(-1, 2)
    col = (p[:, 0] - pc_range[0]) / (pc_range[2] - pc_range[0]) * width
    row = (p[:, 1] - pc_range[1]) / (pc_range[3] - pc_range[1]) * height
    ipts = np.stack([np.around(col), np.around(row)], axis=1).astype(np.int32)
    mask = np.zeros((height, width), dtype=np.float64)
    if len(ipts):
        if is_polygon:
            cv2.fillPoly(mask, [ipts], 1)
        else:
            cv2.polylines(mask, [ipts], False, 1, 1)
    mask = (mask > 0).astype(np.float64)
    if dil > 0:
        mask = dilation(mask, _square(dil))
    return mask


def _rle(m):
    return mask_utils.encode(np.asfortranarray((m > 0).astype(np.uint8)))


def ap_raster_reference(frames, line_classes=LINE_CLASSES, polygon_classes=POLYGON_CLASSES, height=480, width=240,
                        pc_range=PC_RANGE, dil=5, score_thr=0.05, line_thrs=None, poly_thrs=None,
                        max_dets=(1, 10, 100)):
    if line_thrs is None:
        line_thrs = np.linspace(0.25, 0.50, 6)
    if poly_thrs is None:
        poly_thrs = np.linspace(0.50, 0.75, 6)
    rec_thrs = np.linspace(0.0, 1.0, 101)
    out = {}
    for fam, classes, thrs in (("line", line_classes, line_thrs), ("polygon", polygon_classes, poly_thrs)):
        is_poly = fam == "polygon"
        per_frame = []
        for fr in frames:
            gts = [g for g in fr["gt"] if g["class"] in classes.values()]
            dts = [d for d in fr["dt"] if d["class"] in classes.values() and d["score"] >= score_thr
                   and len(d["pts"]) >= 2]
            res = {}
            for cid in classes.values():
                g = [rasterize(x["pts"], is_poly, height, width, pc_range, dil) for x in gts if x["class"] == cid]
                dl = [x for x in dts if x["class"] == cid]
                if not g and not dl:
                    res[cid] = None
                    continue
                # stable sort by descending score, keep maxDet
                order = sorted(range(len(dl)), key=lambda i: -dl[i]["score"])[:max(max_dets)]
                dl = [dl[i] for i in order]
                d = [rasterize(x["pts"], is_poly, height, width, pc_range, dil) for x in dl]
                scores = [x["score"] for x in dl]
                if g and d:
                    ious = mask_utils.iou([_rle(m) for m in d], [_rle(m) for m in g], [0] * len(g))
                    ug = np.zeros((height, width))
                    ud = np.zeros((height, width))
                    for m in g:
                        ug = np.maximum(ug, m)
                    for m in d:
                        ud = np.maximum(ud, m)
                    inter = np.logical_and(ug > 0, ud > 0).sum()
                    union = np.logical_or(ug > 0, ud > 0).sum()
                    fiou = inter / union if inter > 0 else 0.0
                else:
                    ious = np.zeros((len(d), len(g)))
                    fiou = 0.0
                matched = np.zeros((len(thrs), len(d)), bool)
                for ti, t in enumerate(thrs):
                    gt_taken = [False] * len(g)
                    for di in range(len(d)):
                        best, m = min(t, 1 - 1e-10), -1
                        for gi in range(len(g)):
                            if gt_taken[gi] or ious[di, gi] < best:
                                continue
                            best, m = ious[di, gi], gi
                        if m >= 0:
                            gt_taken[m] = True
                            matched[ti, di] = True
                res[cid] = (np.array(scores, dtype=np.float64), matched, len(g), fiou)
            per_frame.append(res)
        K, T, R, M = len(classes), len(thrs), len(rec_thrs), len(max_dets)
        precision = -np.ones((T, R, K, M))
        recall = -np.ones((T, K, M))
        for k, cid in enumerate(classes.values()):
            E = [r[cid] for r in per_frame if r[cid] is not None]
            if not E:
                continue
            for mi, md in enumerate(max_dets):
                sc = np.concatenate([e[0][:md] for e in E])
                order = np.argsort(-sc, kind="mergesort")
                mt = np.concatenate([e[1][:, :md] for e in E], axis=1)[:, order]
                npig = sum(e[2] for e in E)
                if npig == 0:
                    continue
                for ti in range(T):
                    tp = np.cumsum(mt[ti]).astype(float)
                    fp = np.cumsum(~mt[ti]).astype(float)
                    nd = len(tp)
                    rc = tp / npig
                    pr = list(tp / (fp + tp + np.spacing(1)))
                    recall[ti, k, mi] = rc[-1] if nd else 0
                    for i in range(nd - 1, 0, -1):
                        pr[i - 1] = max(pr[i - 1], pr[i])
                    q = np.zeros(R)
                    for ri, r in enumerate(rec_thrs):
                        pi = np.searchsorted(rc, r, side="left")
                        if pi >= nd:
                            break
                        q[ri] = pr[pi]
                    precision[ti, :, k, mi] = q
        names = list(classes)

        def summ(ap, thr, cat, md):
            s = precision if ap else recall
            if thr is not None:
                s = s[np.where(np.isclose(thrs, thr))[0]]
            if cat != "all":
                kk = [names.index(cat)]
                s = s[:, :, kk, :] if ap else s[:, kk, :]
            s = s[..., [max_dets.index(md)]]
            return -1 if (s > -1).sum() == 0 else float(np.mean(s[s > -1]))

        res = {}
        rng = "{:0.2f}:{:0.2f}".format(thrs[0], thrs[-1])
        if fam == "line":
            for t in (None, thrs[0], thrs[-1]):
                for c in ["all"] + names:
                    res[f"AP,{rng if t is None else '{:0.2f}'.format(t)},{c},100"] = summ(True, t, c, 100)
            for md in max_dets:
                res[f"AR,{rng},all,{md}"] = summ(False, None, "all", md)
            for c in names:
                res[f"AR,{rng},{c},100"] = summ(False, None, c, 100)
        else:
            for c in names:
                for t in (None, thrs[0], thrs[-1]):
                    res[f"AP,{rng if t is None else '{:0.2f}'.format(t)},{c},100"] = summ(True, t, c, 100)
                for md in max_dets:
                    res[f"AR,{rng},{c},{md}"] = summ(False, None, c, md)
        for c, cid in classes.items():
            vals = [r[cid][3] for r in per_frame if r[cid] is not None]
            res[f"Frame mIoU,{c}"] = float(np.mean(vals)) if vals else -1
        out[fam] = res
    return out


# ---------------------------------------------------------------------------------------------
# AP_Chamfer
# ---------------------------------------------------------------------------------------------
def resample(pts, n=100):
    line = LineString(pts)
    dists = np.linspace(0, line.length, n)
    return np.array([list(line.interpolate(d).coords) for d in dists]).reshape(-1, 2)


def _vocap(recalls, precisions):
    mrec = np.hstack((np.zeros(1, recalls.dtype), recalls, np.ones(1, recalls.dtype)))
    mpre = np.hstack((np.zeros(1, precisions.dtype), precisions, np.zeros(1, precisions.dtype)))
    for i in range(len(mpre) - 1, 0, -1):
        mpre[i - 1] = max(mpre[i - 1], mpre[i])
    ind = np.where(mrec[1:] != mrec[:-1])[0]
    return np.float32(np.sum((mrec[ind + 1] - mrec[ind]) * mpre[ind + 1]))


def ap_chamfer_reference(frames, class_names=("divider", "ped_crossing", "boundary"), thresholds=(0.5, 1.0, 1.5),
                         n=100, width=2.0):
    aps = np.zeros((len(thresholds), len(class_names)))
    for ci, _ in enumerate(class_names):
        gens, gts_all = [], []
        for fr in frames:
            g = []
            for x in fr["gt"]:
                if x["class"] == ci:
                    g.append(resample(x["pts"], n))
            d = []
            for x in fr["dt"]:
                if x["class"] != ci or len(x["pts"]) < 2:
                    continue
                p = np.array(x["pts"], dtype=np.float64)
                d.append((p if len(p) == n else resample(p, n), x["score"]))
            gens.append(d)
            gts_all.append(g)
        for ti, thr in enumerate(thresholds):
            tps, fps, scores = [], [], []
            for d, g in zip(gens, gts_all):
                tp = np.zeros(len(d), np.float32)
                fp = np.zeros(len(d), np.float32)
                sc = np.array([s for _, s in d], dtype=np.float64)
                scores.append(sc)
                if not g:
                    fp[:] = 1
                elif d:
                    mat = np.full((len(d), len(g)), -100.0)
                    gb = [LineString(x).buffer(width, cap_style=CAP_STYLE.flat, join_style=JOIN_STYLE.mitre) for x in g]
                    for i, (p, _) in enumerate(d):
                        pb = LineString(p).buffer(width, cap_style=CAP_STYLE.flat, join_style=JOIN_STYLE.mitre)
                        for j, x in enumerate(g):
                            if pb.intersects(gb[j]):
                                dm = distance.cdist(p, x, "euclidean")
                                mat[i, j] = -(dm.min(-2).mean() + dm.min(-1).mean()) / 2
                    best = mat.max(1)
                    arg = mat.argmax(1)
                    covered = np.zeros(len(g), bool)
                    for i in np.argsort(-sc):
                        if best[i] >= -thr and not covered[arg[i]]:
                            covered[arg[i]] = True
                            tp[i] = 1
                        else:
                            fp[i] = 1
                tps.append(tp)
                fps.append(fp)
            num_gts = sum(len(g) for g in gts_all)
            order = np.argsort(-np.hstack(scores))
            tp = np.cumsum(np.hstack(tps)[order])
            fp = np.cumsum(np.hstack(fps)[order])
            eps = np.finfo(np.float32).eps
            rec = tp / np.maximum(num_gts, eps)
            prec = tp / np.maximum(tp + fp, eps)
            aps[ti, ci] = _vocap(rec, prec)
    res = {}
    for ci, name in enumerate(class_names):
        res[name] = float(aps.mean(0)[ci])
    for ci, name in enumerate(class_names):
        for ti, thr in enumerate(thresholds):
            res[f"{name}@{thr}"] = float(aps[ti, ci])
    res["mAP"] = float(aps.mean(0).mean())
    return res
