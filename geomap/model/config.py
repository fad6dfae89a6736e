"""``ModelConfig``: every size of the MapTR-style network in one serializable dataclass.

Two presets: :meth:`ModelConfig.tiny` (a CPU-sized model for tests and quick runs) and
:meth:`ModelConfig.maptr_tiny` (the MapTR-tiny setting: 256-d, 6 decoder layers, BEV 200 x 100,
50 x 20 queries). Any field can be overridden (``ModelConfig.tiny(embed_dims=32)``) and the
whole config round-trips through plain dicts (YAML / JSON / checkpoints).

>>> cfg = ModelConfig.tiny()
>>> cfg.input, cfg.num_queries, cfg.num_points
('bev', 50, 20)
>>> ModelConfig.from_dict(cfg.to_dict()) == cfg
True
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from .camera_config import BackboneConfig, LiftingConfig, _choice, _DictMixin
from .pillars import PILLAR_FEATURES

__all__ = ["ModelConfig", "BackboneConfig", "LiftingConfig", "One2ManyConfig"]

_INPUTS = ("bev", "camera", "lidar", "fusion")
_SELF_ATTN = ("full", "decoupled")


@dataclass(frozen=True)
class One2ManyConfig(_DictMixin):
    """MapTRv2's auxiliary one-to-many matching (training only).

    An extra group of ``queries`` instance queries runs through the decoder beside the
    one-to-one group, the two groups masked from each other in every self-attention; it is
    Hungarian-matched against the ground truth repeated ``k`` times and trained with the
    recipe's terms times ``weight``. At inference it is dropped: the network returns the
    one-to-one group only, and that group's outputs do not depend on the extra group.

    Args:
        enabled: build and train the extra group.
        k: repeats of the ground truth the extra group is matched to (MapTRv2: 6).
        queries: instance queries of the extra group (MapTRv2: 300, i.e. ``k`` times its
            50 one-to-one queries).
        weight: multiplier of the extra group's loss (MapTRv2's ``lambda_one2many``: 1).
        render: for a rendering recipe (``mapvr``), keep the rendered dice loss and the dice
            matching cost on the extra group too; ``False`` (default) trains it with the
            recipe's focal, L1 and direction terms only (the rendering work grows with ``k``).

    Example:
        >>> One2ManyConfig(enabled=True, k=2, queries=100).queries
        100
    """

    enabled: bool = False
    k: int = 2
    queries: int = 100
    weight: float = 1.0
    render: bool = False

    def __post_init__(self):
        for name in ("enabled", "render"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"one2many.{name}: expected a bool, got {getattr(self, name)!r}")
        for name in ("k", "queries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"one2many.{name}: expected a positive integer, got {v!r}")
        w = self.weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w >= 0 or w == float("inf"):
            raise ValueError(f"one2many.weight: expected a finite number >= 0, got {w!r}")
        object.__setattr__(self, "weight", float(w))

    @property
    def extra_queries(self) -> int:
        """The extra group's size when enabled, else 0."""
        return self.queries if self.enabled else 0


def _pair(value, name, kind=int):
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a pair, got {value!r}") from None
    try:
        return kind(a), kind(b)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a pair of {kind.__name__}, got {value!r}") from None


