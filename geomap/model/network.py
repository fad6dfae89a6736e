"""``MapVRNet``: the MapTR-style map vectorization network in plain PyTorch.

Two input paths, one decoder:

- ``input="bev"``: a BEV raster ``{"bev": (B, C, Hr, Wr)}`` (a noisy painted map, or the
  lifted BEV image of geomap.bev) -> conv stem -> BEV encoder.
- ``input="camera"``: ``{"images": (B, C, 3, h, w), "intrinsics": (B, C, 3, 3),
  "cam_to_ego": (B, C, 4, 4)}``, calibration per sample -> ResNet-18/34/50 + one-level FPN
  neck per camera -> camera -> BEV lifting (``cfg.lifting.kind``: ``ipm``
  :class:`geomap.bev.FeatureLifter`, parameter-free masked mean; ``gkt``
  :class:`geomap.bev.GKTLifter`; ``sca`` :class:`geomap.bev.SCALifter`) -> BEV encoder (with
  the coverage channel).
- ``input="lidar"``: ``{"points": (B, N, D), "num_points": (B,)}`` (x, y, z, intensity, ...
  in the ego frame, padded) -> pillar encoder (:mod:`geomap.model.pillars`) -> BEV encoder.
- ``input="fusion"``: the camera inputs and the points; the camera BEV (after its BEV
  encoder) and the LiDAR BEV are fused by a ``ConvFuser`` (concat, conv, norm, ReLU).

Then hierarchical queries and a deformable-attention decoder (:mod:`geomap.model.decoder`).
The output is ``{"logits": [(B, Q, num_classes)] * L, "points": [(B, Q, N, 2)] * L}``,
points normalized to ``[0, 1]`` over ``(x_range, y_range)``; the last entry is the final layer.

>>> net = MapVRNet(ModelConfig.tiny(num_queries=4, num_points=5))
>>> out = net({"bev": torch.rand(1, 3, 64, 32)})
>>> out["logits"][-1].shape, out["points"][-1].shape
(torch.Size([1, 4, 3]), torch.Size([1, 4, 5, 2]))
"""
from __future__ import annotations

import math
from typing import Mapping

import torch
from torch import nn
from torch.nn import functional as F

from .backbone import FPNNeck, ResNetBackbone, load_backbone_weights
from .bev_encoder import BEVEncoder, BEVRasterStem
from .config import ModelConfig
from .decoder import MapDecoder
from .dense import DepthHead, PVSegHead, num_depth_bins
from .pillars import ConvFuser, PillarEncoder

__all__ = ["MapVRNet", "blind_inputs", "BLIND_KEYS"]


def _check_tensor(x, name, ndim, desc, last=None):
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"inputs[{name!r}]: expected a torch.Tensor of shape {desc}, got {type(x).__name__}")
    if not x.dtype.is_floating_point:
        raise TypeError(f"inputs[{name!r}]: expected a float tensor of shape {desc}, got dtype {x.dtype}")
    if x.dim() != ndim or (last is not None and tuple(x.shape[-len(last):]) != last):
        raise ValueError(f"inputs[{name!r}]: expected shape {desc}, got shape {tuple(x.shape)}")
    if x.numel() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"inputs[{name!r}]: expected finite values, got NaN or inf")


def _camera_modules(cfg: ModelConfig) -> tuple[nn.Module, nn.Module, nn.Module]:
    """The image backbone (with its LOCAL weights, if any), the neck and the BEV lifter."""
    from geomap.bev import FeatureLifter, GKTLifter, SCALifter
    from geomap.render.canvas import Canvas

    bb, lift, D = cfg.backbone, cfg.lifting, cfg.embed_dims
    backbone = ResNetBackbone(bb.depth, cfg.image_channels, bb.widths, bb.blocks, bb.norm, bb.frozen_stages,
                              bb.norm_eval)
    if bb.weights:
        load_backbone_weights(backbone, bb.weights)
    neck = FPNNeck(backbone.out_channels, D, bb.neck_stride)
    if bb.neck_weights:
        load_backbone_weights(neck, bb.neck_weights, what="neck")
    canvas = Canvas(cfg.x_range, cfg.y_range, cfg.bev_size[0], cfg.bev_size[1])
    if lift.kind == "ipm":
        lifter = FeatureLifter(canvas, heights=lift.heights)
    elif lift.kind == "gkt":
        lifter = GKTLifter(canvas, D, D, lift.heights, lift.kernel, lift.num_heads, lift.ffn_dims, lift.dropout)
    else:
        lifter = SCALifter(canvas, D, D, lift.heights, lift.num_points, lift.num_heads, lift.ffn_dims, lift.dropout)
    return backbone, neck, lifter


