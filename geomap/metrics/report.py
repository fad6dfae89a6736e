"""Readable terminal tables of the metric results, in points (0-100, as the papers and the
training logs); the result dicts and the JSON files keep the evaluators' fractions (0-1).

>>> print(chamfer_table({"divider": 0.5, "divider@0.5": 0.25, "divider@1.0": 0.5, "divider@1.5": 0.75,
...                      "mAP": 0.5}))
AP_Chamfer (points, 0-100)
AP_Chamfer   @0.5    @1.0    @1.5    mean
divider      25.00   50.00   75.00   50.00
mAP                                  50.00
"""
from __future__ import annotations

__all__ = ["raster_table", "chamfer_table", "points", "summary_line", "UNIT"]

UNIT = "points, 0-100"


def points(v: float) -> str:
    """A metric fraction (0-1) as points (0-100) with two decimals; ``-1`` (a class without
    ground truth) as ``-``.

    Args:
        v: the evaluator's value in [0, 1], or -1 for an absent class.

    Returns:
        The text.

    Example:
        >>> points(0.0449), points(1.0), points(-1)
        ('4.49', '100.00', '-')
    """
    return "-" if v == -1 else f"{100.0 * v:.2f}"


def _fmt(v):
    return points(v)


def summary_line(name: str, summary: dict) -> str:
    """One line of per-class values and their mean, in points.

    Args:
        name: the metric's label, e.g. ``"AP_raster (paper)"``.
        summary: ``{class: fraction, ..., "mean": fraction}``.

    Returns:
        The line.

    Example:
        >>> summary_line("AP_raster (paper)", {"divider": 0.5, "mean": 0.25})
        'AP_raster (paper), points 0-100: divider 50.00  mean 25.00'
    """
    return f"{name}, points 0-100: " + "  ".join(f"{k} {points(v)}" for k, v in summary.items())


def raster_table(result: dict) -> str:
    """AP_raster per class and threshold range, AR and frame mIoU, one line per class.

    Args:
        result: the output of :func:`geomap.metrics.ap_raster`.

    Returns:
        The table as text, values in points (0-100).

    Example:
        >>> print(raster_table({"line": {"AP,0.25:0.50,all,100": 0.5, "AP,0.25:0.50,divider,100": 0.5,
        ...                              "Frame mIoU,divider": 0.25}}))
        AP_raster (points, 0-100)
        AP_raster [line]  AP,0.25:0.50,100  Frame mIoU
        all               50.00             -
        divider           50.00             25.00
    """
    lines = [f"AP_raster ({UNIT})"]
    for fam, res in result.items():
        classes = []
        cols = []
        for key in res:
            parts = key.split(",")
            if key.startswith("Frame mIoU,"):
                name = key.split(",", 1)[1]
                col = "Frame mIoU"
            elif len(parts) == 4:
                name = parts[2]
                col = f"{parts[0]},{parts[1]},{parts[3]}"
            else:
                continue
            if name not in classes:
                classes.append(name)
            if col not in cols:
                cols.append(col)
        w0 = max([len(f"AP_raster [{fam}]")] + [len(c) for c in classes]) + 2
        widths = [max(len(c), 6) + 2 for c in cols]
        head = f"AP_raster [{fam}]".ljust(w0) + "".join(c.ljust(wd) for c, wd in zip(cols, widths))
        lines.append(head.rstrip())
        for name in classes:
            row = name.ljust(w0)
            for c, wd in zip(cols, widths):
                if c == "Frame mIoU":
                    key = f"Frame mIoU,{name}"
                else:
                    kind, thr, md = c.split(",")
                    key = f"{kind},{thr},{name},{md}"
                row += (_fmt(res[key]) if key in res else "-").ljust(wd)
            lines.append(row.rstrip())
    return "\n".join(lines)


def chamfer_table(result: dict) -> str:
    """AP_Chamfer per class and threshold, class mean, and mAP.

    Args:
        result: the output of :func:`geomap.metrics.ap_chamfer`.

    Returns:
        The table as text, values in points (0-100).
    """
    classes = [k for k in result if "@" not in k and k != "mAP"]
    thr = []
    for k in result:
        if "@" in k:
            t = k.split("@", 1)[1]
            if t not in thr:
                thr.append(t)
    w0 = max([len("AP_Chamfer")] + [len(c) for c in classes]) + 3
    head = "AP_Chamfer".ljust(w0) + "".join(f"@{t}".ljust(8) for t in thr) + "mean"
    lines = [f"AP_Chamfer ({UNIT})", head]
    for c in classes:
        lines.append((c.ljust(w0) + "".join(_fmt(result.get(f"{c}@{t}", -1)).ljust(8) for t in thr)
                      + _fmt(result[c])).rstrip())
    lines.append("mAP".ljust(w0) + " " * (8 * len(thr)) + _fmt(result["mAP"]))
    return "\n".join(lines)
