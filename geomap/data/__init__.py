"""Where map elements come from: Argoverse 2, nuScenes map expansion, the synthetic world.

Everything is a :class:`MapFrame` of :class:`MapElement` in the geomap ego BEV frame (x right,
y forward, metres), clipped to the canvas range; polygon classes (ped_crossing) are closed
rings, line classes open polylines. Real camera datasets (nuScenes keyframes, Argoverse 2
sensor logs) give :class:`CameraSample` s: images, calibration and the map frame. See ``docs/data.md``.
"""
from .._lazy import lazy_exports

_MODULES = {  # submodule -> its public names, imported on first use (frames and elements need no torch)
    ".av2": ("Av2Log", "Av2Map", "av2_frame", "av2_frames", "av2_virtual_frame", "load_av2_log", "load_av2_map",
             "virtual_poses"),
    ".dataset": ("MapDataset", "collate_maps", "frame_targets", "pad_targets"),
    ".elements": ("MapElement", "MapFrame"),
    ".io": ("read_frames", "write_frames"),
    ".plot": ("plot_frame",),
    ".geometry": ("area_boundaries", "city_to_bev", "clip_lines", "clip_polygons", "equivalent_permutations",
                  "extract_local_map", "is_closed", "num_permutations", "resample_polyline", "shifted_variants"),
    ".nuscenes": ("NuScenesMapData", "load_nuscenes_map", "nuscenes_frame", "nuscenes_frames"),
    ".synthetic": ("SyntheticWorld", "synthetic_frame"),
    ".samples": ("CameraSample", "preprocess_images"),
    ".nuscenes_samples": ("nuscenes_samples",),
    ".av2_sensor": ("Av2SensorSamples", "av2_sensor_samples"),
    ".lidar": ("LidarSweep", "NuScenesLidar", "av2_sweep_paths", "read_av2_sweep", "read_pcd_bin"),
}
__getattr__, __dir__ = lazy_exports(__name__, _MODULES)

__all__ = [
    "MapElement", "MapFrame", "read_frames", "write_frames", "plot_frame",
    "resample_polyline", "equivalent_permutations", "shifted_variants", "num_permutations", "is_closed",
    "city_to_bev", "clip_lines", "clip_polygons", "area_boundaries", "extract_local_map",
    "synthetic_frame", "SyntheticWorld",
    "load_av2_log", "load_av2_map", "av2_frames", "av2_frame", "av2_virtual_frame", "virtual_poses", "Av2Log", "Av2Map",
    "load_nuscenes_map", "nuscenes_frame", "nuscenes_frames", "NuScenesMapData",
    "MapDataset", "collate_maps", "frame_targets", "pad_targets",
    "CameraSample", "preprocess_images", "nuscenes_samples", "av2_sensor_samples", "Av2SensorSamples",
]
__all__ += ["NuScenesLidar", "LidarSweep", "read_pcd_bin", "read_av2_sweep", "av2_sweep_paths"]
