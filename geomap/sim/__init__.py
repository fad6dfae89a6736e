"""geomap.sim: the synthetic world, one :class:`Scene` per sample, seen by its sensors.

A :class:`Scene` (:func:`make_scene`: ground surface and relief, raised sidewalks, the painted
ground texture with its markings, vehicles, poles, facades, vegetation, light and sky; one
immutable description in ego metres) is built once per sample from a map frame, an
:class:`Appearance` and a seed. The sensors read it: the cameras (:func:`render_views`: images,
depth, ground and occluder masks), the LiDAR (:func:`simulate_sweep`, ray-cast against the
meshes :func:`lidar_meshes` builds from the same scene). Nothing is placed twice. The camera
geometry the cameras use (rigs, homographies, ray directions) is :mod:`geomap.bev`.

>>> from geomap.data import MapElement, MapFrame
>>> from geomap.bev import CameraRig
>>> scene = make_scene(MapFrame(gt=[MapElement(2, [[6.0, -30.0], [6.0, 30.0]])]), seed=0,
...                    appearance=Appearance(poles=15.0))
>>> views = render_views(scene, CameraRig.nuscenes((32, 56)))
>>> pts = simulate_sweep(scene, LidarConfig(beams=4, azimuth_step_deg=5.0))
>>> views["images"].shape, pts.shape[1], views["poles"] is scene.poles
(torch.Size([6, 3, 32, 56]), 5, True)
"""
from .appearance import APPEARANCE_RANGES, Appearance
from .camera import render_views
from .lidar import (SURFACES, LidarConfig, LidarScene, build_lidar_scene, frame_scene, lidar_meshes, marking_mask,
                    simulate_sweep)
from .light import apply_fog, sample_light, shadow_polygons
from .paint import cast_shadows, paint_bev, pave_sidewalks, sidewalk_labels, vary_texture
from .placement import (SIDEWALK_HEIGHT, crown_height, outward_side, place_facades, place_occluders, place_poles,
                        place_sidewalks, place_vegetation, scene_poles)
from .relief import GroundRelief, RaisedGround, relief_hits, render_relief_ground
from .scene import Scene, make_scene

__all__ = [
    "Scene", "make_scene", "Appearance", "APPEARANCE_RANGES",
    "render_views", "LidarConfig", "LidarScene", "lidar_meshes", "build_lidar_scene", "frame_scene", "simulate_sweep",
    "marking_mask", "SURFACES", "paint_bev", "pave_sidewalks", "sidewalk_labels", "vary_texture", "cast_shadows",
    "sample_light", "shadow_polygons", "apply_fog",
    "place_occluders", "place_poles", "scene_poles", "place_facades", "place_sidewalks", "place_vegetation",
    "outward_side", "crown_height", "SIDEWALK_HEIGHT",
    "GroundRelief", "RaisedGround", "relief_hits", "render_relief_ground",
]
