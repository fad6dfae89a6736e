"""Precision-recall curves per class as PNG (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .._io import save_figure

__all__ = ["plot_pr_curves"]


def plot_pr_curves(raster=None, chamfer=None, out_dir=".") -> list[Path]:
    """Write one PNG per metric and class with a precision-recall curve per threshold.

    Args:
        raster: a filled :class:`~geomap.metrics.RasterEvaluator` (or ``None``).
        chamfer: a filled :class:`~geomap.metrics.ChamferEvaluator` (or ``None``).
        out_dir: folder for ``pr_raster_<class>.png`` / ``pr_chamfer_<class>.png``.

    Returns:
        The written paths.

    Example:
        >>> import tempfile
        >>> from geomap.metrics import ChamferEvaluator
        >>> ev = ChamferEvaluator()
        >>> ev.add_frames([{"gt": [{"class": 0, "pts": [[0, 0], [0, 9]]}],
        ...                 "dt": [{"class": 0, "pts": [[0.1, 0], [0.1, 9]], "score": 0.9}]}])
        >>> [p.name for p in plot_pr_curves(chamfer=ev, out_dir=tempfile.mkdtemp())]
        ['pr_chamfer_divider.png']
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if raster is not None:
        for fam, per_class in raster.curves().items():
            for name, (rec, prec, thr) in per_class.items():
                lines = [(rec, p, f"IoU {t:.2f} (AP {p.mean():.3f})") for t, p in zip(thr, prec)]
                written.append(_plot_pr(plt, lines, f"AP_raster {name} ({fam})", out / f"pr_raster_{name}.png"))
    if chamfer is not None:
        for name, curves in chamfer.curves().items():
            lines = [(np.concatenate([[0.0], rec]), np.concatenate([[prec[0] if len(prec) else 0.0], prec]), f"{t} m")
                     for rec, prec, t in curves]
            written.append(_plot_pr(plt, lines, f"AP_Chamfer {name}", out / f"pr_chamfer_{name}.png"))
    return written


def _plot_pr(plt, lines, title, path):
    """One precision-recall figure: ``lines`` of ``(recall, precision, label)``, written to ``path``."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    for rec, prec, label in lines:
        ax.plot(rec, prec, label=label)
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title=title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
