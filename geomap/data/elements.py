"""The element model: a frame's map elements, typed, in the ego BEV frame (metres).

One ``MapElement`` is a class id and its points ``(P, 2)`` float64 in metres (x right,
y forward); predictions also carry a ``score``. Whether the points form a line or a polygon
ring is a property of the class (``geomap.classes.ClassTable``), never of the element. A
``MapFrame`` holds ground truths ``gt``, predictions ``dt`` and optional identity
(``sample_token``, ``ego_pose``, the 4 x 4 city <- ego matrix of the source dataset).

The JSON layout is the AP_raster toolkit's (``{"gt": [{"class", "pts"}], "dt": [{"class",
"pts", "score"}]}``), plus the optional keys ``sample_token`` and ``ego_pose``.

>>> f = MapFrame(gt=[MapElement(0, [[0, 0], [1, 2]])], sample_token="t0")
>>> d = f.to_toolkit()
>>> d["gt"][0]
{'class': 0, 'pts': [[0.0, 0.0], [1.0, 2.0]]}
>>> MapFrame.from_toolkit(d).gt[0].points.shape
(2, 2)
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["MapElement", "MapFrame", "MAX_COORD_M"]

MAX_COORD_M = 1e6
"""The largest coordinate magnitude of an element (metres): an ego frame spans tens of metres and
a city frame tens of kilometres; beyond this a value is garbage (every command reads frames through
:class:`MapElement`, so eval, export3d, viz and train refuse the same frames)."""


def _as_points(points) -> np.ndarray:
    """``points`` as a finite ``(P, 2)`` float64 array; real numbers only (no strings, complex, bool)."""
    if isinstance(points, (str, bytes)):
        raise TypeError(f"points: expected a (P, 2) array of numbers, got {type(points).__name__} {points!r}")
    if hasattr(points, "detach") and hasattr(points, "device"):  # a torch tensor
        if points.device.type == "meta":
            raise ValueError("points: expected a tensor with values, got one on the 'meta' device")
        points = points.detach().cpu().numpy()
    try:
        arr = np.asarray(points)
    except ValueError:
        raise ValueError("points: expected a (P, 2) array of numbers, got a ragged sequence "
                         "(rows of different lengths)") from None
    if arr.size == 0 and arr.dtype.kind in "fO":
        arr = arr.astype(np.float64)
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"points: expected real numbers, got {_kind(arr)}")
    pts = arr.astype(np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        if pts.size:
            raise ValueError(f"points: expected shape (P, 2), got shape {pts.shape}")
        pts = pts.reshape(0, 2)
    if not np.isfinite(pts).all():
        raise ValueError("points: expected finite values, got NaN or inf")
    if pts.size and np.abs(pts).max() > MAX_COORD_M:
        raise ValueError(f"points: expected coordinates within +-{MAX_COORD_M:g} m, got {np.abs(pts).max():g}")
    return pts


def _as_array(value, what) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except ValueError:
        raise ValueError(f"{what}: expected an array of numbers, got a ragged sequence") from None
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"{what}: expected real numbers, got {_kind(arr)}")
    return arr.astype(np.float64)


def _field_name(msg: str) -> str:
    """A MapElement message in the toolkit's field names (``pts``, ``class``, ``score``)."""
    for arg, key in (("points: ", "pts"), ("class_id: ", "class"), ("score: ", "score")):
        if msg.startswith(arg):
            return f"field '{key}': {msg[len(arg):]}"
    return msg


def _kind(arr) -> str:
    names = {"U": "strings", "S": "bytes", "c": "complex numbers", "b": "booleans"}
    if arr.dtype.kind in names:
        return names[arr.dtype.kind]
    kinds = sorted({type(v).__name__ for v in arr.ravel().tolist()}) if arr.dtype.kind == "O" else [str(arr.dtype)]
    return f"values of type {', '.join(kinds)}"


