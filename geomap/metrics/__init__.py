"""Metrics of online map vectorization: AP_raster (MapVR) and AP_Chamfer (MapTR), exact and fast.

>>> from geomap.metrics import ap_raster, ap_chamfer, RasterConfig, ChamferConfig
>>> frames = [{"gt": [{"class": 0, "pts": [[0.0, -20.0], [0.0, 20.0]]}],
...            "dt": [{"class": 0, "pts": [[0.1, -20.0], [0.1, 20.0]], "score": 0.9}]}]
>>> ap_raster(frames)["line"]["AP,0.25:0.50,divider,100"], ap_chamfer(frames)["divider"]
(1.0, 1.0)
"""
from .._lazy import lazy_exports

_MODULES = {  # submodule -> its public names, imported on first use (AP_raster needs no shapely)
    ".raster": ("ap_raster", "raster_summary", "RasterEvaluator"),
    ".chamfer": ("ap_chamfer", "ChamferEvaluator", "resample_polylines", "chamfer_scores", "voc_ap"),
    ".config": ("RasterConfig", "ChamferConfig", "toolkit_thresholds"),
    ".io": ("load_frames", "save_frames", "load_maptr", "write_maptr"),
    ".report": ("raster_table", "chamfer_table"),
    ".quality": ("polyline_quality", "format_quality", "jaggedness", "spacing_cv", "turning_angles"),
}
__all__ = [n for names in _MODULES.values() for n in names]
__getattr__, __dir__ = lazy_exports(__name__, _MODULES)
