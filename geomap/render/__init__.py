"""Vectors -> rasters: soft (differentiable, SDF-based) and hard (OpenCV scanline) renderers.

>>> import torch
>>> from geomap.render import Canvas, soft_polyline
>>> Canvas().size
(256, 128)
>>> soft_polyline(torch.tensor([[0.0, 0.5], [4.0, 0.5]]), (2, 4)).shape
torch.Size([2, 4])
"""
from .canvas import AP_RASTER_CANVAS, Canvas
from .soft import render_elements, soft_polygon, soft_polyline
from .hard import dilate_square, hard_polygon, hard_polyline, hard_render, hard_render_local

__all__ = ["Canvas", "AP_RASTER_CANVAS", "soft_polyline", "soft_polygon", "render_elements",
           "hard_polyline", "hard_polygon", "dilate_square", "hard_render", "hard_render_local"]
