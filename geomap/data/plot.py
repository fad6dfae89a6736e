"""BEV plots of map frames (matplotlib, Agg backend, PNG).

>>> import tempfile, os
>>> from geomap.data import synthetic_frame
>>> path = os.path.join(tempfile.mkdtemp(), "f.png")
>>> plot_frame(synthetic_frame(0), path) == path
True
"""
from __future__ import annotations

import numpy as np

from .._io import save_figure
from .._palette import GT_STYLE, PRED_STYLE, class_colour, style_handles
from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .elements import MapFrame

__all__ = ["plot_frame"]


def draw_frame(ax, frame: MapFrame, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
               show_dt: bool = True, score_threshold: float = 0.0, title: str | None = None):
    """Draw a frame on a matplotlib axis in the library's palette (:mod:`geomap._palette`):
    ground truth thick and pale, predictions thin with a dot per point, a dot at each element's
    first point, the ego as a black triangle; the legend names the classes and the styles."""
    for group, style in (("gt", GT_STYLE), ("dt", PRED_STYLE)):
        if group == "dt" and not show_dt:
            continue
        for el in getattr(frame, group):
            if group == "dt" and el.score is not None and el.score < score_threshold:
                continue
            c = class_colour(int(el.class_id), classes)
            p = el.points
            ax.plot(p[:, 0], p[:, 1], color=c, **style)
            ax.plot(p[:1, 0], p[:1, 1], "o", color=c, ms=3.0)
    # ego: a triangle pointing forward (+y), about a car's size
    ax.fill([-0.9, 0.9, 0.0], [-2.0, -2.0, 2.2], color="black", alpha=0.8)
    x0, x1, y0, y1 = canvas.extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("y (m, forward)")
    ax.set_title(title if title is not None else str(frame.sample_token or ""), fontsize=7)
    return ax


def plot_frame(frame: MapFrame, path, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
               show_dt: bool = True, score_threshold: float = 0.0, dpi: int = 120) -> str:
    """Write a BEV plot of ``frame`` to ``path`` (PNG) and return the path.

    The axes are the canvas extent in metres (x right, y forward, ``origin="lower"``
    orientation: forward is up); the library's palette (:mod:`geomap._palette`, as ``geomap viz``):
    class colours as MapTR (divider orange, ped_crossing blue, boundary red), ground truth thick
    and pale, predictions thin with a dot per point; the ego is a black triangle.

    Args:
        frame: the frame to draw.
        path: output PNG path.
        canvas: the range shown.
        classes: class table (names, colours).
        show_dt: draw predictions too.
        score_threshold: hide predictions below this score.
        dpi: resolution.

    Returns:
        ``str(path)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(frame, MapFrame):
        raise TypeError(f"frame: expected a MapFrame, got {type(frame).__name__}")
    w = 3.2
    h = w * (canvas.y_range[1] - canvas.y_range[0]) / (canvas.x_range[1] - canvas.x_range[0])
    fig, ax = plt.subplots(figsize=(w + 0.8, min(h, 12) + 0.6))
    try:
        draw_frame(ax, frame, canvas=canvas, classes=classes, show_dt=show_dt, score_threshold=score_threshold)
        ax.legend(handles=style_handles(classes, predictions=show_dt and bool(frame.dt)), fontsize=6,
                  loc="upper right")
        fig.tight_layout()
        save_figure(fig, path, dpi=dpi)
    finally:
        plt.close(fig)
    return str(path)


def plot_grid(frames, path, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
              cols: int = 6, dpi: int = 90) -> str:
    """Several frames side by side in one PNG (a quick look at a dataset)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = list(frames)
    rows = max(1, int(np.ceil(len(frames) / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 2.0, rows * 3.6), squeeze=False)
    try:
        for ax in axes.ravel():
            ax.axis("off")
        for ax, f in zip(axes.ravel(), frames):
            ax.axis("on")
            draw_frame(ax, f, canvas=canvas, classes=classes,
                       title=f"{f.sample_token} {f.meta.get('layout', '')}")
            ax.tick_params(labelsize=5)
            ax.set_xlabel("")
            ax.set_ylabel("")
        fig.tight_layout()
        save_figure(fig, path, dpi=dpi)
    finally:
        plt.close(fig)
    return str(path)
