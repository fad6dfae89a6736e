"""The synthetic world: procedural road scenes, deterministic by seed, unlimited frames.

Each seed draws one scene in a local world frame and one ego pose in it, then extracts the
frame's ground truth with the same shapely protocol as the real loaders
(:func:`geomap.data.geometry.extract_local_map` semantics):

- layouts: straight road, curve (radius 25-150 m, left or right), T junction, X junction
  (crossing angle 60-120 degrees);
- cross-section: 1-4 lanes per direction (sometimes one-way), lane width 2.8-3.8 m, centre
  marking (double solid, or dashed for 1 + 1 roads) or a raised median island (1-4 m),
  dashed lane lines between same-direction lanes, optional solid edge lines, a shoulder
  (0.3-1.5 m) up to the curb;
- drivable area = union of the road strips with rounded curb fillets at junctions (radius
  3-10 m), minus islands; a mid-block refuge island makes an interior ring (a hole);
- crosswalks on junction arms (set back from the junction, spanning curb to curb) and
  mid-block; lane lines stop before them;
- clutter: gaps in lane lines (short dividers), short turn-lane dividers near junctions, ego
  positions up to 35 m from the junction so crossings and boundaries get cut by the range.

Classes (by name in the class table): ``divider`` (every lane marking line, continuous
polylines as map annotations store them), ``ped_crossing`` (closed clockwise rings),
``boundary`` (curbs = outlines of the drivable area). ``frame.meta["divider_style"]`` gives,
for every ``gt`` element, ``"dashed"``, ``"solid"``, ``"double_solid"`` or ``""`` (not a
divider) and ``frame.meta["divider_colour"]`` ``"white"``/``"yellow"``/``""``, so an image
painter can draw dashes.

``SyntheticWorld`` can also mix in frames of real Argoverse 2 maps (virtual ego poses along
their lanes) with ``real_maps=[log_dir, ...]`` and ``real_fraction``.

>>> f = synthetic_frame(3)
>>> f.sample_token, len(f.gt) > 0
('synthetic_3', True)
>>> synthetic_frame(3).to_toolkit() == f.to_toolkit()
True
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import shapely
from shapely import ops
from shapely.geometry import Polygon

from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .elements import MapElement, MapFrame
from .geometry import _lines_of, _polygons_of, area_boundaries, city_to_bev, clip_lines, clip_polygons

__all__ = ["synthetic_frame", "SyntheticWorld", "SPLIT_OFFSETS"]

#: first frame seed of each split; train seeds lie in [0, 2**31), val seeds in [2**31, 2**32).
SPLIT_OFFSETS = {"train": 0, "val": 2 ** 31}
_SPLIT_SPAN = 2 ** 31
_HALF_LENGTH = 120.0  # metres of road on each side of the scene centre


# ------------------------------------------------------------------------------------------
# Roads as centrelines parametrized by arc length s
# ------------------------------------------------------------------------------------------
@dataclass
class _Road:
    origin: np.ndarray  # centreline point at s = 0
    heading: float  # tangent angle at s = 0
    curvature: float = 0.0  # 1 / radius, signed (left positive)
    s_range: tuple = (-_HALF_LENGTH, _HALF_LENGTH)
    right: float = 0.0  # curb offset on the right (negative offsets), > 0
    left: float = 0.0  # curb offset on the left, > 0
    lanes_fwd: list = field(default_factory=list)
    lanes_bwd: list = field(default_factory=list)

    def frame(self, s: np.ndarray):
        """Centre points (K, 2), unit tangents and left normals at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        if abs(self.curvature) < 1e-9:
            ang = np.full_like(s, self.heading)
            t0 = np.array([math.cos(self.heading), math.sin(self.heading)])
            pts = self.origin + s[:, None] * t0
        else:
            k = self.curvature
            ang = self.heading + k * s
            # integral of (cos, sin)(heading + k s) ds
            pts = self.origin + np.stack([(np.sin(ang) - math.sin(self.heading)) / k,
                                          (math.cos(self.heading) - np.cos(ang)) / k], axis=1)
        tan = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        nrm = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
        return pts, tan, nrm

    def samples(self, s0: float, s1: float) -> np.ndarray:
        if abs(self.curvature) < 1e-9:
            return np.array([s0, s1])
        n = max(2, int(math.ceil(abs(s1 - s0) / 2.0)) + 1)  # a vertex every <= 2 m
        return np.linspace(s0, s1, n)

    def offset_line(self, d: float, s0: float, s1: float) -> np.ndarray:
        s = self.samples(s0, s1)
        c, _, n = self.frame(s)
        return c + d * n

    def strip(self, d0: float, d1: float, s0: float | None = None, s1: float | None = None) -> Polygon:
        s0 = self.s_range[0] if s0 is None else s0
        s1 = self.s_range[1] if s1 is None else s1
        a = self.offset_line(d0, s0, s1)
        b = self.offset_line(d1, s0, s1)
        return Polygon(np.concatenate([a, b[::-1]], axis=0))