@dataclass(frozen=True)
class ModelConfig(_DictMixin):
    """Sizes and options of :class:`~geomap.model.MapVRNet`.

    Args:
        input: ``"bev"`` (a ``(B, bev_in_channels, Hr, Wr)`` BEV raster, e.g. a noisy painted
            map or a lifted BEV image), ``"camera"`` (multi-view images, an image backbone and
            a camera -> BEV lifting, see ``backbone`` and ``lifting``), ``"lidar"`` (a padded
            point batch ``{"points": (B, N, D), "num_points": (B,)}`` through the pillar
            encoder of :mod:`geomap.model.pillars`) or ``"fusion"`` (camera and LiDAR BEV fused
            by a ``ConvFuser``).
        x_range: lateral range in metres of the BEV grid (ego frame, x right).
        y_range: longitudinal range in metres (y forward).
        bev_size: ``(Hb, Wb)`` BEV feature grid (rows along y, columns along x).
        bev_in_channels: channels of the BEV-raster input.
        embed_dims: transformer width ``D`` (also the BEV feature width).
        num_queries: instance queries ``Q``.
        num_points: point queries per instance ``N``.
        num_classes: classification outputs (sigmoid, no background class).
        num_decoder_layers: ``L``.
        num_heads: attention heads (must divide ``embed_dims``).
        num_sampling_points: deformable-attention sampling points per head.
        ffn_dims: hidden width of the decoder feed-forward blocks.
        dropout: dropout in the decoder.
        reg_init: last layer of each point-regression branch: ``"zero"`` (every layer starts
            at its reference points) or ``"default"`` (PyTorch's ``Linear`` initialisation, as
            MapTR, whose zero-initialisation line is commented out).
        aux_seg: add MapTRv2's auxiliary BEV segmentation head (a 3 x 3 conv, ReLU and a 1 x 1
            conv to ``num_classes`` logits on the BEV features); the network then also returns
            ``"bev_seg"`` ``(B, num_classes, Hb, Wb)``, supervised when the recipe's
            ``seg_weight`` > 0. Not used at inference.
        aux_pv: add MapTRv2's perspective-view segmentation head on the neck features of each
            camera (:class:`geomap.model.dense.PVSegHead`: 3 x 3 conv, ReLU, 1 x 1 conv to
            ``num_classes`` logits, bias prior 0.01); the network then also returns ``"pv_seg"``
            ``(B, C, num_classes, h', w')`` (stride ``backbone.neck_stride``), supervised when the
            recipe's ``pv_seg_weight`` > 0. Camera and fusion inputs only; not used at inference.
        aux_depth: add a depth head on the neck features (:class:`geomap.model.dense.DepthHead`,
            the same layout, ``depth_bins`` logits); the network then also returns
            ``"depth_logits"`` ``(B, C, D, h', w')``, supervised when the recipe's
            ``depth_weight`` > 0. Camera and fusion inputs only.
        depth_bins: ``(min, max, step)`` metres of the depth bins (``D = round((max - min) /
            step)``; bin ``j`` holds ``[min + j step, min + (j + 1) step)``). Default MapTRv2's
            nuScenes ``grid_config["depth"]`` ``[1.0, 35.0, 0.5]`` (68 bins): its BEV range is
            this one (x +-15 m, y +-30 m).
        self_attn: ``"full"`` (MapTR: one attention over all ``Q * N`` point queries) or
            ``"decoupled"`` (MapTRv2's decoupled self-attention: across instances per point
            index, then within each instance: ``O(Q^2 N + N^2 Q)`` instead of ``O(Q^2 N^2)``).
        one2many: :class:`One2ManyConfig` (a dict is accepted): MapTRv2's auxiliary
            one-to-many query group; off by default.
        blind: the input-blind control: every input tensor the network reads (the BEV raster,
            the camera images, the LiDAR points' features) is replaced by zeros before the first
            layer, so that the model can only learn the map prior; what it then scores is the
            floor a model must beat to show that it reads its input (the camera ladder's floor).
        bev_encoder_blocks: residual conv blocks at ``bev_size``.
        bev_stem_channels: width of the BEV-raster stem.
        image_channels: channels of camera images.
        image_mean, image_std: per-channel normalization of camera images in ``[0, 1]``.
        backbone: :class:`~geomap.model.camera_config.BackboneConfig` (camera path; a dict
            is accepted): ResNet depth, widths, norm, LOCAL ``weights``, frozen stages, neck.
        lifting: :class:`~geomap.model.camera_config.LiftingConfig` (camera path; a dict is
            accepted): ``ipm`` | ``gkt`` | ``sca`` and their sizes.
        num_cameras: expected number of cameras (informative; any count works).
        pc_z_range: height range (metres, ego frame) of the LiDAR points kept (x and y
            follow ``x_range`` / ``y_range``).
        pillar_size: ``(size_x, size_y)`` metres of a LiDAR pillar (must divide the range).
        pillar_channels: width of the pillar feature net.
        lidar_channels: width of the LiDAR BEV map given to the fuser (or the BEV encoder).
        pillar_time_lag: the pillar feature net reads each point's time lag (column 4 of the
            points, seconds to the key frame; 0 for points with 4 columns), as MapTR's fusion
            setting feeds mmdet3d's multi-sweep points.
        pillar_features: ``"metres"`` (PointPillars' decorated points, positions and offsets
            in metres) or ``"unit"`` (positions scaled to ``[-1, 1]`` over the range, offsets in
            pillar widths; see :class:`geomap.model.pillars.PillarEncoder`).
    """

    input: str = "bev"
    x_range: tuple[float, float] = (-15.0, 15.0)
    y_range: tuple[float, float] = (-30.0, 30.0)
    bev_size: tuple[int, int] = (50, 25)
    bev_in_channels: int = 3
    embed_dims: int = 64
    num_queries: int = 50
    num_points: int = 20
    num_classes: int = 3
    num_decoder_layers: int = 2
    num_heads: int = 4
    num_sampling_points: int = 4
    ffn_dims: int = 128
    dropout: float = 0.0
    reg_init: Literal["zero", "default"] = "zero"
    aux_seg: bool = False
    aux_pv: bool = False
    aux_depth: bool = False
    depth_bins: tuple[float, float, float] = (1.0, 35.0, 0.5)
    self_attn: str = "decoupled"
    bev_encoder_blocks: int = 2
    bev_stem_channels: int = 32
    image_channels: int = 3
    image_mean: tuple[float, ...] = (0.485, 0.456, 0.406)
    image_std: tuple[float, ...] = (0.229, 0.224, 0.225)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    lifting: LiftingConfig = field(default_factory=LiftingConfig)
    one2many: One2ManyConfig = field(default_factory=One2ManyConfig)
    blind: bool = False
    num_cameras: int = 6
    # LiDAR branch (input "lidar" or "fusion")
    pc_z_range: tuple[float, float] = (-5.0, 3.0)
    pillar_size: tuple[float, float] = (0.3, 0.3)
    pillar_channels: int = 32
    lidar_channels: int = 64
    pillar_time_lag: bool = True
    pillar_features: str = "metres"

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        _choice(self.input, "input", _INPUTS)
        _choice(self.self_attn, "self_attn", _SELF_ATTN)
        set_("backbone", BackboneConfig.from_dict(self.backbone))
        set_("lifting", LiftingConfig.from_dict(self.lifting))
        set_("one2many", One2ManyConfig.from_dict(self.one2many))
        for name in ("x_range", "y_range", "pc_z_range"):
            lo, hi = _pair(getattr(self, name), name, float)
            if not hi > lo:
                raise ValueError(f"{name}: expected (min, max) with min < max, got {(lo, hi)}")
            set_(name, (lo, hi))
        set_("bev_size", _pair(self.bev_size, "bev_size"))
        set_("image_mean", tuple(float(x) for x in self.image_mean))
        set_("image_std", tuple(float(x) for x in self.image_std))
        if len(self.image_mean) != self.image_channels or len(self.image_std) != self.image_channels:
            raise ValueError(f"image_mean/image_std: expected {self.image_channels} values each, got "
                             f"{len(self.image_mean)} and {len(self.image_std)}")
        if min(self.image_std) <= 0:
            raise ValueError(f"image_std: expected positive values, got {self.image_std}")
        positive = ("bev_in_channels", "embed_dims", "num_queries", "num_points", "num_classes",
                    "num_decoder_layers", "num_heads", "num_sampling_points", "ffn_dims",
                    "bev_stem_channels", "image_channels", "num_cameras", "pillar_channels", "lidar_channels")
        for name in positive:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if min(self.bev_size) < 1:
            raise ValueError(f"bev_size: expected positive (Hb, Wb), got {self.bev_size}")
        if self.num_points < 2:
            raise ValueError(f"num_points: expected >= 2 points per element, got {self.num_points}")
        if self.bev_encoder_blocks < 0:
            raise ValueError(f"bev_encoder_blocks: expected >= 0, got {self.bev_encoder_blocks}")
        if self.embed_dims % self.num_heads:
            raise ValueError(f"embed_dims: expected a multiple of num_heads={self.num_heads}, "
                             f"got {self.embed_dims}")
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"dropout: expected a value in [0, 1), got {self.dropout!r}")
        if self.lifting.kind != "ipm" and (self.embed_dims % self.lifting.num_heads or self.embed_dims % 2):
            raise ValueError(f"embed_dims: expected an even multiple of lifting.num_heads={self.lifting.num_heads}, "
                             f"got {self.embed_dims}")
        for name in ("aux_seg", "aux_pv", "aux_depth", "blind"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name}: expected a bool, got {getattr(self, name)!r}")
        self._check_dense()
        if self.reg_init not in ("zero", "default"):
            raise ValueError(f"reg_init: expected 'zero' or 'default', got {self.reg_init!r}")
        set_("pillar_size", _pair(self.pillar_size, "pillar_size", float))
        if min(self.pillar_size) <= 0:
            raise ValueError(f"pillar_size: expected positive sizes, got {self.pillar_size}")
        if not isinstance(self.pillar_time_lag, bool):
            raise TypeError(f"pillar_time_lag: expected a bool, got {self.pillar_time_lag!r}")
        _choice(self.pillar_features, "pillar_features", PILLAR_FEATURES)

    def _check_dense(self) -> None:
        """``depth_bins`` and the dense camera heads' input (camera or fusion)."""
        try:
            lo, hi, step = (float(v) for v in self.depth_bins)
        except (TypeError, ValueError):
            raise ValueError(f"depth_bins: expected (min, max, step) metres, got {self.depth_bins!r}") from None
        if not (0 <= lo < hi and step > 0 and round((hi - lo) / step) >= 1):
            raise ValueError(f"depth_bins: expected (min, max, step) with 0 <= min < max, step > 0 and at least "
                             f"one bin, got {(lo, hi, step)}")
        object.__setattr__(self, "depth_bins", (lo, hi, step))
        for name in ("aux_pv", "aux_depth"):
            if getattr(self, name) and self.input not in ("camera", "fusion"):
                raise ValueError(f"{name}: the dense camera heads read image features, so need input 'camera' or "
                                 f"'fusion', got input {self.input!r}")

    # -- presets --------------------------------------------------------------------------
    @classmethod
    def tiny(cls, **overrides) -> "ModelConfig":
        """A CPU-sized model (about 0.3 M parameters in the BEV path): 64-d, 2 layers, BEV 50 x 25.

        Example:
            >>> ModelConfig.tiny(input="camera").input
            'camera'
        """
        return cls(**overrides)

    @classmethod
    def maptr_tiny(cls, **overrides) -> "ModelConfig":
        """MapTR-tiny's sizes: 256-d, 8 heads, 6 layers, FFN 512, BEV 200 x 100, full
        self-attention over 50 x 20 point queries; ResNet-50 (frozen stem and stage 1, frozen
        BatchNorm statistics) with the one-level FPN at stride 32; GKT lifting (3 x 5 kernel,
        4 heads, 4 pillar heights over MapTR's 4 m z range, from the road up); as the public
        configs: no decoder dropout, MapTR's (default) regression-branch initialisation.

        Example:
            >>> c = ModelConfig.maptr_tiny()
            >>> c.embed_dims, c.num_decoder_layers, c.bev_size
            (256, 6, (200, 100))
        """
        base = dict(input="camera", bev_size=(200, 100), embed_dims=256, num_decoder_layers=6,
                    num_heads=8, num_sampling_points=4, ffn_dims=512, dropout=0.0, reg_init="default",
                    self_attn="full", bev_encoder_blocks=2, bev_stem_channels=64,
                    backbone=BackboneConfig(depth=50, widths=(64, 128, 256, 512), blocks=None, norm="batch",
                                            frozen_stages=1, norm_eval=True, neck_stride=32),
                    lifting=LiftingConfig(kind="gkt", heights=(0.0, 1.0, 2.0, 3.0), kernel=(3, 5), num_heads=4,
                                          ffn_dims=512, dropout=0.1),
                    pillar_size=(0.1, 0.1), pillar_channels=64, lidar_channels=256)
        base.update(overrides)
        return cls(**base)

    # -- (de)serialization ----------------------------------------------------------------
    # to_dict / from_dict / replace: _DictMixin (nested configs become nested dicts)
