"""Argument checks shared by the synthetic sensors (camera views, LiDAR) of a map frame."""
from __future__ import annotations

from ..classes import ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas


def check_frame_args(frame, canvas, classes) -> None:
    """TypeError / ValueError naming the argument unless ``frame`` is a MapFrame, ``canvas`` a
    Canvas, ``classes`` a ClassTable and every ``frame.gt`` class id is in ``classes``.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> check_frame_args(MapFrame(), Canvas(), DEFAULT_CLASSES)
        >>> check_frame_args(MapFrame(), None, DEFAULT_CLASSES)
        Traceback (most recent call last):
        ...
        TypeError: canvas: expected a Canvas, got NoneType
    """
    if not isinstance(frame, MapFrame):
        raise TypeError(f"frame: expected a MapFrame, got {type(frame).__name__}")
    if not isinstance(canvas, Canvas):
        raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
    if not isinstance(classes, ClassTable):
        raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
    for k, e in enumerate(frame.gt):
        if e.class_id not in classes:
            raise ValueError(f"frame.gt[{k}]: class id {e.class_id} is not in the class table {list(classes.ids)}")


def meta_list(frame: MapFrame, key: str):
    """``frame.meta[key]`` when it is a list with one entry per ``gt`` element, else None.

    Example:
        >>> meta_list(MapFrame(meta={"divider_style": []}), "divider_style")
        []
        >>> meta_list(MapFrame(meta={"divider_style": ["solid"]}), "divider_style") is None
        True
    """
    v = frame.meta.get(key) if isinstance(frame.meta, dict) else None
    return v if isinstance(v, list) and len(v) == len(frame.gt) else None
