"""geomap.model: the MapTR-style network, the Hungarian matcher and the MapVR losses.

>>> from geomap.model import ModelConfig, MapVRNet, get_recipe, SetCriterion
>>> net = MapVRNet(ModelConfig.tiny(num_queries=5, num_points=4))
>>> out = net({"bev": torch.rand(1, 3, 64, 32)})
>>> len(out["points"]), tuple(out["points"][-1].shape)
(2, (1, 5, 4, 2))
"""
import torch  # noqa: F401  (doctest namespace)

from .config import ModelConfig, One2ManyConfig
from .losses import (SetCriterion, dice_loss, gt_direction_loss, repeat_targets, self_direction_loss,
                     self_half_direction_loss, sigmoid_focal_loss)
from .matcher import HungarianMatcher, dice_cost, focal_cost, points_cost
from .network import MapVRNet
from .recipes import RECIPES, Recipe, get_recipe

__all__ = [
    "ModelConfig", "One2ManyConfig", "repeat_targets", "MapVRNet", "HungarianMatcher", "SetCriterion", "Recipe", "RECIPES", "get_recipe",
    "sigmoid_focal_loss", "dice_loss", "self_direction_loss", "self_half_direction_loss", "gt_direction_loss",
    "focal_cost", "points_cost", "dice_cost",
]
from .pillars import ConvFuser, PillarEncoder, pad_points

__all__ += ["PillarEncoder", "ConvFuser", "pad_points"]
