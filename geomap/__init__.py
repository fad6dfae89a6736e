"""geomap: online HD-map vectorization from the rasterization side (MapVR).

Subpackages: ``geomap.render`` (soft and hard rasterizers, the Canvas), ``geomap.bev``
(cameras <-> bird's-eye view), ``geomap.sim`` (the synthetic world and its sensors),
``geomap.metrics`` (AP_raster, AP_Chamfer), ``geomap.data`` (map elements from Argoverse 2,
nuScenes, synthetic maps), ``geomap.model`` (MapVR).
Subpackages and the names below are imported on first use: ``import geomap`` loads no torch.
"""
from ._lazy import lazy_exports

__version__ = "0.1.0"
__all__ = ["Canvas", "ClassTable", "DEFAULT_CLASSES", "__version__"]
__getattr__, __dir__ = lazy_exports(__name__, {".render.canvas": ("Canvas",),
                                               ".classes": ("ClassTable", "DEFAULT_CLASSES")})
