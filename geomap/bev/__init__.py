"""geomap.bev: cameras <-> bird's-eye view.

Camera rigs on kornia ``PinholeCamera`` (:class:`CameraRig`, nuScenes layout and Argoverse 2
calibration), ground-plane homographies (:func:`ground_homographies`), inverse perspective
mapping (:func:`lift_to_bev`, :func:`render_ground`), pixel rays and their ground hits, the
model's differentiable :class:`FeatureLifter` (parameter-free IPM) and the learned lifters
:class:`GKTLifter` (geometry-guided kernel attention) and :class:`SCALifter` (BEVFormer-style
deformable), the road's height measured from a LiDAR sweep (:func:`ground_from_points`), a sweep's depth
image per camera (:func:`points_depth`),
camera-consistent image augmentation (:func:`resize_crop`) and the 3D export of a
frame's map (:func:`export_glb`).

The synthetic world the cameras and the LiDAR see is :mod:`geomap.sim`; its former names here
(``geomap.bev.render_views``, ``geomap.bev.Appearance``, ``geomap.bev.lidar_sim``, ...) still
resolve to the same objects, with a DeprecationWarning (:mod:`geomap.bev._moved`).
"""
from . import _moved
from .augment import resize_crop, resize_crop_nearest
from .export3d import GroundSurface, build_scene, export_glb, ground_heights
from .gkt import GKTLifter, attention_weights, camera_attention, kernel_offsets
from .homography import canvas_to_metres, ground_homographies, ground_points
from .lidar_ground import cell_lows, ground_from_points
from .point_depth import points_depth
from .lift import FeatureLifter, ground_hits, ground_visibility, lift_to_bev, pixel_rays, render_ground
from .rig import AV2_EGO_HEIGHT, AV2_RING_CAMERAS, NUSCENES_CAMERAS, CameraRig, av2_to_geomap, geomap_to_av2
from .sca import SCALifter

__all__ = [
    "CameraRig", "NUSCENES_CAMERAS", "AV2_RING_CAMERAS", "AV2_EGO_HEIGHT", "av2_to_geomap", "geomap_to_av2",
    "ground_homographies", "canvas_to_metres", "ground_points",
    "lift_to_bev", "render_ground", "ground_visibility", "ground_hits", "pixel_rays", "FeatureLifter",
    "GKTLifter", "SCALifter", "camera_attention", "attention_weights", "kernel_offsets", "resize_crop", "resize_crop_nearest",
    "GroundSurface", "ground_heights", "build_scene", "export_glb", "ground_from_points", "cell_lows", "points_depth",
]

_moved.install()


def __getattr__(name: str):
    """The simulator's former names here (moved to :mod:`geomap.sim`), with a DeprecationWarning."""
    return _moved.moved_attribute(name)
