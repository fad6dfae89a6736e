"""The camera sub-configs of :class:`~geomap.model.ModelConfig`: ``backbone`` and ``lifting``.

Both are frozen dataclasses that round-trip through plain dicts, so a YAML config writes

.. code-block:: yaml

    model:
      backbone: {depth: 50, weights: /path/resnet50.pth, frozen_stages: 1, norm_eval: true}
      lifting: {kind: gkt, heights: [0.0, 1.0, 2.0, 3.0], kernel: [3, 5]}

>>> BackboneConfig.from_dict({"depth": 50}).depth, LiftingConfig().kind
(50, 'ipm')
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any, Mapping

__all__ = ["BackboneConfig", "LiftingConfig"]

_LIFTINGS = ("ipm", "gkt", "sca")


def _choice(value, name: str, choices):
    """``value`` if it is one of ``choices``, else a ``ValueError`` naming the field ``name``."""
    if value not in choices:
        raise ValueError(f"{name}: expected one of {tuple(choices)}, got {value!r}")
    return value


def _positive(obj, names):
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name}: expected a positive integer, got {v!r}")


class _DictMixin:
    """``to_dict`` / ``from_dict`` / ``replace`` of the frozen model config dataclasses."""

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (lists for tuples, nested configs as dicts), safe for YAML / JSON."""
        def plain(v):
            return v.to_dict() if isinstance(v, _DictMixin) else list(v) if isinstance(v, tuple) else v

        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them.

        Example:
            >>> from geomap.model import ModelConfig
            >>> ModelConfig.from_dict({"embed_dims": 32, "num_heads": 2}).embed_dims
            32
        """
        if isinstance(data, cls):
            return data
        if not isinstance(data, Mapping):
            raise TypeError(f"{cls.__name__}: expected a mapping of fields, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown field(s) {unknown}; known: {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def replace(self, **changes):
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class BackboneConfig(_DictMixin):
    """Image backbone (:class:`~geomap.model.backbone.ResNetBackbone`) and neck.

    Args:
        depth: 18, 34 (basic blocks) or 50 (bottleneck).
        widths: stage ``planes`` (torchvision: 64, 128, 256, 512).
        blocks: blocks per stage; ``None`` = the depth's (ResNet-50: 3, 4, 6, 3).
        norm: ``"group"`` (batch independent) or ``"batch"`` (torchvision's).
        weights: path of a LOCAL state dict in torchvision's layout (never downloaded).
        frozen_stages: ``-1`` none; ``k`` freezes the stem and stages ``1..k``.
        norm_eval: BatchNorms stay in eval mode while training.
        neck_stride: output stride of the one-level FPN neck (4, 8, 16 or 32).
        neck_weights: path of a LOCAL state dict of the neck (:class:`FPNNeck`), e.g. the
            ``neck.pt`` of ``geomap pretrain`` (same backbone widths, ``embed_dims`` and stride).
    """

    depth: int = 18
    widths: tuple[int, int, int, int] = (16, 32, 64, 128)
    blocks: tuple[int, int, int, int] | None = (1, 1, 1, 1)
    norm: str = "group"
    weights: str | None = None
    frozen_stages: int = -1
    norm_eval: bool = False
    neck_stride: int = 16
    neck_weights: str | None = None

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        if self.depth not in (18, 34, 50):
            raise ValueError(f"backbone.depth: expected 18, 34 or 50, got {self.depth!r}")
        for name in ("widths", "blocks"):
            v = getattr(self, name)
            if v is None and name == "blocks":
                continue
            v = tuple(int(x) for x in v)
            if len(v) != 4 or min(v) < 1:
                raise ValueError(f"backbone.{name}: expected 4 positive integers, got {getattr(self, name)!r}")
            set_(name, v)
        if self.norm not in ("group", "batch"):
            raise ValueError(f"backbone.norm: expected 'group' or 'batch', got {self.norm!r}")
        if not -1 <= int(self.frozen_stages) <= 4:
            raise ValueError(f"backbone.frozen_stages: expected -1..4, got {self.frozen_stages!r}")
        if self.neck_stride not in (4, 8, 16, 32):
            raise ValueError(f"backbone.neck_stride: expected 4, 8, 16 or 32, got {self.neck_stride!r}")
        for name in ("weights", "neck_weights"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, str):
                raise TypeError(f"backbone.{name}: expected a path string or None, got {type(v).__name__}")


PIXEL_SURFACES = ("flat", "truth", "lidar", "learned")
"""The grounds :attr:`LiftingConfig.pixel_surface` lifts the pixels onto."""


@dataclass(frozen=True)
class LiftingConfig(_DictMixin):
    """Camera -> BEV lifting.

    Args:
        kind: ``"ipm"`` (:class:`geomap.bev.FeatureLifter`, parameter free), ``"gkt"``
            (:class:`geomap.bev.GKTLifter`) or ``"sca"`` (:class:`geomap.bev.SCALifter`).
        heights: pillar heights (metres above the road) projected into the cameras.
        kernel: GKT's ``(k_h, k_w)`` kernel in feature pixels.
        num_heads: attention heads of GKT / SCA.
        num_points: SCA's learned samples per head and height.
        ffn_dims: feed-forward width of the GKT / SCA encoder layer.
        dropout: dropout of the GKT / SCA encoder layer.
        pixel_grid: ``(H, W)`` of a second, parameter-free lifting of the normalized *pixels*
            (the images themselves, not their features) onto a fine flat-ground BEV grid, read by
            a BEV-raster stem (two stride-2 convolutions, resampled to ``bev_size``) and
            concatenated with the lifted features before the BEV encoder: the camera ladder's
            fixed-IPM lift inside the camera network. ``(0, 0)`` (the default): off. Each side
            at least 16 (the stem's stride 4), at most 1024.
        pixel_surface: the ground the pixels are lifted onto: ``"flat"`` (the default: the
            plane ``z = 0`` of the ego frame) or ``"truth"`` (each cell at its own ground height,
            the input ``ground_height`` ``(B, Hg, Wg)`` resampled to ``pixel_grid``: the synthetic
            world's relief, an oracle that shows what a lift that knows the ground gives) or
            ``"lidar"`` (the same input, measured instead: :func:`geomap.bev.ground_from_points`
            of the sample's LiDAR sweep, the synthetic sweep of its scene or a real sample's
            own) or ``"learned"`` (each cell at a height that a small head predicts from the lifted
            features, ``outputs["ground_height"]``; zero, the flat ground, at initialization;
            supervised by ``recipe.height_weight`` and by the map losses through the lift).
        pixel_contrast: local contrast normalization of the lifted pixels before their stem
            (:func:`geomap.model.contrast.local_contrast` over the seen cells, this Gaussian
            sigma in pixel-grid cells): the markings' local contrast kept, the sample's light,
            shadows, fog and stain divided out. 0 (the default): off.
    """

    kind: str = "ipm"
    heights: tuple[float, ...] = (0.0,)
    kernel: tuple[int, int] = (3, 5)
    num_heads: int = 4
    num_points: int = 2
    ffn_dims: int = 128
    dropout: float = 0.0
    pixel_grid: tuple[int, int] = (0, 0)
    pixel_surface: str = "flat"
    pixel_contrast: float = 0.0

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        _choice(self.kind, "lifting.kind", _LIFTINGS)
        heights = (self.heights,) if isinstance(self.heights, (int, float)) else self.heights
        set_("heights", tuple(float(h) for h in heights))
        if not self.heights:
            raise ValueError("lifting.heights: expected at least one height")
        kernel = tuple(int(v) for v in self.kernel)
        if len(kernel) != 2 or min(kernel) < 1:
            raise ValueError(f"lifting.kernel: expected (k_h, k_w) positive integers, got {self.kernel!r}")
        set_("kernel", kernel)
        _positive(self, ("num_heads", "num_points", "ffn_dims"))
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"lifting.dropout: expected a value in [0, 1), got {self.dropout!r}")
        grid = self.pixel_grid
        ok = isinstance(grid, (tuple, list)) and len(grid) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) for v in grid)
        if not ok or not (tuple(grid) == (0, 0) or all(16 <= v <= 1024 for v in grid)):
            raise ValueError(f"lifting.pixel_grid: expected (0, 0) (off) or (H, W) with 16 <= H, W <= 1024, "
                             f"got {grid!r}")
        set_("pixel_grid", tuple(grid))
        _choice(self.pixel_surface, "lifting.pixel_surface", PIXEL_SURFACES)
        if self.pixel_surface != "flat" and tuple(grid) == (0, 0):
            raise ValueError(f"lifting.pixel_surface: {self.pixel_surface!r} needs the pixel lift "
                             f"(lifting.pixel_grid), which is (0, 0) (off)")
        c = self.pixel_contrast
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0 <= c <= 64:
            raise ValueError(f"lifting.pixel_contrast: expected a Gaussian sigma in [0, 64] cells (0: off), got {c!r}")
        if c and tuple(grid) == (0, 0):
            raise ValueError(f"lifting.pixel_contrast: {c} needs the pixel lift (lifting.pixel_grid), which is (0, 0) (off)")
        set_("pixel_contrast", float(c))