@dataclass
class MapElement:
    """One map element (ground truth or prediction).

    Args:
        class_id: class id in the class table.
        points: ``(P, 2)`` metres, ego BEV frame; converted to float64.
        score: confidence in ``[0, 1]`` for predictions (a raw logit is refused: both metrics
            then read the same scores), ``None`` for ground truth.
    """

    class_id: int
    points: np.ndarray
    score: float | None = None

    def __post_init__(self):
        if isinstance(self.class_id, bool) or not isinstance(self.class_id, (int, np.integer)):
            raise TypeError(f"class_id: expected an int, got {type(self.class_id).__name__} {self.class_id!r}")
        self.class_id = int(self.class_id)
        self.points = _as_points(self.points)
        if self.score is not None:
            if isinstance(self.score, (bool, np.bool_)) or not isinstance(self.score, (numbers.Real, np.floating)):
                raise TypeError(f"score: expected a real number, got {type(self.score).__name__} {self.score!r}")
            s = float(self.score)
            if not 0.0 <= s <= 1.0:
                raise ValueError(f"score: expected a confidence in [0, 1], got {self.score!r} (a raw logit? apply "
                                 f"a sigmoid first)")
            self.score = s

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"class": self.class_id, "pts": self.points.tolist()}
        if self.score is not None:
            d["score"] = self.score
        return d


@dataclass
class MapFrame:
    """A frame's map elements; see the module docstring for the JSON layout."""

    gt: list[MapElement] = field(default_factory=list)
    dt: list[MapElement] = field(default_factory=list)
    sample_token: str | None = None
    ego_pose: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        for key in ("gt", "dt"):
            items = getattr(self, key)
            if not isinstance(items, (list, tuple)):
                raise TypeError(f"{key}: expected a list of MapElement, got {type(items).__name__} {items!r}")
            for k, e in enumerate(items):
                if not isinstance(e, MapElement):
                    raise TypeError(f"{key}[{k}]: expected a MapElement, got {type(e).__name__}")
            setattr(self, key, list(items))
        if self.sample_token is not None and not isinstance(self.sample_token, str):
            raise TypeError(f"sample_token: expected a string or None, got {type(self.sample_token).__name__} "
                            f"{self.sample_token!r}")
        if self.ego_pose is not None:
            pose = _as_array(self.ego_pose, "ego_pose")
            if pose.shape != (4, 4) or not np.isfinite(pose).all():
                raise ValueError(f"ego_pose: expected a finite 4 x 4 matrix, got shape {pose.shape}")
            self.ego_pose = pose
        if not isinstance(self.meta, dict):
            raise TypeError(f"meta: expected a dict, got {type(self.meta).__name__}")

    def to_toolkit(self) -> dict:
        """The AP_raster toolkit's frame dict (plus ``sample_token``/``ego_pose`` when set)."""
        d: dict[str, Any] = {"gt": [e.to_dict() for e in self.gt], "dt": [e.to_dict() for e in self.dt]}
        if self.sample_token is not None:
            d["sample_token"] = self.sample_token
        if self.ego_pose is not None:
            d["ego_pose"] = np.asarray(self.ego_pose, dtype=np.float64).tolist()
        if self.meta:
            d["meta"] = self.meta
        return d

    @classmethod
    def from_toolkit(cls, d: dict, index: int | None = None) -> "MapFrame":
        """Parse one toolkit frame dict; errors name the frame, the instance and the field."""
        where = f"frame {index}" if index is not None else "frame"
        if not isinstance(d, dict):
            raise TypeError(f"{where}: expected an object with 'gt' and 'dt', got {type(d).__name__}")
        if "sample_token" in d:
            where += f" ({d['sample_token']})"

        def parse(key, need_score):
            items = d.get(key, [])
            if not isinstance(items, list):
                raise TypeError(f"{where}: field '{key}' must be a list, got {type(items).__name__}")
            out = []
            for k, it in enumerate(items):
                try:
                    if not isinstance(it, dict):
                        raise TypeError(f"expected an object, got {type(it).__name__}")
                    if "class" not in it or "pts" not in it:
                        raise ValueError("missing field 'class' or 'pts'")
                    if need_score and "score" not in it:
                        raise ValueError("missing field 'score'")
                    out.append(MapElement(it["class"], it["pts"], it.get("score") if need_score else None))
                except (TypeError, ValueError) as e:
                    raise type(e)(f"{where}, {key}[{k}]: {_field_name(str(e))}") from None
            return out

        gt, dt = parse("gt", False), parse("dt", True)
        try:
            return cls(gt=gt, dt=dt, sample_token=d.get("sample_token"), ego_pose=d.get("ego_pose"),
                       meta=d.get("meta", {}))
        except (TypeError, ValueError) as e:
            raise type(e)(f"{where}, field {e}") from None
