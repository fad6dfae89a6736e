"""Pictures of a run: BEV overlays, camera views with projected vectors, learning curves (PNG).

All plots use matplotlib's Agg backend. BEV plots are in metres with the canvas extent
(x right, y forward, ``origin="lower"``): ground truth as thick pale lines, predictions as thin
lines with their score; camera views draw both projected onto the images with ``rig.project``.
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from geomap._io import FileFormatError, save_figure  # noqa: E402
from geomap.classes import DEFAULT_CLASSES  # noqa: E402

__all__ = ["draw_bev", "save_bev", "draw_camera_views", "plot_learning_curves", "read_log", "CLASS_COLOURS"]

CLASS_COLOURS = ("tab:orange", "tab:blue", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _save(fig, path) -> Path:
    """Lay out, write (parents created) and close a figure."""
    fig.tight_layout()
    try:
        return save_figure(fig, path, dpi=110)  # atomic; parents created
    finally:
        plt.close(fig)


def _colour(cid: int) -> str:
    return CLASS_COLOURS[cid % len(CLASS_COLOURS)]


def draw_bev(frame, canvas, *, ax=None, classes=DEFAULT_CLASSES, score_threshold: float = 0.3,
             background=None, title: str | None = None):
    """Draw a frame's ground truth and predictions in the BEV plane.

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
            ax.plot(p[:, 0], p[:, 1], color=_colour(el.class_id), lw=4, alpha=0.35, solid_capstyle="round")
    for el in frame.dt:
        if el.score is not None and el.score < score_threshold:
            continue
        p = el.points
        ax.plot(p[:, 0], p[:, 1], color=_colour(el.class_id), lw=1.2, marker=".", ms=2)
    ax.plot([0], [0], marker="^", color="k", ms=6)
    ax.set_xlim(*canvas.x_range)
    ax.set_ylim(*canvas.y_range)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    handles = [plt.Line2D([], [], color=_colour(c.id), lw=2, label=c.name) for c in classes]
    ax.legend(handles=handles, loc="upper right", fontsize=6)
    if title:
        ax.set_title(title, fontsize=8)
    return ax


def save_bev(frames, path, canvas, *, classes=DEFAULT_CLASSES, score_threshold: float = 0.3, backgrounds=None,
             titles=None) -> Path:
    """Save BEV overlays of one or more frames side by side as a PNG.

    Args:
        frames: a :class:`MapFrame` or a list of them.
        path: the PNG file.
        canvas: the BEV canvas.
        classes, score_threshold: see :func:`draw_bev`.
        backgrounds: optional per-frame images.
        titles: optional per-frame titles.

    Returns:
        The path written.

    Example:
        >>> import tempfile, os
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> f = MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])])
        >>> save_bev(f, os.path.join(tempfile.mkdtemp(), "f.png"), Canvas()).suffix
        '.png'
    """
    frames = [frames] if hasattr(frames, "gt") else list(frames)
    if not frames:
        raise ValueError("frames: expected at least one frame, got none")
    fig, axes = plt.subplots(1, len(frames), figsize=(3.2 * len(frames), 6.0), squeeze=False)
    for i, f in enumerate(frames):
        draw_bev(f, canvas, ax=axes[0, i], classes=classes, score_threshold=score_threshold,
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
                      score_threshold: float = 0.3) -> Path:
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
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.2 * rows), squeeze=False)
    elements = [(e, True) for e in frame.gt] + [(e, False) for e in frame.dt
                                                 if e.score is None or e.score >= score_threshold]
    projected = []
    for el, is_gt in elements:
        p = _densify(np.asarray(el.points, dtype=np.float64))
        if len(p) == 0:
            continue
        p3 = torch.as_tensor(np.concatenate([p, np.zeros((len(p), 1))], axis=1), dtype=torch.float32)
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
            ax.plot(pts[:, 0], pts[:, 1], color=_colour(el.class_id), lw=3 if is_gt else 1.0,
                    alpha=0.4 if is_gt else 1.0)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_title(names[i] if i < len(names) else f"cam{i}", fontsize=7)
    return _save(fig, path)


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


def plot_learning_curves(runs, path, *, title: str | None = None) -> Path:
    """Loss and validation metrics against the step, for one run or several (PNG).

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
    probe = any("input_dependence" in r for _, recs in items for r in recs if r.get("kind") == "val")
    fig, axes = plt.subplots(1, 4 if probe else 3, figsize=(17 if probe else 13, 3.6))
    for k, (label, recs) in enumerate(items):
        colour = f"C{k}"
        tr = [r for r in recs if r.get("kind") == "train"]
        if tr:
            x = np.array([r["step"] for r in tr])
            y = np.array([r["loss"] for r in tr], dtype=np.float64)
            axes[0].plot(x, y, color=colour, alpha=0.25, lw=0.8)
            axes[0].plot(x, _smooth(y, max(1, len(y) // 30)), color=colour, lw=1.5, label=label)
        va = [r for r in recs if r.get("kind") == "val"]
        for ax, key in ((axes[1], "ap_raster"), (axes[2], "ap_chamfer")):
            pts = [(r["step"], r[key]) for r in va if key in r]
            if not pts:
                continue
            steps = [s for s, _ in pts]
            ax.plot(steps, [d["mean"] for _, d in pts], color=colour, marker="o", lw=1.8,
                    label=f"{label} mean" if label else "mean")
            names = [c.name for c in DEFAULT_CLASSES]  # a fixed order: the same line style per class
            found = [c for c in pts[-1][1] if c != "mean"]
            ordered = [c for c in names if c in found] + sorted(c for c in found if c not in names)
            for j, cls in enumerate(ordered):
                ax.plot(steps, [d.get(cls, np.nan) for _, d in pts], color=colour, lw=0.8,
                        ls=(":", "--", "-.")[j % 3], alpha=0.8, label=f"{label + ' ' if label else ''}{cls}")
        pts = [(r["step"], r["input_dependence"]) for r in va if "input_dependence" in r]
        for j, part in enumerate(("bev", "logits", "points") if pts else ()):
            axes[3].plot([s for s, _ in pts], [d.get(part, np.nan) for _, d in pts], color=colour, marker=".",
                         ls=("-", "--", ":")[j], label=f"{label + ' ' if label else ''}{part}")
    if probe:
        axes[3].set_title("input dependence (variance share between fixed samples)")
        axes[3].set_ylim(-0.02, 1.02)
    axes[0].set_title("training loss (total)")
    axes[0].set_yscale("log")
    axes[1].set_title("val AP_raster (points)")
    axes[2].set_title("val AP_Chamfer (points)")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
