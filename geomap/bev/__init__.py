"""geomap.bev: cameras <-> bird's-eye view.

Camera rigs on kornia ``PinholeCamera`` (:class:`CameraRig`, nuScenes layout and Argoverse 2
calibration), ground-plane homographies (:func:`ground_homographies`), inverse perspective
mapping (:func:`lift_to_bev`, :func:`render_ground`), the model's differentiable
:class:`FeatureLifter` (parameter-free IPM) and the learned lifters :class:`GKTLifter`
(geometry-guided kernel attention) and :class:`SCALifter` (BEVFormer-style deformable), synthetic camera views painted from map elements (:func:`paint_bev`,
:func:`render_views`; the roadside world and weather of :class:`Appearance`), a synthetic spinning LiDAR (:func:`simulate_sweep`) and the 3D export
of a frame's map (:func:`export_glb`).
"""
from .homography import canvas_to_metres, ground_homographies, ground_points
from .lift import FeatureLifter, ground_hits, ground_visibility, lift_to_bev, pixel_rays, render_ground
from .rig import AV2_EGO_HEIGHT, AV2_RING_CAMERAS, NUSCENES_CAMERAS, CameraRig, av2_to_geomap, geomap_to_av2

__all__ = [
    "CameraRig", "NUSCENES_CAMERAS", "AV2_RING_CAMERAS", "AV2_EGO_HEIGHT", "av2_to_geomap", "geomap_to_av2",
    "ground_homographies", "canvas_to_metres", "ground_points",
    "lift_to_bev", "render_ground", "ground_visibility", "ground_hits", "pixel_rays", "FeatureLifter",
]
from .gkt import GKTLifter, attention_weights, camera_attention, kernel_offsets
from .sca import SCALifter
from .augment import resize_crop

__all__ += ["GKTLifter", "SCALifter", "camera_attention", "attention_weights", "kernel_offsets", "resize_crop"]
from .relief import GroundRelief, relief_hits, render_relief_ground
from .views import paint_bev, place_occluders, render_views

__all__ += ["paint_bev", "render_views", "place_occluders", "GroundRelief", "relief_hits", "render_relief_ground"]
from .scene import Appearance, scene_poles

__all__ += ["Appearance", "scene_poles"]
from .export3d import GroundSurface, build_scene, export_glb, ground_heights

__all__ += ["GroundSurface", "ground_heights", "build_scene", "export_glb"]
from .lidar_sim import LidarConfig, build_lidar_scene, simulate_sweep

__all__ += ["LidarConfig", "build_lidar_scene", "simulate_sweep"]
