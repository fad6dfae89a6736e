"""The training engine on top of geomap.model: configs, inputs, training, prediction, viz.

>>> from geomap.engine import TrainConfig
>>> TrainConfig.from_dict({"recipe": {"name": "maptr"}}).recipe.name
'maptr'
"""
from .checkpoint import load_checkpoint, save_checkpoint
from .config import TrainConfig, load_config
from .inputs import InputBuilder, noisy_raster
from .predict import postprocess, predict_frames, write_predictions
from .train import NonFiniteError, Trainer, train

__all__ = [
    "TrainConfig",
    "load_config",
    "InputBuilder",
    "noisy_raster",
    "Trainer",
    "train",
    "NonFiniteError",
    "postprocess",
    "predict_frames",
    "write_predictions",
    "save_checkpoint",
    "load_checkpoint",
]
