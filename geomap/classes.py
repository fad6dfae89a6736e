"""The class table: id -> name -> geometry (``"line"`` or ``"polygon"``), in one place.

The default is MapTR's three classes: ``0 divider`` (line), ``1 ped_crossing`` (polygon),
``2 boundary`` (line). Extended classes (stop line, intersection, carpark, ...) are entries
of a table, not code:

>>> table = ClassTable.default()
>>> table.names
('divider', 'ped_crossing', 'boundary')
>>> table.geometry(1)
'polygon'
>>> ext = table.extended({3: ("stop_line", "line"), 4: ("intersection", "polygon")})
>>> ext.polygon_ids
(1, 4)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Mapping

if TYPE_CHECKING:  # torch is imported where a tensor is used: the class table itself needs none
    import torch

__all__ = ["ClassInfo", "ClassTable", "DEFAULT_CLASSES", "NUSCENES_EXTENDED_CLASSES", "LINE", "POLYGON"]

LINE = "line"
POLYGON = "polygon"
_GEOMETRIES = (LINE, POLYGON)


@dataclass(frozen=True)
class ClassInfo:
    """One entry of a class table."""

    id: int
    name: str
    geometry: str


class ClassTable:
    """An immutable table of map element classes.

    Args:
        entries: ``{id: (name, geometry)}`` with geometry ``"line"`` or ``"polygon"``.
            Ids are non-negative integers; names are unique.

    Example:
        >>> t = ClassTable({0: ("divider", "line"), 1: ("ped_crossing", "polygon")})
        >>> t.id_of("ped_crossing"), t.name(0), t.is_polygon(1)
        (1, 'divider', True)
    """

    def __init__(self, entries: Mapping[int, tuple[str, str]]):
        if not isinstance(entries, Mapping) or not entries:
            raise ValueError(f"entries: expected a non-empty mapping {{id: (name, geometry)}}, got {entries!r}")
        infos = {}
        names = set()
        for cid, value in entries.items():
            if isinstance(cid, bool) or not isinstance(cid, int) or cid < 0:
                raise ValueError(f"entries: class ids must be non-negative integers, got {cid!r}")
            if not (isinstance(value, (tuple, list)) and len(value) == 2):
                raise ValueError(f"entries[{cid}]: expected (name, geometry), got {value!r}")
            name, geometry = value
            if geometry not in _GEOMETRIES:
                raise ValueError(f"entries[{cid}]: geometry must be 'line' or 'polygon', got {geometry!r}")
            if name in names:
                raise ValueError(f"entries[{cid}]: duplicated class name {name!r}")
            names.add(name)
            infos[cid] = ClassInfo(cid, str(name), geometry)
        self._infos = dict(sorted(infos.items()))

    # -- construction -------------------------------------------------------------------
    @classmethod
    def default(cls) -> "ClassTable":
        """MapTR's table: 0 divider (line), 1 ped_crossing (polygon), 2 boundary (line)."""
        return cls({0: ("divider", LINE), 1: ("ped_crossing", POLYGON), 2: ("boundary", LINE)})

    @classmethod
    def nuscenes_extended(cls) -> "ClassTable":
        """nuScenes Map (extended): MapTR's three classes plus 3 stop_line, 4 intersection and
        5 carpark_area, all three polygons (the stop-line *areas* of the map expansion).

        Example:
            >>> t = ClassTable.nuscenes_extended()
            >>> t.names, t.polygon_ids
            (('divider', 'ped_crossing', 'boundary', 'stop_line', 'intersection', 'carpark_area'), (1, 3, 4, 5))
        """
        return cls.default().extended({3: ("stop_line", POLYGON), 4: ("intersection", POLYGON),
                                       5: ("carpark_area", POLYGON)})

    @classmethod
    def named(cls, name: str) -> "ClassTable":
        """A predefined table by name: ``"default"`` or ``"nuscenes_extended"``.

        Example:
            >>> len(ClassTable.named("nuscenes_extended"))
            6
        """
        tables = {"default": cls.default, "nuscenes_extended": cls.nuscenes_extended}
        if name not in tables:
            raise ValueError(f"classes: expected a table name in {sorted(tables)}, got {name!r}")
        return tables[name]()

    def extended(self, extra: Mapping[int, tuple[str, str]]) -> "ClassTable":
        """A new table with ``extra`` entries added (or replacing entries of the same id)."""
        merged = {i: (c.name, c.geometry) for i, c in self._infos.items()}
        merged.update(extra)
        return ClassTable(merged)

    @classmethod
    def from_config(cls, value) -> "ClassTable":
        """Build from ``None`` (default), a ``ClassTable``, a table name (:meth:`named`), or ``{id: [name, geometry]}`` /
        ``[{"id":, "name":, "geometry":}]`` as read from YAML or JSON (string ids accepted)."""
        if value is None:
            return cls.default()
        if isinstance(value, ClassTable):
            return value
        if isinstance(value, str):
            return cls.named(value)
        if isinstance(value, Mapping):
            return cls({int(k): tuple(v) for k, v in value.items()})
        if isinstance(value, Iterable):
            return cls({int(d["id"]): (d["name"], d["geometry"]) for d in value})
        raise TypeError(f"classes: expected None, a ClassTable, a mapping or a list, got {type(value).__name__}")

    def to_config(self) -> dict:
        """``{id: [name, geometry]}``, the inverse of :meth:`from_config`."""
        return {i: [c.name, c.geometry] for i, c in self._infos.items()}

    # -- queries ------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._infos)

    def __iter__(self):
        return iter(self._infos.values())

    def __contains__(self, cid) -> bool:
        return cid in self._infos

    def __eq__(self, other) -> bool:
        return isinstance(other, ClassTable) and self._infos == other._infos

    def __repr__(self) -> str:
        body = ", ".join(f"{c.id}: ({c.name!r}, {c.geometry!r})" for c in self)
        return f"ClassTable({{{body}}})"

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self._infos)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self)

    @property
    def line_ids(self) -> tuple[int, ...]:
        return tuple(c.id for c in self if c.geometry == LINE)

    @property
    def polygon_ids(self) -> tuple[int, ...]:
        return tuple(c.id for c in self if c.geometry == POLYGON)

    @property
    def num_classes(self) -> int:
        """``max id + 1``: the width of a classification head over this table."""
        return max(self._infos) + 1

    def info(self, cid: int) -> ClassInfo:
        try:
            return self._infos[int(cid)]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"class id: expected one of {list(self._infos)}, got {cid!r}") from None

    def name(self, cid: int) -> str:
        return self.info(cid).name

    def geometry(self, cid: int) -> str:
        return self.info(cid).geometry

    def is_polygon(self, cid: int) -> bool:
        return self.info(cid).geometry == POLYGON

    def id_of(self, name: str) -> int:
        for c in self:
            if c.name == name:
                return c.id
        raise ValueError(f"class name: expected one of {list(self.names)}, got {name!r}")

    def polygon_mask(self, labels: torch.Tensor) -> torch.Tensor:
        """Boolean tensor, True where ``labels`` (any shape, integer) is a polygon class.

        Raises ``ValueError`` for an id that is not in the table.

        Example:
            >>> import torch
            >>> ClassTable.default().polygon_mask(torch.tensor([0, 1, 2])).tolist()
            [False, True, False]
        """
        import torch

        if not isinstance(labels, torch.Tensor) or labels.dtype.is_floating_point:
            raise TypeError(f"labels: expected an integer tensor, got {getattr(labels, 'dtype', type(labels))}")
        if labels.numel():
            known = torch.tensor(self.ids, device=labels.device)
            unknown = ~torch.isin(labels, known)
            if bool(unknown.any()):
                raise ValueError(
                    f"labels: expected class ids in {list(self.ids)}, got {labels[unknown].unique().tolist()}"
                )
        poly = torch.tensor(self.polygon_ids or (-1,), device=labels.device)
        return torch.isin(labels, poly)


DEFAULT_CLASSES = ClassTable.default()
NUSCENES_EXTENDED_CLASSES = ClassTable.nuscenes_extended()
