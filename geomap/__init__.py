"""geomap: online HD-map vectorization from the rasterization side (MapVR).

Subpackages: ``geomap.render`` (soft and hard rasterizers, the Canvas), ``geomap.bev``
(cameras <-> bird's-eye view), ``geomap.metrics`` (AP_raster, AP_Chamfer), ``geomap.data``
(map elements from Argoverse 2, nuScenes, a synthetic world), ``geomap.model`` (MapVR).
"""
from .classes import DEFAULT_CLASSES, ClassTable
from .render.canvas import Canvas

__version__ = "0.1.0"
__all__ = ["Canvas", "ClassTable", "DEFAULT_CLASSES", "__version__"]
