"""One palette and one line style for every picture of the library.

Class colours follow MapTR's visualisation (divider orange, ped_crossing blue, boundary red);
other classes of a table take the next free colours of matplotlib's ``tab10``, by id. Ground
truth and predictions differ in style, never in colour: ground truth thick and pale, predictions
thin with a dot per point. ``geomap viz``, ``geomap data show``, camera views and learning curves
(per-class lines) all draw with this module; it needs no matplotlib to import.

>>> class_colour(0), class_colour(1), class_colour(2)
('#ff7f0e', '#1f77b4', '#d62728')
>>> GT_STYLE["lw"] > PRED_STYLE["lw"]
True
"""
from __future__ import annotations

from .classes import DEFAULT_CLASSES, ClassTable

__all__ = ["NAMED_COLOURS", "TAB10", "class_colour", "GT_STYLE", "PRED_STYLE", "style_handles"]

#: matplotlib's ``tab10``, as hex strings (no matplotlib needed).
TAB10 = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
         "#bcbd22", "#17becf")
#: colour per class name (MapTR's: divider orange, ped_crossing blue, boundary red).
NAMED_COLOURS = {"divider": TAB10[1], "ped_crossing": TAB10[0], "boundary": TAB10[3]}

#: ground truth: thick, pale, solid, in the class colour.
GT_STYLE = {"lw": 4.0, "alpha": 0.35, "ls": "-", "solid_capstyle": "round"}
#: predictions: thin, opaque, solid, a dot per point, in the class colour.
PRED_STYLE = {"lw": 1.2, "alpha": 1.0, "ls": "-", "marker": ".", "ms": 2.5}


def class_colour(class_id: int, classes: ClassTable = DEFAULT_CLASSES) -> str:
    """The colour of a class, the same in every picture.

    Args:
        class_id: a class id (an id outside ``classes`` gets a colour by its id).
        classes: the class table (names decide the named colours).

    Returns:
        A hex colour string.

    Example:
        >>> from geomap.classes import ClassTable
        >>> class_colour(3, ClassTable.nuscenes_extended())  # the first tab10 colour not taken
        '#2ca02c'
    """
    if not isinstance(class_id, int) or isinstance(class_id, bool):
        raise TypeError(f"class_id: expected an int, got {type(class_id).__name__}")
    name = classes.name(class_id) if class_id in classes else None
    if name in NAMED_COLOURS:
        return NAMED_COLOURS[name]
    free = [c for c in TAB10 if c not in NAMED_COLOURS.values()]
    others = [cid for cid in classes.ids if classes.name(cid) not in NAMED_COLOURS]
    k = others.index(class_id) if class_id in others else class_id
    return free[k % len(free)]


def style_handles(classes: ClassTable = DEFAULT_CLASSES, *, predictions: bool = True) -> list:
    """Legend handles: one per class (its colour) and one per style (ground truth, prediction).

    Args:
        classes: the class table.
        predictions: add the prediction style's entry.

    Returns:
        matplotlib ``Line2D`` handles.

    Example:
        >>> [h.get_label() for h in style_handles()]
        ['divider', 'ped_crossing', 'boundary', 'ground truth', 'prediction']
    """
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=class_colour(c.id, classes), lw=2.5, label=c.name) for c in classes]
    handles.append(Line2D([], [], color="0.3", label="ground truth", **GT_STYLE))
    if predictions:
        handles.append(Line2D([], [], color="0.1", label="prediction", **PRED_STYLE))
    return handles