BLIND_KEYS = ("bev", "images", "points", "ground_height")
"""The input tensors that :func:`blind_inputs` zeroes (the calibration and point counts are kept)."""


def blind_inputs(inputs: Mapping[str, torch.Tensor]) -> dict:
    """``inputs`` with the BEV raster, the images and the LiDAR points replaced by zeros.

    The input-blind control of ``ModelConfig.blind``: the same network, shapes and calibration,
    but nothing of the frame reaches it, so whatever it scores comes from the map prior alone.
    LiDAR points become zeros at the ego origin (still counted by ``num_points``).

    Args:
        inputs: the network's input dict (see :meth:`MapVRNet.forward`).

    Returns:
        A new dict; other keys (``intrinsics``, ``cam_to_ego``, ``num_points``) unchanged.

    Example:
        >>> x = {"bev": torch.ones(1, 3, 4, 4), "num_points": torch.tensor([2])}
        >>> out = blind_inputs(x)
        >>> float(out["bev"].abs().sum()), int(out["num_points"][0]), float(x["bev"].sum())
        (0.0, 2, 48.0)
    """
    return {k: (torch.zeros_like(v) if k in BLIND_KEYS and isinstance(v, torch.Tensor) else v)
            for k, v in inputs.items()}


class MapVRNet(nn.Module):
    """The network (see the module docstring for the data flow).

    Args:
        cfg: a :class:`ModelConfig`.

    Attributes:
        backbone: the image backbone (camera path) or ``None`` (BEV-raster path); the
            training engine gives it a reduced learning rate.

    Example:
        >>> net = MapVRNet(ModelConfig.tiny())
        >>> sum(p.numel() for p in net.parameters()) > 0
        True
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if not isinstance(cfg, ModelConfig):
            raise TypeError(f"cfg: expected a ModelConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        D = cfg.embed_dims
        self.backbone = None
        self.pixel_lifter = self.pixel_stem = None  # the pixels' own fixed lift (camera: lifting.pixel_grid)
        self.height_head = None  # the ground's height for that lift (lifting.pixel_surface='learned')
        if cfg.input in ("camera", "fusion"):
            self.backbone, self.neck, self.lifter = _camera_modules(cfg)
            self.register_buffer("image_mean", torch.tensor(cfg.image_mean).view(1, -1, 1, 1), persistent=False)
            self.register_buffer("image_std", torch.tensor(cfg.image_std).view(1, -1, 1, 1), persistent=False)
            if cfg.lifting.pixel_grid != (0, 0):
                from geomap.bev import FeatureLifter
                from geomap.render.canvas import Canvas

                self.pixel_lifter = FeatureLifter(Canvas(cfg.x_range, cfg.y_range, *cfg.lifting.pixel_grid))
                self.pixel_stem = BEVRasterStem(cfg.image_channels + 1, cfg.bev_stem_channels, cfg.bev_size)
                if cfg.lifting.pixel_surface == "learned":  # the ground's height from the lifted features
                    self.height_head = nn.Sequential(nn.Conv2d(D + 1, D, 3, padding=1), nn.ReLU(inplace=True),
                                                     nn.Conv2d(D, 1, 3, padding=1))
                    nn.init.zeros_(self.height_head[-1].weight)  # the flat ground at initialization
                    nn.init.zeros_(self.height_head[-1].bias)
            extra = 0 if self.pixel_stem is None else cfg.bev_stem_channels
            self.bev_encoder = BEVEncoder(D + 1 + extra, D, cfg.bev_encoder_blocks)
        elif cfg.input == "bev":
            self.stem = BEVRasterStem(cfg.bev_in_channels, cfg.bev_stem_channels, cfg.bev_size)
            self.bev_encoder = BEVEncoder(cfg.bev_stem_channels, D, cfg.bev_encoder_blocks)
        self.lidar_encoder = self.fuser = None  # LiDAR branch (input "lidar" or "fusion")
        if cfg.input in ("lidar", "fusion"):
            self.lidar_encoder = PillarEncoder(cfg.x_range, cfg.y_range, cfg.pc_z_range, cfg.pillar_size,
                                               pillar_channels=cfg.pillar_channels, out_channels=cfg.lidar_channels,
                                               bev_size=cfg.bev_size, time_lag=cfg.pillar_time_lag,
                                               features=cfg.pillar_features)
            if cfg.input == "lidar":
                self.bev_encoder = BEVEncoder(cfg.lidar_channels, D, cfg.bev_encoder_blocks)
            else:
                self.fuser = ConvFuser((D, cfg.lidar_channels), D)
        self.decoder = MapDecoder(D, cfg.num_queries, cfg.num_points, cfg.num_classes, cfg.num_decoder_layers,
                                  cfg.num_heads, cfg.num_sampling_points, cfg.ffn_dims, cfg.dropout, cfg.self_attn,
                                  reg_init=cfg.reg_init, num_one2many=cfg.one2many.extra_queries)
        self.seg_head = None  # MapTRv2's auxiliary BEV segmentation (training only)
        if cfg.aux_seg:
            self.seg_head = nn.Sequential(nn.Conv2d(D, D, 3, padding=1), nn.ReLU(inplace=True),
                                          nn.Conv2d(D, cfg.num_classes, 1))
            nn.init.constant_(self.seg_head[-1].bias, -math.log((1 - 0.01) / 0.01))
        # MapTRv2's dense supervision of the camera branch (training only): PV segmentation, depth
        self.pv_head = PVSegHead(D, cfg.num_classes) if cfg.aux_pv else None
        self.depth_head = DepthHead(D, num_depth_bins(cfg.depth_bins)) if cfg.aux_depth else None

    # -- parameter groups -----------------------------------------------------------------
    def backbone_parameters(self) -> list[nn.Parameter]:
        """Parameters of the image backbone (empty in the BEV-raster path)."""
        return [] if self.backbone is None else list(self.backbone.parameters())

    def head_parameters(self) -> list[nn.Parameter]:
        """All parameters that are not in :meth:`backbone_parameters`."""
        ids = {id(p) for p in self.backbone_parameters()}
        return [p for p in self.parameters() if id(p) not in ids]

    # -- forward ------------------------------------------------------------------------
    def bev_features(self, inputs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The BEV feature map ``(B, D, Hb, Wb)`` the decoder attends to (inputs validated; with
        ``cfg.blind`` the input tensors are zeroed first, see :func:`blind_inputs`)."""
        return self._features(inputs)[0]

    def _normalized(self, images: torch.Tensor) -> torch.Tensor:
        """Camera images ``(B, C, 3, h, w)`` in ``[0, 1]`` less ``image_mean``, over ``image_std``."""
        return (images - self.image_mean.to(images.dtype)[None]) / self.image_std.to(images.dtype)[None]

    def _encoded(self, x: torch.Tensor) -> torch.Tensor:
        """Backbone + neck of normalized images ``(B, C, 3, h, w)``: ``(B, C, D, h', w')``."""
        B, C = x.shape[:2]
        feats = self.neck(self.backbone(x.flatten(0, 1)))
        return feats.view(B, C, *feats.shape[1:])

    def _pixels_lifted(self, x: torch.Tensor, intrinsics: torch.Tensor, cam_to_ego: torch.Tensor,
                       ground_height: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`pixel_bev` of already normalized images."""
        if self.pixel_lifter is None:
            raise ValueError("pixel_bev: model.lifting.pixel_grid is (0, 0) (off)")
        surface = None
        if self.cfg.lifting.pixel_surface == "learned":
            if ground_height is None:
                raise ValueError("pixel_bev: model.lifting.pixel_surface='learned' needs the predicted heights "
                                 "(B, Hb, Wb) (the network's outputs['ground_height'])")
            surface = F.interpolate(ground_height.to(x.dtype)[:, None], size=self.cfg.lifting.pixel_grid,
                                    mode="bilinear", align_corners=False)[:, 0]
        elif self.cfg.lifting.pixel_surface in ("truth", "lidar"):
            if ground_height is None:
                raise ValueError(f"inputs: model.lifting.pixel_surface={self.cfg.lifting.pixel_surface!r} lifts the pixels onto the input "
                                 "'ground_height' (B, Hg, Wg), which is missing (InputBuilder(ground_height=True))")
            _check_tensor(ground_height, "ground_height", 3, f"({x.shape[0]}, Hg, Wg)")
            if ground_height.shape[0] != x.shape[0]:
                raise ValueError(f"inputs['ground_height']: expected shape ({x.shape[0]}, Hg, Wg), "
                                 f"got shape {tuple(ground_height.shape)}")
            surface = ground_height.to(x.dtype)
            if tuple(surface.shape[1:]) != tuple(self.cfg.lifting.pixel_grid):  # resampled over the same range
                surface = F.interpolate(surface[:, None], size=self.cfg.lifting.pixel_grid, mode="bilinear",
                                        align_corners=False)[:, 0]
        pix, cov = self.pixel_lifter(x, intrinsics.to(x.dtype), cam_to_ego.to(x.dtype), tuple(x.shape[-2:]),
                                     surface=surface)
        if self.cfg.lifting.pixel_contrast:
            from .contrast import local_contrast

            pix = local_contrast(pix, cov.to(pix.dtype), sigma=self.cfg.lifting.pixel_contrast)
        return torch.cat([pix, cov.to(pix.dtype)], 1)

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """The neck's features ``(B, C, D, h', w')`` of camera images ``(B, C, 3, h, w)`` in
        ``[0, 1]`` (normalized here; stride ``cfg.backbone.neck_stride``)."""
        return self._encoded(self._normalized(images))

    def pixel_bev(self, images: torch.Tensor, intrinsics: torch.Tensor, cam_to_ego: torch.Tensor,
                  ground_height: torch.Tensor | None = None) -> torch.Tensor:
        """The normalized images ``(B, C, 3, h, w)`` lifted onto the ground at
        ``lifting.pixel_grid``: ``(B, 3 + 1, Hp, Wp)``, the pixels' mean over the cameras that see
        each cell plus that coverage (0 / 1). Only with ``lifting.pixel_grid`` set. The ground is
        the plane ``z = 0``, or with ``lifting.pixel_surface='truth'`` / ``'lidar'`` the heights
        ``ground_height`` ``(B, Hg, Wg)`` (bilinearly resampled to the grid). With
        ``lifting.pixel_contrast`` the pixels are contrast-normalized (:func:`~geomap.model.contrast.local_contrast`)."""
        return self._pixels_lifted(self._normalized(images), intrinsics, cam_to_ego, ground_height)

    def dense_outputs(self, feats: torch.Tensor) -> dict:
        """The dense camera heads' outputs of image features ``(B, C, D, h', w')``:
        ``"pv_seg"`` ``(B, C, num_classes, h', w')`` with ``cfg.aux_pv``, ``"depth_logits"``
        ``(B, C, bins, h', w')`` with ``cfg.aux_depth`` (empty without them)."""
        out, flat = {}, feats.flatten(0, 1)
        for key, head in (("pv_seg", self.pv_head), ("depth_logits", self.depth_head)):
            if head is not None:
                y = head(flat)
                out[key] = y.view(*feats.shape[:2], *y.shape[1:])
        return out

    def _features(self, inputs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """``(bev_features, dense_outputs)``: see :meth:`bev_features`, :meth:`dense_outputs`."""
        if not isinstance(inputs, Mapping):
            raise TypeError(f"inputs: expected a dict of tensors, got {type(inputs).__name__}")
        cfg = self.cfg
        if cfg.blind:
            inputs = blind_inputs(inputs)
        if cfg.input == "lidar":
            return self.bev_encoder(self.lidar_bev(inputs)), {}
        if cfg.input == "bev":
            if "bev" not in inputs:
                raise ValueError(f"inputs: the BEV-raster model expects key 'bev' (B, {cfg.bev_in_channels}, Hr, Wr), "
                                 f"got keys {sorted(inputs)}")
            x = inputs["bev"]
            _check_tensor(x, "bev", 4, f"(B, {cfg.bev_in_channels}, Hr, Wr)")
            if x.shape[1] != cfg.bev_in_channels:
                raise ValueError(f"inputs['bev']: expected shape (B, {cfg.bev_in_channels}, Hr, Wr), "
                                 f"got shape {tuple(x.shape)}")
            return self.bev_encoder(self.stem(x)), {}
        missing = [k for k in ("images", "intrinsics", "cam_to_ego") if k not in inputs]
        if missing:
            raise ValueError(f"inputs: the camera model expects keys 'images', 'intrinsics', 'cam_to_ego', "
                             f"missing {missing}")
        images, K, T = inputs["images"], inputs["intrinsics"], inputs["cam_to_ego"]
        _check_tensor(images, "images", 5, f"(B, C, {cfg.image_channels}, h, w)")
        if images.shape[2] != cfg.image_channels:
            raise ValueError(f"inputs['images']: expected shape (B, C, {cfg.image_channels}, h, w), "
                             f"got shape {tuple(images.shape)}")
        B, C, _, h, w = images.shape
        _check_tensor(K, "intrinsics", 4, f"({B}, {C}, 3, 3)", (3, 3))
        _check_tensor(T, "cam_to_ego", 4, f"({B}, {C}, 4, 4)", (4, 4))
        if tuple(K.shape[:2]) != (B, C) or tuple(T.shape[:2]) != (B, C):
            raise ValueError(f"inputs: intrinsics {tuple(K.shape)} and cam_to_ego {tuple(T.shape)} must have "
                             f"(B, C) = {(B, C)} as images {tuple(images.shape)}")
        x = self._normalized(images)  # once, for the features and the pixels' own lift
        feats = self._encoded(x)
        bev, coverage = self.lifter(feats, K.to(feats.dtype), T.to(feats.dtype), (h, w))
        parts = [bev, coverage.to(bev.dtype)]
        dense = self.dense_outputs(feats)
        if self.pixel_stem is not None:  # the pixels' own fixed lift, read by a BEV-raster stem
            ground = inputs.get("ground_height")
            if self.height_head is not None:  # lifted onto the ground the network predicts
                ground = dense["ground_height"] = self.height_head(torch.cat(parts, 1))[:, 0]
            parts.append(self.pixel_stem(self._pixels_lifted(x, K, T, ground)).to(bev.dtype))
        bev = self.bev_encoder(torch.cat(parts, 1))
        bev = bev if self.fuser is None else self.fuser(bev, self.lidar_bev(inputs).to(bev.dtype))
        return bev, dense

    def lidar_bev(self, inputs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The LiDAR BEV map ``(B, lidar_channels, Hb, Wb)`` of ``inputs["points"]`` (B, N, D)
        and ``inputs["num_points"]`` (B,) (inputs validated)."""
        missing = [k for k in ("points", "num_points") if k not in inputs]
        if missing:
            raise ValueError(f"inputs: the {self.cfg.input} model expects keys 'points' (B, N, D) and "
                             f"'num_points' (B,), missing {missing}")
        _check_tensor(inputs["points"], "points", 3, "(B, N, D)")
        return self.lidar_encoder(inputs["points"], inputs["num_points"])

    def forward(self, inputs: Mapping[str, torch.Tensor]) -> dict[str, list[torch.Tensor]]:
        """Run the network.

        Args:
            inputs: ``{"bev": (B, C, Hr, Wr)}`` or ``{"images": (B, C, 3, h, w),
                "intrinsics": (B, C, 3, 3), "cam_to_ego": (B, C, 4, 4)}`` (images in [0, 1]),
                or ``{"points": (B, N, D), "num_points": (B,)}``, or both (fusion).

        Returns:
            ``{"logits": [(B, Q, num_classes)] * L, "points": [(B, Q, N, 2)] * L}`` (the one-to-one
            queries), plus ``"bev_seg"`` ``(B, num_classes, Hb, Wb)`` logits with ``cfg.aux_seg``, plus
            ``"pv_seg"`` ``(B, C, num_classes, h', w')`` with ``cfg.aux_pv`` and ``"depth_logits"``
            ``(B, C, bins, h', w')`` with ``cfg.aux_depth`` (:meth:`dense_outputs`), plus
            ``"ground_height"`` ``(B, Hb, Wb)`` (m) with ``lifting.pixel_surface='learned'``, plus
            in training with ``cfg.one2many.enabled`` ``"one2many": {"logits": [(B, Q2, num_classes)] * L,
            "points": [(B, Q2, N, 2)] * L}``, the one-to-many group (never at inference).
        """
        bev, dense = self._features(inputs)
        logits, points = self.decoder(bev)
        Q = self.cfg.num_queries
        out = {"logits": [x[:, :Q] for x in logits], "points": [x[:, :Q] for x in points]}
        if logits[-1].shape[1] > Q:  # MapTRv2's one-to-many group (training only)
            out["one2many"] = {"logits": [x[:, Q:] for x in logits], "points": [x[:, Q:] for x in points]}
        if self.seg_head is not None:
            out["bev_seg"] = self.seg_head(bev)
        out.update(dense)  # pv_seg, depth_logits (cfg.aux_pv, cfg.aux_depth), ground_height (learned surface)
        return out
