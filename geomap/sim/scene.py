"""One synthetic world per sample: the :class:`Scene` that every sensor reads.

:func:`make_scene` builds it once from a map frame, an :class:`~geomap.sim.Appearance` and a
seed: the ground surface (relief and raised sidewalks), the painted ground texture (markings,
curbs, crossings, paving, stains, shadows), the vehicle boxes, poles, facades and vegetation,
the light (sun, brightness) and the sky. The cameras (:func:`~geomap.sim.render_views`) and
the LiDAR (:func:`~geomap.sim.simulate_sweep`, its meshes built from the same objects) read it;
nothing is placed twice. Each part draws from its own random stream of the seed, so equal
seeds give equal scenes, and a scene is immutable: rendering it twice gives the same images.

>>> from geomap.data import MapElement, MapFrame
>>> s = make_scene(MapFrame(gt=[MapElement(2, [[8.0, -30.0], [8.0, 30.0]])]), seed=1,
...                appearance=Appearance(poles=15.0))
>>> s.texture.shape, s.vehicles.shape[1], s.poles.shape[1], bool((s.poles[:, 0] > 8.0).all())
(torch.Size([3, 256, 128]), 6, 3, True)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas
from ._common import check_frame_args, check_range, check_seed
from .appearance import Appearance
from .light import sample_light, shadow_polygons
from .paint import cast_shadows, paint_bev, pave_sidewalks, sidewalk_labels, vary_texture
from .placement import (SIDEWALK_HEIGHT, place_facades, place_occluders, place_sidewalks, place_vegetation,
                        scene_poles)
from .relief import GroundRelief, RaisedGround

__all__ = ["Scene", "make_scene", "MAX_RELIEF", "MAX_CANVAS_PIXELS"]

SKY_SEED = 104729  # seed offset of the sky, the vehicles' paint and (after them) the cameras' photometry
MAX_RELIEF = 5.0  # the strongest relief a scene accepts
MAX_CANVAS_PIXELS = 4096 * 4096  # the largest painted ground


@dataclass(frozen=True, eq=False)
class Scene:
    """The synthetic world of one sample, in ego metres (x right, y forward, z up).

    Made by :func:`make_scene`; the sensors only read it.

    Attributes:
        frame: the map frame the world is built on.
        classes: its class table.
        canvas: the range and resolution of the painted ground (vehicles stand inside it).
        seed: the sample seed.
        appearance: the roadside world and weather asked for.
        relief: the height field of the ground (:class:`~geomap.sim.GroundRelief`; zero when flat).
        flat: whether the ground is the plane ``z = 0`` (relief strength 0).
        surface: the ground the cameras see: ``relief``, or a
            :class:`~geomap.sim.relief.RaisedGround` over it with the raised sidewalks.
        texture: ``(3, H, W)`` the painted ground on ``canvas`` (row 0 = ``y_min``), with the
            paving, texture variation and shadows of the appearance.
        vehicles: ``(K, 6)`` float64 boxes ``(x, y, yaw, length, width, height)``
            (:func:`~geomap.sim.placement.place_occluders`).
        vehicle_paint: ``(K, 3)`` float64 body colours of the vehicles.
        vehicle_sun: ``(3,)`` the direction the vehicles are shaded from (the ``sun`` when
            ``appearance.lighting > 0``, else one drawn per sample).
        poles: ``(N, 3)`` ``(x, y, height)``; facades: ``(F, 7)``; vegetation: ``(V, 5)``;
            sidewalks: convex ``(3 or 4, 2)`` pieces (see :mod:`geomap.sim.placement`).
        shadows: convex ``(P, 2)`` ground shadow polygons (with ``appearance.lighting > 0``).
        sun: ``(3,)`` unit direction towards the sun; brightness: the light's brightness factor.
        horizon, zenith: ``(3,)`` sky colours; haze: the distance scale (m) of the ground's haze.
        camera_stream: the state of the random stream the cameras' photometry continues
            (:meth:`camera_rng`).
    """

    frame: MapFrame
    classes: ClassTable
    canvas: Canvas
    seed: int
    appearance: Appearance
    relief: GroundRelief
    flat: bool
    surface: object
    texture: torch.Tensor
    vehicles: torch.Tensor
    vehicle_paint: np.ndarray
    vehicle_sun: np.ndarray | None
    poles: np.ndarray
    facades: np.ndarray
    vegetation: np.ndarray
    sidewalks: tuple
    shadows: tuple
    sun: np.ndarray
    brightness: float
    horizon: np.ndarray
    zenith: np.ndarray
    haze: float
    camera_stream: dict

    def camera_rng(self) -> np.random.Generator:
        """A new generator at :attr:`camera_stream` (each call starts at the same state).

        Example:
            >>> s = make_scene(MapFrame(), canvas=Canvas(height=8, width=4))
            >>> s.camera_rng().random() == s.camera_rng().random()
            True
        """
        g = np.random.Generator(np.random.PCG64())
        g.bit_generator.state = self.camera_stream
        return g

    @property
    def has_objects(self) -> bool:
        """Whether poles, facades or vegetation stand in the world."""
        return bool(len(self.poles) or len(self.facades) or len(self.vegetation))


def _check_relief(relief, seed):
    """``(GroundRelief, flat)`` of a strength in ``[0, MAX_RELIEF]`` or a given GroundRelief."""
    if isinstance(relief, GroundRelief):
        return relief, False
    if isinstance(relief, bool) or not isinstance(relief, (int, float, np.floating, np.integer)):
        raise ValueError(f"relief: expected a strength >= 0 or a GroundRelief, got {relief!r}")
    s = check_range("relief", relief, 0.0, MAX_RELIEF)
    return GroundRelief.from_seed(seed, s), s == 0


def _objects(frame, classes, seed, appearance):
    """The roadside placements of an appearance: poles, facades, vegetation, sidewalks."""
    return {"poles": scene_poles(frame, classes=classes, seed=seed, spacing=appearance.poles)
            if appearance.poles > 0 else np.zeros((0, 3)),
            "facades": place_facades(frame, classes=classes, seed=seed) if appearance.facades else np.zeros((0, 7)),
            "vegetation": place_vegetation(frame, classes=classes, seed=seed, density=appearance.vegetation),
            "sidewalks": tuple(place_sidewalks(frame, classes=classes, seed=seed)) if appearance.facades else ()}


def _ground(tex, surface, canvas, boxes, objects, appearance, seed):
    """The texture and surface with the paved, raised sidewalks, the texture variation and the
    shadows under the sample's sun: ``(tex, surface, shadows)``."""
    if objects["sidewalks"]:
        labels = sidewalk_labels(objects["sidewalks"], canvas)
        tex = pave_sidewalks(tex, objects["sidewalks"], canvas, seed, labels=labels)
        raised = torch.as_tensor((labels > 0) * SIDEWALK_HEIGHT, dtype=tex.dtype, device=tex.device)
        surface = RaisedGround(surface, raised, canvas)
    tex = vary_texture(tex, seed, appearance.texture)
    shadows = ()
    if appearance.lighting > 0:
        sun = sample_light(seed, appearance.lighting)[0]
        shadows = tuple(shadow_polygons(sun, objects["facades"], np.asarray(boxes, np.float64), objects["poles"],
                                        vegetation=objects["vegetation"], surface=surface))
        tex = cast_shadows(tex, list(shadows), canvas, sun)
    return tex, surface, shadows


