"""Configurations of the two metrics; the defaults are the published settings.

>>> RasterConfig().iou_thresholds_line
(0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
>>> ChamferConfig().thresholds
(0.5, 1.0, 1.5)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..classes import ClassTable
from ..render.canvas import Canvas

__all__ = ["RasterConfig", "ChamferConfig", "toolkit_thresholds"]


def config_or_default(config, cls):
    """``config``, or ``cls()`` when it is ``None``; a ``TypeError`` for anything else.

    Example:
        >>> config_or_default(None, RasterConfig) == RasterConfig()
        True
    """
    if config is None:
        return cls()
    if not isinstance(config, cls):
        raise TypeError(f"config: expected a {cls.__name__}, got {type(config).__name__}")
    return config


def toolkit_thresholds(start: float, end: float, step: float = 0.05) -> tuple[float, ...]:
    """The toolkit's threshold grid: ``linspace(start, end, round((end - start) / step) + 1)``.

    Args:
        start, end: first and last threshold.
        step: nominal spacing.

    Returns:
        The thresholds as a tuple of floats.

    Example:
        >>> toolkit_thresholds(0.5, 0.75)
        (0.5, 0.55, 0.6, 0.65, 0.7, 0.75)
    """
    return tuple(float(v) for v in np.linspace(start, end, int(np.round((end - start) / step)) + 1))


def _check_thresholds(values, name):
    try:
        vals = tuple(float(v) for v in values)
    except TypeError:
        raise TypeError(f"{name}: expected a sequence of numbers, got {values!r}") from None
    if not vals or not all(np.isfinite(vals)):
        raise ValueError(f"{name}: expected a non-empty sequence of finite numbers, got {values!r}")
    return vals


def _check_query(query, name):
    if query is None:
        return None
    out = []
    for q in query:
        if not (isinstance(q, (tuple, list)) and len(q) == 4):
            raise ValueError(f"{name}: expected entries (type, iouThr, class, maxDet), got {q!r}")
        kind, thr, cls, md = q
        if str(kind).upper() not in ("AP", "AR"):
            raise ValueError(f"{name}: type must be 'AP' or 'AR', got {kind!r}")
        if not (thr == "all" or isinstance(thr, (int, float))):
            raise ValueError(f"{name}: iouThr must be 'all' or a threshold, got {thr!r}")
        out.append((str(kind).upper(), thr, str(cls), int(md)))
    return tuple(out)


@dataclass(frozen=True)
class RasterConfig:
    """Settings of AP_raster (defaults: the MapVR toolkit's ``eval_config.py``).

    Args:
        classes: class table; its line classes form the "line" family, its polygon classes the
            "polygon" family.
        x_range, y_range: the BEV range in metres (``pc_range``).
        height, width: canvas size (480 x 240).
        dilation_line, dilation_polygon: side of the square dilation of every instance mask.
        score_threshold_line, score_threshold_polygon: predictions below are dropped.
        iou_thresholds_line, iou_thresholds_polygon: IoU thresholds of each family.
        max_dets: the maxDet values (the largest is the per-frame cut).
        line_query, polygon_query: optional toolkit-style queries ``(type, iouThr, class,
            maxDet)``; ``None`` gives the toolkit's default queries for the table.
    """

    classes: ClassTable = field(default_factory=ClassTable.default)
    x_range: tuple = (-15.0, 15.0)
    y_range: tuple = (-30.0, 30.0)
    height: int = 480
    width: int = 240
    dilation_line: int = 5
    dilation_polygon: int = 5
    score_threshold_line: float = 0.05
    score_threshold_polygon: float = 0.05
    iou_thresholds_line: tuple = field(default_factory=lambda: toolkit_thresholds(0.25, 0.50))
    iou_thresholds_polygon: tuple = field(default_factory=lambda: toolkit_thresholds(0.50, 0.75))
    max_dets: tuple = (1, 10, 100)
    line_query: tuple | None = None
    polygon_query: tuple | None = None

    def __post_init__(self):
        object.__setattr__(self, "classes", ClassTable.from_config(self.classes))
        Canvas(self.x_range, self.y_range, self.height, self.width)  # validates range and size
        for name in ("dilation_line", "dilation_polygon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name}: expected an integer >= 0 (0 or 1 = no dilation), got {v!r}")
        for name in ("score_threshold_line", "score_threshold_polygon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        object.__setattr__(self, "iou_thresholds_line", _check_thresholds(self.iou_thresholds_line, "iou_thresholds_line"))
        object.__setattr__(self, "iou_thresholds_polygon",
                           _check_thresholds(self.iou_thresholds_polygon, "iou_thresholds_polygon"))
        md = tuple(int(m) for m in self.max_dets)
        if not md or min(md) < 1:
            raise ValueError(f"max_dets: expected positive integers, got {self.max_dets!r}")
        object.__setattr__(self, "max_dets", md)
        object.__setattr__(self, "line_query", _check_query(self.line_query, "line_query"))
        object.__setattr__(self, "polygon_query", _check_query(self.polygon_query, "polygon_query"))

    @property
    def canvas(self) -> Canvas:
        """The metric's :class:`~geomap.render.Canvas` (its ``toolkit_pixels`` is the mapping)."""
        return Canvas(self.x_range, self.y_range, self.height, self.width)

    def family_classes(self, family: str) -> dict:
        """``{name: id}`` of a family (``"line"`` or ``"polygon"``), in id order."""
        ids = self.classes.line_ids if family == "line" else self.classes.polygon_ids
        return {self.classes.name(i): i for i in ids}

    def query(self, family: str) -> tuple:
        """The queries of a family: the configured ones, or the toolkit's defaults."""
        q = self.line_query if family == "line" else self.polygon_query
        if q is not None:
            return q
        names = list(self.family_classes(family))
        thr = self.iou_thresholds_line if family == "line" else self.iou_thresholds_polygon
        top = max(self.max_dets)
        out = []
        if family == "line":
            for t in ("all", thr[0], thr[-1]):
                for c in ["all"] + names:
                    out.append(("AP", t, c, top))
            for m in self.max_dets:
                out.append(("AR", "all", "all", m))
            for c in names:
                out.append(("AR", "all", c, top))
        else:
            for c in names:
                for t in ("all", thr[0], thr[-1]):
                    out.append(("AP", t, c, top))
                for m in self.max_dets:
                    out.append(("AR", "all", c, m))
        return tuple(out)


@dataclass(frozen=True)
class ChamferConfig:
    """Settings of AP_Chamfer (defaults: MapTR's nuScenes evaluation).

    Args:
        classes: class table (all classes are evaluated; polygons as the polyline of their ring).
        thresholds: Chamfer distance thresholds in metres.
        num_samples: points per instance after arc-length resampling (100).
        buffer: half width in metres of the pre-filter buffers (2.0).
        skip_short_gt: ``False`` (default): a ground truth with fewer than 2 points raises, as
            MapTR's evaluator crashes on it; ``True``: such ground truths are skipped (not
            counted).
        resample_exact_length: MapTR's quirk: a prediction that already has ``num_samples``
            points is used as is, not resampled (``True``, default).
    """

    classes: ClassTable = field(default_factory=ClassTable.default)
    thresholds: tuple = (0.5, 1.0, 1.5)
    num_samples: int = 100
    buffer: float = 2.0
    skip_short_gt: bool = False
    resample_exact_length: bool = True

    def __post_init__(self):
        object.__setattr__(self, "classes", ClassTable.from_config(self.classes))
        thr = _check_thresholds(self.thresholds, "thresholds")
        if min(thr) <= 0:
            raise ValueError(f"thresholds: expected distances > 0 (metres), got {self.thresholds!r}")
        object.__setattr__(self, "thresholds", thr)
        if isinstance(self.num_samples, bool) or not isinstance(self.num_samples, (int, np.integer)) \
                or self.num_samples < 2:
            raise ValueError(f"num_samples: expected an integer >= 2, got {self.num_samples!r}")
        if not isinstance(self.buffer, (int, float)) or not np.isfinite(self.buffer) or self.buffer <= 0:
            raise ValueError(f"buffer: expected a finite distance > 0, got {self.buffer!r}")
