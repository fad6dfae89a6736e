"""Pictures of a run: BEV overlays, camera views with projected vectors, learning curves (PNG).

All plots use matplotlib's Agg backend and the library's palette (:mod:`geomap._palette`: one
colour per class, ground truth thick and pale, predictions thin with a dot per point, the same
in ``geomap data show``). BEV plots are in metres with the canvas extent (x right, y forward,
``origin="lower"``), the score threshold and the count of drawn predictions in the title;
camera views draw both projected onto the images with ``rig.project``.
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from geomap._io import FileFormatError, save_figure  # noqa: E402
from geomap._palette import GT_STYLE, PRED_STYLE, class_colour, style_handles  # noqa: E402
from geomap.classes import DEFAULT_CLASSES  # noqa: E402

__all__ = ["draw_bev", "save_bev", "draw_camera_views", "plot_learning_curves", "read_log",
           "prediction_counts", "drawn_line"]


def _save(fig, path, rect=(0, 0, 1, 1)) -> Path:
    """Lay out (inside ``rect``, figure fractions), write (parents created) and close a figure."""
    fig.tight_layout(rect=rect)
    try:
        return save_figure(fig, path, dpi=110)  # atomic; parents created
    finally:
        plt.close(fig)


def _colour(cid: int, classes=DEFAULT_CLASSES) -> str:
    return class_colour(int(cid), classes)


def _shown(el, score_threshold: float) -> bool:
    return el.score is None or el.score >= score_threshold


def prediction_counts(frame, score_threshold: float = 0.3) -> tuple[int, int, float | None]:
    """How many of a frame's predictions a picture draws.

    Args:
        frame: a :class:`geomap.data.MapFrame`.
        score_threshold: predictions scoring below it are not drawn (unscored ones are).

    Returns:
        ``(drawn, total, best)``: the predictions drawn, all predictions, the best score
        (``None`` without scored predictions).

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> f = MapFrame(dt=[MapElement(0, [[0, 0], [0, 5]], score=0.2), MapElement(2, [[1, 0], [1, 5]], score=0.6)])
        >>> prediction_counts(f, 0.3), prediction_counts(f, 0.9)
        ((1, 2, 0.6), (0, 2, 0.6))
    """
    scores = [float(e.score) for e in frame.dt if e.score is not None]
    drawn = sum(_shown(e, score_threshold) for e in frame.dt)
    return drawn, len(frame.dt), (max(scores) if scores else None)


def drawn_line(frame, threshold: float) -> str:
    """What a BEV picture shows: ``drew N of M predictions (best score S, threshold T)``, with a
    hint when none reaches the threshold (``geomap viz`` prints it for every picture).

    Args:
        frame: a :class:`geomap.data.MapFrame`.
        threshold: the score threshold of the picture.

    Returns:
        The line.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> f = MapFrame(dt=[MapElement(0, [[0, 0], [0, 5]], score=0.21)])
        >>> drawn_line(f, 0.3)
        'drew 0 of 1 predictions (best score 0.21, threshold 0.3): none reaches the threshold, lower it with --score'
    """
    drawn, total, best = prediction_counts(frame, threshold)
    line = (f"drew {drawn} of {total} predictions (best score {'-' if best is None else f'{best:.2f}'}, "
            f"threshold {threshold:g})")
    if total and not drawn:
        line += ": none reaches the threshold, lower it with --score"
    return line


def _threshold_title(frame, score_threshold: float) -> str:
    drawn, total, _ = prediction_counts(frame, score_threshold)
    return f"predictions with score >= {score_threshold:g}: {drawn} of {total}"


def draw_bev(frame, canvas, *, ax=None, classes=DEFAULT_CLASSES, score_threshold: float = 0.3,
             background=None, title: str | None = None):
    """Draw a frame's ground truth and predictions in the BEV plane.

    Ground truth thick and pale, predictions thin with a dot per point, both in the class colour
    (:mod:`geomap._palette`); the legend names the classes and the two styles, the title gives
    the score threshold and how many predictions reach it.

    Args:
        frame: a :class:`geomap.data.MapFrame` (``gt`` and/or ``dt``).
        canvas: the :class:`geomap.render.Canvas` giving the extent.
        ax: a matplotlib axis (default: a new figure).
        classes: the class table (legend names).
        score_threshold: predictions below it are not drawn.
        background: optional ``(3, H, W)`` or ``(H, W)`` image on the canvas (e.g. the input).
        title: axis title.

    Returns:
        The matplotlib axis.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> ax = draw_bev(MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])]), Canvas())
        >>> len(ax.lines)  # the element and the ego marker
        2
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(3.2, 6.0))
    if background is not None:
        img = np.asarray(background.detach().cpu() if hasattr(background, "detach") else background, dtype=np.float32)
        if img.ndim == 3:  # grey (max over channels) so that the class colours stay readable
            img = img.max(axis=0)
        ax.imshow(np.clip(img, 0, 1), origin="lower", extent=canvas.extent, cmap="gray_r", alpha=0.5,
                  vmin=0, vmax=1)
    for el in frame.gt:
        p = el.points
        if len(p):
            ax.plot(p[:, 0], p[:, 1], color=_colour(el.class_id, classes), **GT_STYLE)
    for el in frame.dt:
        if not _shown(el, score_threshold):
            continue
        p = el.points
        ax.plot(p[:, 0], p[:, 1], color=_colour(el.class_id, classes), **PRED_STYLE)
    ax.plot([0], [0], marker="^", color="k", ms=6)
    ax.set_xlim(*canvas.x_range)
    ax.set_ylim(*canvas.y_range)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("y (m, forward)")
    ax.legend(handles=style_handles(classes, predictions=bool(frame.dt)), loc="upper right", fontsize=6)
    lines = ([title] if title else []) + ([_threshold_title(frame, score_threshold)] if frame.dt else [])
    if lines:
        ax.set_title("\n".join(lines), fontsize=7)
    return ax