def _sky_and_paint(seed, n_vehicles):
    """The sky colours, haze distance, vehicle paints and shading direction, in the order of
    one random stream, and the stream's state after them."""
    rng = np.random.default_rng(seed + SKY_SEED)
    horizon = np.clip(rng.uniform(0.75, 0.92) + rng.normal(0, 0.02, 3), 0, 1)
    zenith = np.clip(np.array([0.35, 0.55, 0.85]) * rng.uniform(0.8, 1.1) + rng.normal(0, 0.03, 3), 0, 1)
    haze = rng.uniform(150.0, 400.0)
    drawn, paint = None, np.zeros((0, 3))
    if n_vehicles:
        drawn = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.6, 1.5)])
        paint = np.array([np.clip(rng.choice([rng.uniform(0.05, 0.9, 3), np.full(3, rng.uniform(0.05, 0.95))]), 0, 1)
                          for _ in range(n_vehicles)], np.float64).reshape(-1, 3)
    return horizon, zenith, float(haze), drawn, paint, rng.bit_generator.state


def make_scene(frame: MapFrame, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES, seed: int = 0,
               appearance: Appearance | None = None, relief=0.0, occluders: bool = True,
               num_occluders: int | None = None, dtype=torch.float32, device=None) -> Scene:
    """Build the synthetic world of one sample (every object placed once, for every sensor).

    Args:
        frame: the map (ego BEV metres): painted on the ground, guides the placement.
        canvas: range and resolution of the painted ground (at most 4096 x 4096 pixels); the
            vehicles stand inside it.
        classes: the class table of the frame's class ids.
        seed: the sample seed (a non-negative int).
        appearance: the roadside world and weather (``None``: none).
        relief: strength in ``[0, 5]`` of a non-flat ground (:meth:`GroundRelief.from_seed`
            of ``seed``: grades, hills, crown; 0: flat), or a given
            :class:`~geomap.sim.GroundRelief`.
        occluders: put vehicle boxes in the lanes.
        num_occluders: their number in ``[0, 50]`` (default 2 to 6 by seed).
        dtype, device: of the texture (use the cameras' for exact rendering).

    Returns:
        The :class:`Scene`.

    Example:
        >>> from geomap.data import MapFrame
        >>> a, b = make_scene(MapFrame(), seed=3), make_scene(MapFrame(), seed=3)
        >>> bool(torch.equal(a.texture, b.texture) and torch.equal(a.vehicles, b.vehicles))
        True
        >>> make_scene(MapFrame(), relief=9.0)
        Traceback (most recent call last):
        ...
        ValueError: relief: expected a value in [0.0, 5.0], got 9.0
    """
    check_frame_args(frame, canvas, classes)
    seed = check_seed(seed)
    if appearance is None:
        appearance = Appearance()
    if not isinstance(appearance, Appearance):
        raise TypeError(f"appearance: expected an Appearance or None, got {type(appearance).__name__}")
    if canvas.size[0] * canvas.size[1] > MAX_CANVAS_PIXELS:
        raise ValueError(f"canvas: expected at most {MAX_CANVAS_PIXELS} pixels (4096 x 4096), got {canvas.size}")
    base, flat = _check_relief(relief, seed)
    tex = paint_bev(frame, canvas, classes=classes, seed=seed, dtype=dtype, device=device)
    boxes = (place_occluders(frame, canvas, classes=classes, seed=seed, count=num_occluders) if occluders
             else torch.zeros(0, 6, dtype=torch.float64))
    objects = _objects(frame, classes, seed, appearance)
    tex, surface, shadows = _ground(tex, base, canvas, boxes, objects, appearance, seed)
    sun, brightness = sample_light(seed, appearance.lighting)
    horizon, zenith, haze, drawn, paint, state = _sky_and_paint(seed, len(boxes))
    return Scene(frame=frame, classes=classes, canvas=canvas, seed=seed, appearance=appearance, relief=base,
                 flat=flat, surface=surface, texture=tex, vehicles=boxes, vehicle_paint=paint,
                 vehicle_sun=sun if appearance.lighting > 0 else drawn, shadows=shadows, sun=sun,
                 brightness=brightness, horizon=horizon, zenith=zenith, haze=haze, camera_stream=state, **objects)
