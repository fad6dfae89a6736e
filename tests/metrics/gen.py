"""Generated frames that exercise the protocols' corner cases (toolkit dict layout).

ties in scores, coordinates on exact pixel halves, classes absent from gt or dt, single-point
instances, points off the canvas, > 100 predictions in a frame, reversed and truncated
predictions, duplicates.
"""
from __future__ import annotations

import numpy as np

PX = 0.125  # metres per pixel of the AP_raster canvas


def _walk(rng, n, start=None, step=2.0):
    p0 = rng.uniform([-14, -29], [14, 29]) if start is None else np.asarray(start, float)
    heading = rng.uniform(0, 2 * np.pi)
    pts = [p0]
    for _ in range(n - 1):
        heading += rng.normal(0, 0.3)
        pts.append(pts[-1] + step * np.array([np.cos(heading), np.sin(heading)]))
    return np.array(pts)


def _crossing(rng):
    c = rng.uniform([-12, -25], [12, 25])
    w, h = rng.uniform(2, 8), rng.uniform(2, 5)
    a = rng.uniform(0, np.pi)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    box = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2
    return c + box @ R.T


def _on_halves(rng, pts):
    """Snap to coordinates whose pixel value is an exact half (round half to even matters)."""
    col = np.round((pts[:, 0] + 15) / PX) + 0.5
    row = np.round((pts[:, 1] + 30) / PX) + 0.5
    return np.stack([col * PX - 15, row * PX - 30], 1)


def make_gt(rng, cls):
    if cls == 1:
        pts = _crossing(rng)
    else:
        pts = _walk(rng, int(rng.integers(2, 20)), step=float(rng.uniform(0.5, 4)))
    if rng.random() < 0.2:
        pts = _on_halves(rng, pts)
    return pts


def perturb(rng, pts, sigma):
    q = pts + rng.normal(0, sigma, pts.shape)
    r = rng.random()
    if r < 0.15:
        q = q[::-1]
    elif r < 0.25 and len(q) > 3:
        q = q[: int(rng.integers(2, len(q)))]
    return q


def make_frames(seed, n_frames=20, many=False, with_singletons=True, classes=(0, 1, 2)):
    rng = np.random.default_rng(seed)
    frames = []
    score_pool = np.round(rng.random(8), 2)  # few distinct values: many ties
    for f in range(n_frames):
        gt, dt = [], []
        for cls in classes:
            if rng.random() < 0.15:  # class absent from gt in this frame
                ng = 0
            else:
                ng = int(rng.integers(1, 5))
            for _ in range(ng):
                g = make_gt(rng, cls)
                if rng.random() < 0.1:  # off the canvas (partly or fully)
                    g = g + rng.choice([-1, 1]) * np.array([rng.uniform(10, 40), rng.uniform(0, 60)])
                gt.append({"class": cls, "pts": g.tolist()})
                for _ in range(int(rng.integers(0, 3))):
                    sc = float(rng.choice(score_pool)) if rng.random() < 0.5 else float(rng.random())
                    dt.append({"class": cls, "pts": perturb(rng, g, rng.uniform(0.02, 1.5)).tolist(), "score": sc})
                if rng.random() < 0.1:  # exact duplicate prediction and duplicate gt
                    dt.append({"class": cls, "pts": g.tolist(), "score": 0.5})
                    dt.append({"class": cls, "pts": g.tolist(), "score": 0.5})
            n_fp = int(rng.integers(0, 4)) if not (many and f % 7 == 0) else 130
            for _ in range(n_fp):
                g = make_gt(rng, cls)
                dt.append({"class": cls, "pts": g.tolist(), "score": float(rng.choice(score_pool))})
            if with_singletons and rng.random() < 0.1:  # single-point prediction (dropped by both)
                dt.append({"class": cls, "pts": [rng.uniform(-10, 10, 2).tolist()], "score": 0.9})
        if rng.random() < 0.1:
            rng.shuffle(dt)
        frames.append({"gt": gt, "dt": dt})
    return frames


def add_single_point_gts(frames, seed):
    """Add 1-point ground truths (valid for AP_raster, an error for AP_Chamfer)."""
    rng = np.random.default_rng(seed)
    out = []
    for fr in frames:
        gt = list(fr["gt"])
        if rng.random() < 0.5:
            gt.append({"class": int(rng.integers(0, 3)), "pts": [rng.uniform(-10, 10, 2).tolist()]})
        out.append({"gt": gt, "dt": fr["dt"]})
    return out
