"""Vectors -> rasters: soft (differentiable, SDF-based) and hard (OpenCV scanline) renderers.

>>> import torch
>>> from geomap.render import Canvas, soft_polyline
>>> Canvas().size
(256, 128)
>>> soft_polyline(torch.tensor([[0.0, 0.5], [4.0, 0.5]]), (2, 4)).shape
torch.Size([2, 4])
"""
from .._lazy import lazy_exports

_MODULES = {  # submodule -> its public names, imported on first use (the Canvas needs no torch)
    ".canvas": ("Canvas", "AP_RASTER_CANVAS"),
    ".soft": ("soft_polyline", "soft_polygon", "render_elements"),
    ".hard": ("hard_polyline", "hard_polygon", "dilate_square", "hard_render", "hard_render_local"),
}
__all__ = [n for names in _MODULES.values() for n in names]
__getattr__, __dir__ = lazy_exports(__name__, _MODULES)