def _uniform(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _cross_section(rng):
    """Lane counts, widths and markings of one road; offsets are signed (left positive)."""
    one_way = rng.random() < 0.12
    nf = int(rng.integers(1, 5))
    nb = 0 if one_way else int(rng.integers(1, 5))
    if not one_way and rng.random() < 0.5:
        nb = nf  # symmetric roads are the common case
    w = _uniform(rng, 2.8, 3.8)
    island = (not one_way) and nf + nb >= 3 and rng.random() < 0.25
    mw = _uniform(rng, 1.0, 4.0) if island else 0.0
    shoulder_r = _uniform(rng, 0.3, 1.5)
    shoulder_l = _uniform(rng, 0.3, 1.5)
    edge_lines = rng.random() < 0.6
    if one_way:  # centre the carriageway on the centreline
        base = -nf * w / 2.0
        lane_edges = [base + k * w for k in range(nf + 1)]
    else:
        lane_edges = [-mw / 2.0 - k * w for k in range(nf, -1, -1)] + [mw / 2.0 + k * w for k in range(nb + 1)]
    lines = []  # (offset, style, colour)
    if one_way:
        for d in lane_edges[1:-1]:
            lines.append((d, "dashed", "white"))
    else:
        fwd_edges = lane_edges[: nf + 1]
        bwd_edges = lane_edges[nf + 1:]
        for d in fwd_edges[1:-1] + bwd_edges[1:-1]:
            lines.append((d, "dashed", "white"))
        if not island:
            style = "dashed" if (nf == 1 and nb == 1 and rng.random() < 0.35) else "double_solid"
            lines.append((0.0, style, "yellow"))
    if edge_lines:
        lines.append((lane_edges[0], "solid", "white"))
        lines.append((lane_edges[-1], "solid", "white"))
    right = -lane_edges[0] + shoulder_r
    left = lane_edges[-1] + shoulder_l
    # lane centre offsets and travel direction (+1 along s, -1 against)
    if one_way:
        lanes = [((lane_edges[k] + lane_edges[k + 1]) / 2.0, 1) for k in range(nf)]
    else:
        lanes = [((lane_edges[k] + lane_edges[k + 1]) / 2.0, 1) for k in range(nf)]
        lanes += [((lane_edges[nf + 1 + k] + lane_edges[nf + 2 + k]) / 2.0, -1) for k in range(nb)]
    return dict(right=right, left=left, lines=lines, island=mw, lanes=lanes, lane_width=w)


def _cut(intervals, lo, hi):
    """Remove (lo, hi) from a list of (a, b) intervals."""
    out = []
    for a, b in intervals:
        if hi <= a or lo >= b:
            out.append((a, b))
            continue
        if a < lo:
            out.append((a, lo))
        if hi < b:
            out.append((hi, b))
    return out


def _crosswalk(road: _Road, s_c: float, width: float) -> np.ndarray:
    s = np.array([s_c - width / 2.0, s_c + width / 2.0])
    c, _, n = road.frame(s)
    r, l = road.right + 0.3, road.left + 0.3
    ring = np.array([c[0] - r * n[0], c[1] - r * n[1], c[1] + l * n[1], c[0] + l * n[0]])
    return ring


def _fillet(poly, r):
    if r <= 0:
        return poly
    return poly.buffer(r, quad_segs=3, join_style="round").buffer(-r, quad_segs=3, join_style="round")


@dataclass
class _Layout:
    """The roads of one scene and what the later stages cut from or add to them."""
    kind: str  # "straight", "curve", "T" or "X"
    main: _Road
    main_cs: dict  # the main road's cross-section (:func:`_cross_section`)
    cross: _Road | None  # the crossing road of a junction
    roads: list  # [(road, cross-section)]
    line_ivals: dict  # id(road) -> [(s0, s1)]: where its lane lines run
    crossings: list = field(default_factory=list)  # crosswalk rings
    islands: list = field(default_factory=list)  # polygons cut out of the drivable area
    turn_segments: dict = field(default_factory=dict)  # id(road) -> [(s0, s1)]: solid turn-lane stretches
    centre_cuts: list = field(default_factory=list)  # (s0, s1, half width): lines within it removed there
    ego_from: dict = field(default_factory=dict)  # smallest ego s per road (a T's side road: outside the through road)
    fillet: float = 0.0  # curb fillet radius at a junction


def _draw_roads(rng) -> _Layout:
    """The layout kind, the main road (straight or curved) and a junction's crossing road."""
    kind = rng.choice(["straight", "curve", "T", "X"], p=[0.25, 0.25, 0.22, 0.28])
    main_cs = _cross_section(rng)
    heading = _uniform(rng, -math.pi, math.pi)
    curv = 0.0
    if kind == "curve":
        curv = (1.0 if rng.random() < 0.5 else -1.0) / _uniform(rng, 25.0, 150.0)
        # keep the inner curb offset well inside the radius
        curv = float(np.sign(curv) * min(abs(curv), 0.6 / max(main_cs["left"], main_cs["right"], 1.0)))
    main = _Road(np.zeros(2), heading, curv, right=main_cs["right"], left=main_cs["left"])
    if kind == "curve":
        main.s_range = (-min(_HALF_LENGTH, 0.9 * math.pi / abs(curv)), min(_HALF_LENGTH, 0.9 * math.pi / abs(curv)))
    roads = [(main, main_cs)]
    cross = None
    if kind in ("T", "X"):
        cs = _cross_section(rng)
        ang = heading + math.radians(_uniform(rng, 60.0, 120.0))
        cross = _Road(np.zeros(2), ang, 0.0, right=cs["right"], left=cs["left"])
        if kind == "T":
            # the side road starts inside the main road and leaves on its left or right side
            side = 1.0 if rng.random() < 0.5 else -1.0
            if side < 0:
                cross.heading += math.pi
            cross.s_range = (0.0, _HALF_LENGTH)
        roads.append((cross, cs))
    line_ivals = {id(r): [(r.s_range[0], r.s_range[1])] for r, _ in roads}
    return _Layout(kind, main, main_cs, cross, roads, line_ivals)


def _junction_arms(rng, lay: _Layout) -> None:
    """On each arm of a junction: a crosswalk (probability 0.75), the stop region where the lane
    lines end, and sometimes a solid turn-lane stretch before it; also the curb fillet radius."""
    main, cross, kind = lay.main, lay.cross, lay.kind
    # junction half-extent along each road: the other road's half width over sin(angle)
    sin_a = abs(math.sin(cross.heading - main.heading)) or 1.0
    half_main = max(cross.left, cross.right) / sin_a  # along the main road
    half_cross = max(main.left, main.right) / sin_a  # along the cross road
    lay.fillet = fillet = _uniform(rng, 3.0, 10.0)
    if kind == "T":
        lay.ego_from[id(cross)] = half_cross + 1.0
    for road, half, arms in ((main, half_main, (-1, 1)), (cross, half_cross, (1,) if kind == "T" else (-1, 1))):
        # a T's through road keeps its lines on the side opposite the side road half the time
        keep_through = rng.random() < 0.5 if road is main and kind == "T" else False
        for arm in arms:
            gap = _uniform(rng, 0.5, 2.5) + fillet * 0.3
            cw_w = _uniform(rng, 3.0, 5.0)
            has_cw = rng.random() < 0.75 and not (road is main and kind == "T" and keep_through)
            s_cw = arm * (half + gap + cw_w / 2.0)
            stop = half + gap + (cw_w + _uniform(rng, 1.0, 3.0) if has_cw else _uniform(rng, 0.0, 2.0))
            if has_cw:
                lay.crossings.append(_crosswalk(road, s_cw, cw_w))
            if not keep_through:
                lo, hi = (-stop, 0.0) if arm < 0 else (0.0, stop)
                if road is cross and kind == "T":
                    lo, hi = road.s_range[0], stop
                lay.line_ivals[id(road)] = _cut(lay.line_ivals[id(road)], lo, hi)
            # clutter: a short solid stretch of a lane line before the stop region (turn lane)
            if rng.random() < 0.3:
                length = _uniform(rng, 8.0, 25.0)
                s0, s1 = sorted((arm * stop, arm * (stop + length)))
                lay.turn_segments.setdefault(id(road), []).append((s0, s1))


def _mid_block(rng, lay: _Layout) -> None:
    """Without a junction: sometimes (probability 0.35) a mid-block crosswalk, and on a two-way
    road without a median half of those get a pedestrian refuge island (a hole in the area)."""
    main, main_cs = lay.main, lay.main_cs
    if rng.random() < 0.35:
        s_c = _uniform(rng, -25.0, 25.0)
        cw_w = _uniform(rng, 3.0, 5.0)
        lay.crossings.append(_crosswalk(main, s_c, cw_w))
        stop = cw_w / 2.0 + _uniform(rng, 1.0, 3.0)
        lay.line_ivals[id(main)] = _cut(lay.line_ivals[id(main)], s_c - stop, s_c + stop)
        if main_cs["island"] == 0.0 and main_cs["lanes"][-1][1] < 0 and rng.random() < 0.5:
            # a pedestrian refuge island in the middle: an interior ring of the drivable area
            rw = _uniform(rng, 1.2, 2.5)
            i0, i1 = s_c + cw_w / 2 + 0.5, s_c + cw_w / 2 + _uniform(rng, 5.0, 12.0)
            lay.islands.append(main.strip(-rw / 2, rw / 2, i0, i1))
            lay.centre_cuts.append((i0 - 1.0, i1 + 1.0, rw / 2 + 0.3))  # the centre line goes around


def _lane_lines(rng, lay: _Layout) -> list:
    """Every lane marking as ``(points, style, colour)`` where its road's line intervals allow,
    with clutter: random gaps in dashed lines (short dividers) and the solid turn-lane stretches."""
    gaps = rng.random() < 0.3
    dividers = []
    for road, cs in lay.roads:
        for d, style, colour in cs["lines"]:
            mine = list(lay.line_ivals[id(road)])
            if gaps and style == "dashed" and rng.random() < 0.5:
                g0 = _uniform(rng, -30.0, 30.0)
                mine = _cut(mine, g0, g0 + _uniform(rng, 5.0, 25.0))
            if road is lay.main:
                for s0, s1, hw in lay.centre_cuts:
                    if abs(d) < hw:
                        mine = _cut(mine, s0, s1)
            if style == "dashed" and colour == "white":
                for s0, s1 in lay.turn_segments.get(id(road), ()):
                    mine = _cut(mine, s0, s1)
                    dividers.append((road.offset_line(d, s0, s1), "solid", "white"))
            for a, b in mine:
                if b - a > 0.5:
                    dividers.append((road.offset_line(d, a, b), style, colour))
    return dividers


def _drivable_area(lay: _Layout):
    """Union of the road strips with rounded curb fillets, minus the median and refuge islands
    (a median runs where its road's lane lines do)."""
    for road, cs in lay.roads:
        if cs["island"] > 0:
            for a, b in lay.line_ivals[id(road)]:
                if b - a > 2.0:
                    lay.islands.append(road.strip(-cs["island"] / 2, cs["island"] / 2, a, b).buffer(
                        0.4, quad_segs=2).buffer(-0.4, quad_segs=2))
    area = ops.unary_union([r.strip(-r.right, r.left) for r, _ in lay.roads])
    area = _fillet(area, lay.fillet)
    if lay.islands:
        area = area.difference(ops.unary_union(lay.islands))
    return area


def _scene(rng):
    """Draw one scene: returns the layout kind, dividers [(pts, style, colour)], crossings [ring],
    the drivable area polygon, candidate ego lanes [(road, d, direction, smallest s)] and whether
    it has a junction."""
    lay = _draw_roads(rng)
    if lay.cross is not None:
        _junction_arms(rng, lay)
    else:
        _mid_block(rng, lay)
    dividers = _lane_lines(rng, lay)
    area = _drivable_area(lay)
    candidates = [(road, d, direction, lay.ego_from.get(id(road), road.s_range[0]))
                  for road, cs in lay.roads for d, direction in cs["lanes"]]
    return lay.kind, dividers, lay.crossings, area, candidates, lay.cross is not None


def _ego_pose(rng, candidates, junction: bool):
    road, d, direction, lo = candidates[int(rng.integers(len(candidates)))]
    hi = road.s_range[1]
    if junction:
        s = _uniform(rng, max(lo, -35.0), min(hi, 35.0))
    else:
        s = _uniform(rng, max(lo, -20.0), min(hi, 20.0))
    c, t, n = road.frame(np.array([s]))
    pos = c[0] + (d + _uniform(rng, -0.4, 0.4)) * n[0]
    yaw = math.atan2(t[0, 1], t[0, 0]) + (0.0 if direction > 0 else math.pi) + math.radians(_uniform(rng, -3.0, 3.0))
    pose = np.eye(4)
    cy, sy = math.cos(yaw), math.sin(yaw)
    pose[:2, :2] = [[cy, -sy], [sy, cy]]
    pose[:2, 3] = pos
    return pose


def _check_seed(seed, name="seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{name}: expected a non-negative int, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"{name}: expected a non-negative int, got {seed}")
    return int(seed)


def synthetic_frame(seed: int, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES) -> MapFrame:
    """One procedural frame, a pure function of ``seed``.

    Args:
        seed: non-negative int; equal seeds give equal frames.
        canvas: the BEV range the elements are clipped to.
        classes: class table; ``divider``, ``ped_crossing``, ``boundary`` are produced for
            the names present in it.

    Returns:
        :class:`MapFrame` with ``sample_token = "synthetic_<seed>"``, ``ego_pose`` the 4 x 4
        world <- ego pose (ego axes x forward, y left as Argoverse 2) and ``meta`` with
        ``layout``, ``divider_style`` and ``divider_colour`` (one entry per ``gt`` element).

    Example:
        >>> f = synthetic_frame(0)
        >>> all(e.class_id in (0, 1, 2) for e in f.gt), f.meta["layout"] in ("straight", "curve", "T", "X")
        (True, True)
    """
    seed = _check_seed(seed)
    if not isinstance(canvas, Canvas):
        raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
    if not isinstance(classes, ClassTable):
        raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
    rng = np.random.default_rng(seed)
    kind, dividers, crossings, area, candidates, junction = _scene(rng)
    pose = _ego_pose(rng, candidates, junction)
    names = set(classes.names)
    gt, styles, colours = [], [], []
    if "divider" in names:
        cid = classes.id_of("divider")
        groups: dict = {}
        for pts, style, colour in dividers:
            groups.setdefault((style, colour), []).append(city_to_bev(pts, pose))
        for (style, colour), lines in sorted(groups.items()):
            for p in clip_lines(lines, canvas):
                gt.append(MapElement(cid, p))
                styles.append(style)
                colours.append(colour)
    if "ped_crossing" in names:
        cid = classes.id_of("ped_crossing")
        for p in clip_polygons([city_to_bev(r, pose) for r in crossings], canvas):
            gt.append(MapElement(cid, p))
            styles.append("")
            colours.append("")
    if "boundary" in names:
        cid = classes.id_of("boundary")
        bev_area = shapely.transform(area, lambda xy: city_to_bev(xy, pose))
        for p in area_boundaries([bev_area], canvas):
            gt.append(MapElement(cid, p))
            styles.append("")
            colours.append("")
    return MapFrame(gt=gt, sample_token=f"synthetic_{seed}", ego_pose=pose,
                    meta={"layout": str(kind), "divider_style": styles, "divider_colour": colours})


class SyntheticWorld(Sequence):
    """An indexable, deterministic stream of synthetic frames with disjoint train/val seeds.

    ``world[i]`` is ``synthetic_frame(SPLIT_OFFSETS[split] + (seed * 1_000_003 + i) % 2**31)``:
    train frames use seeds in ``[0, 2**31)`` and val frames seeds in ``[2**31, 2**32)``, so the
    splits never share a frame. With ``real_maps`` a fraction of the indices (chosen by the
    frame seed) are real Argoverse 2 map frames at a virtual ego pose instead.

    Args:
        split: ``"train"`` or ``"val"``.
        seed: world seed (different worlds of one split are shifted streams).
        canvas: BEV range.
        classes: class table.
        length: ``len(world)``; any index below it is valid (the stream itself is unlimited).
        real_maps: optional list of Argoverse 2 log folders (or loaded ``Av2Log``) to draw
            real map geometry from.
        real_fraction: probability that a frame comes from ``real_maps``.

    Example:
        >>> w = SyntheticWorld("val", length=10)
        >>> len(w), w[2].sample_token == SyntheticWorld("val", length=10)[2].sample_token
        (10, True)
    """

    def __init__(self, split: str = "train", seed: int = 0, *, canvas: Canvas = Canvas(),
                 classes: ClassTable = DEFAULT_CLASSES, length: int = 10_000, real_maps: Sequence = (),
                 real_fraction: float = 0.5):
        if split not in SPLIT_OFFSETS:
            raise ValueError(f"split: expected 'train' or 'val', got {split!r}")
        self.split = split
        self.seed = _check_seed(seed)
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < 0:
            raise ValueError(f"length: expected a non-negative int, got {length!r}")
        self.length = int(length)
        if not isinstance(canvas, Canvas):
            raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
        if not isinstance(classes, ClassTable):
            raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
        self.canvas, self.classes = canvas, classes
        rf = float(real_fraction)
        if not 0.0 <= rf <= 1.0:
            raise ValueError(f"real_fraction: expected a value in [0, 1], got {real_fraction!r}")
        self.real_fraction = rf
        self._real = []
        if real_maps:
            from .av2 import Av2Log, load_av2_log
            self._real = [m if isinstance(m, Av2Log) else load_av2_log(m) for m in real_maps]

    def frame_seed(self, index: int) -> int:
        """The ``synthetic_frame`` seed of ``world[index]``."""
        return SPLIT_OFFSETS[self.split] + (self.seed * 1_000_003 + int(index)) % _SPLIT_SPAN

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"index: expected an int, got {type(index).__name__}")
        if not -self.length <= index < self.length:
            raise IndexError(f"index: expected a value in [0, {self.length}), got {index}")
        index = int(index) % self.length
        fs = self.frame_seed(index)
        if self._real:
            rng = np.random.default_rng([fs, 7])
            if rng.random() < self.real_fraction:
                from .av2 import av2_virtual_frame
                log = self._real[int(rng.integers(len(self._real)))]
                return av2_virtual_frame(log, fs, canvas=self.canvas, classes=self.classes)
        return synthetic_frame(fs, canvas=self.canvas, classes=self.classes)
