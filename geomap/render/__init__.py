"""Vectors -> rasters: soft (differentiable, SDF-based) and hard (OpenCV scanline) renderers.

>>> from geomap.render import Canvas
>>> Canvas().size
(256, 128)
"""
from .canvas import AP_RASTER_CANVAS, Canvas

__all__ = ["Canvas", "AP_RASTER_CANVAS"]
