"""Metrics of online map vectorization: AP_raster (MapVR) and AP_Chamfer (MapTR), exact and fast.

>>> from geomap.metrics import ap_raster, ap_chamfer, RasterConfig, ChamferConfig
>>> frames = [{"gt": [{"class": 0, "pts": [[0.0, -20.0], [0.0, 20.0]]}],
...            "dt": [{"class": 0, "pts": [[0.1, -20.0], [0.1, 20.0]], "score": 0.9}]}]
>>> ap_raster(frames)["line"]["AP,0.25:0.50,divider,100"], ap_chamfer(frames)["divider"]
(1.0, 1.0)
"""
from .chamfer import ChamferEvaluator, ap_chamfer, chamfer_scores, resample_polylines, voc_ap
from .config import ChamferConfig, RasterConfig, toolkit_thresholds
from .io import load_frames, load_maptr, save_frames, write_maptr
from .raster import RasterEvaluator, ap_raster, raster_summary
from .report import chamfer_table, raster_table

__all__ = [
    "ap_raster", "raster_summary", "RasterConfig", "RasterEvaluator",
    "ap_chamfer", "ChamferConfig", "ChamferEvaluator", "resample_polylines", "chamfer_scores", "voc_ap",
    "toolkit_thresholds", "load_frames", "save_frames", "load_maptr", "write_maptr", "raster_table",
    "chamfer_table",
]