def save_bev(frames, path, canvas, *, classes=DEFAULT_CLASSES, score_threshold: float = 0.3, backgrounds=None,
             titles=None, columns: int | None = None) -> Path:
    """Save BEV overlays of one or more frames side by side as a PNG.

    Args:
        frames: a :class:`MapFrame` or a list of them.
        path: the PNG file.
        canvas: the BEV canvas.
        classes, score_threshold: see :func:`draw_bev`.
        backgrounds: optional per-frame images.
        titles: optional per-frame titles.
        columns: panels per row (default: all in one row); more frames wrap to further rows.

    Returns:
        The path written.

    Example:
        >>> import tempfile, os
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> f = MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])])
        >>> save_bev(f, os.path.join(tempfile.mkdtemp(), "f.png"), Canvas()).suffix
        '.png'
        >>> save_bev([f] * 3, os.path.join(tempfile.mkdtemp(), "g.png"), Canvas(), columns=2).suffix
        '.png'
    """
    frames = [frames] if hasattr(frames, "gt") else list(frames)
    if not frames:
        raise ValueError("frames: expected at least one frame, got none")
    if columns is not None and (isinstance(columns, bool) or not isinstance(columns, int) or columns < 1):
        raise ValueError(f"columns: expected a positive integer or None, got {columns!r}")
    cols = len(frames) if columns is None else min(columns, len(frames))
    rows = -(-len(frames) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 6.0 * rows), squeeze=False)
    for ax in axes.flat[len(frames):]:
        ax.set_visible(False)
    for i, f in enumerate(frames):
        draw_bev(f, canvas, ax=axes[i // cols, i % cols], classes=classes, score_threshold=score_threshold,
                 background=None if backgrounds is None else backgrounds[i],
                 title=None if titles is None else titles[i])
    return _save(fig, path)


def _densify(points: np.ndarray, step: float = 0.5) -> np.ndarray:
    """Insert points every ``step`` metres so that projected lines follow the ground."""
    if len(points) < 2:
        return points
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


def draw_camera_views(frame, rig, canvas, path, *, images=None, seed: int = 0, classes=DEFAULT_CLASSES,
                      score_threshold: float = 0.3, heights=None, caption: str | None = None) -> Path:
    """Camera images with the frame's ground truth and predictions projected on them (PNG).

    Args:
        frame: a :class:`MapFrame`.
        rig: a :class:`geomap.bev.CameraRig` (``rig.project``, ``rig.names``).
        canvas: the BEV canvas of the synthetic images.
        path: the PNG file.
        images: ``(C, 3, h, w)`` images; default: rendered with :func:`geomap.sim.render_views`.
        seed: seed of the rendered images.
        classes: the class table.
        score_threshold: predictions below it are not drawn.
        heights: optional callable ``(N, 2)`` ego-frame metres (float64 NumPy) -> ``(N,)`` ground
            height (m) under them: the vectors are projected onto that ground (default: flat, 0).
        caption: optional line saying what the views are (drawn above them).

    Returns:
        The path written.

    Example:
        >>> import tempfile, os
        >>> from geomap.bev import CameraRig
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> f = MapFrame(gt=[MapElement(0, [[1.5, 2.0], [1.5, 25.0]])])
        >>> rig = CameraRig.nuscenes(image_size=(18, 32))
        >>> draw_camera_views(f, rig, Canvas(), os.path.join(tempfile.mkdtemp(), "v.png")).suffix
        '.png'
    """
    import torch

    if images is None:
        from geomap.sim import render_views

        images = render_views(frame, rig, canvas, classes=classes, seed=seed)["images"]
    images = torch.as_tensor(images).detach().cpu().float()
    c, _, h, w = images.shape
    cols = 3 if c > 3 else c
    rows = int(np.ceil(c / cols))
    # each view 3.4 inches wide at its aspect, room for its title; the legend and caption below / above
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, (3.8 * h / w + 0.45) * rows + 0.6), squeeze=False)
    elements = [(e, True) for e in frame.gt] + [(e, False) for e in frame.dt if _shown(e, score_threshold)]
    projected = []
    for el, is_gt in elements:
        p = _densify(np.asarray(el.points, dtype=np.float64))
        if len(p) == 0:
            continue
        z = np.zeros(len(p)) if heights is None else np.asarray(heights(p), dtype=np.float64).reshape(len(p))
        p3 = torch.as_tensor(np.concatenate([p, z[:, None]], axis=1), dtype=rig.dtype)
        uv, valid = rig.project(p3)
        projected.append((el, is_gt, uv.detach().cpu().numpy(), valid.detach().cpu().numpy()))
    names = list(getattr(rig, "names", [f"cam{i}" for i in range(c)]))
    for i in range(rows * cols):
        ax = axes[i // cols, i % cols]
        ax.axis("off")
        if i >= c:
            continue
        ax.imshow(images[i].permute(1, 2, 0).clamp(0, 1).numpy())
        for el, is_gt, uv, valid in projected:
            ok = valid[i] & (uv[i, :, 0] > -w) & (uv[i, :, 0] < 2 * w) & (uv[i, :, 1] > -h) & (uv[i, :, 1] < 2 * h)
            if ok.sum() < 2:
                continue
            pts = np.where(ok[:, None], uv[i], np.nan)  # breaks the line where it leaves the view
            style = GT_STYLE if is_gt else {k: v for k, v in PRED_STYLE.items() if k not in ("marker", "ms")}
            ax.plot(pts[:, 0], pts[:, 1], color=_colour(el.class_id, classes), **style)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_title(names[i] if i < len(names) else f"cam{i}", fontsize=7)
    fig.legend(handles=style_handles(classes, predictions=bool(frame.dt)), loc="lower center",
               ncol=len(classes) + 2, fontsize=6, frameon=False)
    head = [t for t in (caption, _threshold_title(frame, score_threshold) if frame.dt else None) if t]
    if head:
        fig.suptitle("\n".join(head), fontsize=7)
    return _save(fig, path, rect=(0, 0.05, 1, 1 - 0.04 * len(head) if head else 1))


def read_log(path) -> list[dict]:
    """Records of a training log (JSON lines).

    Args:
        path: a ``log.jsonl`` written by the trainer.

    Returns:
        The list of records (dicts with ``kind`` ``"train"`` or ``"val"``).

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "log.jsonl")
        >>> _ = open(p, "w").write('{"kind": "train", "step": 1, "loss": 2.0}')
        >>> read_log(p)[0]["loss"]
        2.0
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"log: no such file {str(path)!r}")
    out = []
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a training log (not text)") from None
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise FileFormatError(f"{path}, line {n}: not a JSON record ({e})") from None
        out.append(_check_record(rec, f"{path}, line {n}"))
    return out


def _check_record(rec, where) -> dict:
    """A log record: ``{"kind": "train", "step", "loss"}`` or ``{"kind": "val", "step", ...}``."""
    if not isinstance(rec, dict) or rec.get("kind") not in ("train", "val"):
        raise FileFormatError(f"{where}: expected a training-log record {{\"kind\": \"train\"|\"val\", "
                              f"\"step\", ...}}, "
                              f"got {type(rec).__name__} (is this a log.jsonl written by geomap train?)")
    step = rec.get("step")
    if isinstance(step, bool) or not isinstance(step, int):
        raise FileFormatError(f"{where}, field 'step': expected an integer, got {step!r}")
    if rec["kind"] == "train" and (isinstance(rec.get("loss"), bool) or not isinstance(rec.get("loss"), (int, float))):
        raise FileFormatError(f"{where}, field 'loss': expected a number, got {rec.get('loss')!r}")
    for key in ("ap_raster", "ap_chamfer"):
        if key in rec and not (isinstance(rec[key], dict) and isinstance(rec[key].get("mean"), (int, float))):
            raise FileFormatError(f"{where}, field '{key}': expected {{'mean': number, ...}}, got {rec[key]!r}")
    return rec


def _smooth(y: np.ndarray, k: int) -> np.ndarray:
    if k <= 1 or len(y) < k:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    s = (c[k:] - c[:-k]) / k
    return np.concatenate([y[: k - 1] * np.nan, s])


# line style and marker of the k-th run of a comparison (the colour is the class's)
_RUN_STYLES = (("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"))


def _plot_val(ax, va, key, label, ls, marker) -> None:
    """One run's validation curves of one metric: the mean thick and black, each class in its
    colour (:mod:`geomap._palette`), the run told apart by its line style."""
    pts = [(r["step"], r[key]) for r in va if key in r]
    if not pts:
        return
    steps = [s for s, _ in pts]
    prefix = f"{label} " if label else ""
    ax.plot(steps, [d["mean"] for _, d in pts], color="k", marker=marker, ms=4, lw=1.8, ls=ls,
            label=f"{prefix}mean")
    names = [c.name for c in DEFAULT_CLASSES]  # a fixed order: the same colour per class
    found = [c for c in pts[-1][1] if c != "mean"]
    ordered = [c for c in names if c in found] + sorted(c for c in found if c not in names)
    for j, cls in enumerate(ordered):
        cid = DEFAULT_CLASSES.ids[names.index(cls)] if cls in names else len(names) + j
        ax.plot(steps, [d.get(cls, np.nan) for _, d in pts], color=class_colour(cid), lw=1.0, ls=ls,
                marker=marker, ms=2.5, alpha=0.9, label=f"{prefix}{cls}")


def plot_learning_curves(runs, path, *, title: str | None = None) -> Path:
    """Loss and validation metrics against the step, for one run or several (PNG).

    AP in points (0-100): the mean black, each class in its colour (the palette of every BEV
    picture); several runs differ in line style and marker.

    Args:
        runs: a log path, a list of records, or ``{label: log path or records}`` to compare.
        path: the PNG file.
        title: figure title.

    Returns:
        The path written.

    Example:
        >>> import tempfile, os
        >>> recs = [{"kind": "train", "step": s, "loss": 1.0 / s} for s in range(1, 20)]
        >>> recs.append({"kind": "val", "step": 19, "ap_raster": {"mean": 10.0}, "ap_chamfer": {"mean": 20.0}})
        >>> plot_learning_curves(recs, os.path.join(tempfile.mkdtemp(), "c.png")).suffix
        '.png'
    """
    if isinstance(runs, dict):
        items = list(runs.items())
    else:
        items = [(None, runs)]
    items = [(lab, read_log(r) if isinstance(r, (str, Path)) else list(r)) for lab, r in items]
    for (lab, recs), (_, src) in zip(items, runs.items() if isinstance(runs, dict) else [(None, runs)]):
        if not any(r.get("kind") in ("train", "val") for r in recs if isinstance(r, dict)):
            raise ValueError(f"{src if isinstance(src, (str, Path)) else 'runs'}: no training or validation "
                             f"records to plot (an empty log?)")
    probe = any("input_dependence" in r for _, recs in items for r in recs if r.get("kind") == "val")
    fig, axes = plt.subplots(1, 4 if probe else 3, figsize=(17 if probe else 13, 3.6))
    for k, (label, recs) in enumerate(items):
        ls, marker = _RUN_STYLES[k % len(_RUN_STYLES)]
        colour = "0.15"  # black like the means: colours are the classes'
        tr = [r for r in recs if r.get("kind") == "train"]
        if tr:
            x = np.array([r["step"] for r in tr])
            y = np.array([r["loss"] for r in tr], dtype=np.float64)
            axes[0].plot(x, y, color=colour, alpha=0.25, lw=0.8, ls=ls)
            axes[0].plot(x, _smooth(y, max(1, len(y) // 30)), color=colour, lw=1.5, ls=ls, label=label)
        va = [r for r in recs if r.get("kind") == "val"]
        for ax, key in ((axes[1], "ap_raster"), (axes[2], "ap_chamfer")):
            _plot_val(ax, va, key, label, ls, marker)
        pts = [(r["step"], r["input_dependence"]) for r in va if "input_dependence" in r]
        for j, part in enumerate(("bev", "logits", "points") if pts else ()):
            axes[3].plot([s for s, _ in pts], [d.get(part, np.nan) for _, d in pts], color=colour, marker=".",
                         ls=("-", "--", ":")[j], label=f"{label + ' ' if label else ''}{part}")
    if probe:
        axes[3].set_title("input dependence (variance share between fixed samples)")
        axes[3].set_ylim(-0.02, 1.02)
    axes[0].set_title("training loss (total)")
    axes[0].set_yscale("log")
    axes[1].set_title("val AP_raster (points, 0-100)")
    axes[2].set_title("val AP_Chamfer (points, 0-100)")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
