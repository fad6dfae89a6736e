"""Image backbone (compact ResNet-style, trained from scratch by default) and a small FPN neck.

Module names follow torchvision's ResNet (``conv1``, ``bn1``, ``layer1.0.conv1``, ...,
``downsample.0``), so that with ``norm="batch"``, widths ``(64, 128, 256, 512)`` and blocks
``(2, 2, 2, 2)`` (resp. ``(3, 4, 6, 3)``) a LOCAL ResNet-18 (resp. ResNet-34) state dict loads
with :func:`load_backbone_weights`. Nothing is ever downloaded.

>>> net = ResNetBackbone(widths=(8, 16, 32, 64), blocks=(1, 1, 1, 1))
>>> [f.shape[-1] for f in net(torch.zeros(1, 3, 64, 64))]
[16, 8, 4, 2]
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["make_norm", "BasicBlock", "ResNetBackbone", "FPNNeck", "load_backbone_weights"]


def _groups(channels: int) -> int:
    for g in (32, 16, 8, 4, 2):
        if channels % g == 0 and channels // g >= 4:
            return g
    return 1


def make_norm(kind: str, channels: int) -> nn.Module:
    """A 2-D normalization layer: ``"group"`` (GroupNorm, batch independent) or ``"batch"``.

    Example:
        >>> make_norm("group", 64).num_groups
        16
    """
    if kind == "group":
        return nn.GroupNorm(_groups(channels), channels)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    raise ValueError(f"norm: expected 'group' or 'batch', got {kind!r}")


class BasicBlock(nn.Module):
    """ResNet basic block: two 3 x 3 convolutions with a residual connection.

    Args:
        cin: input channels.
        cout: output channels.
        stride: stride of the first convolution.
        norm: ``"group"`` or ``"batch"``.
    """

    def __init__(self, cin: int, cout: int, stride: int = 1, norm: str = "group"):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = make_norm(norm, cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = make_norm(norm, cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), make_norm(norm, cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, cin, h, w) -> (B, cout, h / stride, w / stride)``."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetBackbone(nn.Module):
    """A 4-stage ResNet of basic blocks; returns the features at strides 4, 8, 16, 32.

    Args:
        in_channels: image channels.
        widths: channels of the 4 stages (the stem has ``widths[0]``).
        blocks: basic blocks per stage.
        norm: ``"group"`` or ``"batch"``.

    Example:
        >>> ResNetBackbone(widths=(8, 16, 32, 64)).out_channels
        (8, 16, 32, 64)
    """

    def __init__(self, in_channels: int = 3, widths=(64, 128, 256, 512), blocks=(2, 2, 2, 2), norm: str = "group"):
        super().__init__()
        self.out_channels = tuple(int(w) for w in widths)
        self.conv1 = nn.Conv2d(in_channels, widths[0], 7, 2, 3, bias=False)
        self.bn1 = make_norm(norm, widths[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = widths[0]
        for k, (w, n) in enumerate(zip(widths, blocks)):
            stride = 1 if k == 0 else 2
            layers = [BasicBlock(cin, w, stride, norm)] + [BasicBlock(w, w, 1, norm) for _ in range(n - 1)]
            setattr(self, f"layer{k + 1}", nn.Sequential(*layers))
            cin = w
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Args: ``x`` ``(B, C, h, w)``. Returns: 4 maps ``(B, widths[k], h / 2^(k+2), w / 2^(k+2))``."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        feats = []
        for k in range(4):
            x = getattr(self, f"layer{k + 1}")(x)
            feats.append(x)
        return feats


class FPNNeck(nn.Module):
    """Top-down feature pyramid from stride 32 down to ``out_stride``, one output map.

    Args:
        in_channels: the backbone's 4 stage widths (strides 4, 8, 16, 32).
        out_channels: output width.
        out_stride: 8, 16 or 32.

    Example:
        >>> neck = FPNNeck((8, 16, 32, 64), 24, out_stride=16)
        >>> feats = [torch.zeros(1, c, 16 // 2 ** k, 16 // 2 ** k) for k, c in enumerate((8, 16, 32, 64))]
        >>> neck(feats).shape
        torch.Size([1, 24, 4, 4])
    """

    def __init__(self, in_channels, out_channels: int, out_stride: int = 16):
        super().__init__()
        if out_stride not in (8, 16, 32):
            raise ValueError(f"out_stride: expected 8, 16 or 32, got {out_stride!r}")
        self.first = {8: 1, 16: 2, 32: 3}[out_stride]
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels[self.first:])
        self.output = nn.Sequential(nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False),
                                    make_norm("group", out_channels), nn.ReLU(inplace=True))

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        """Args: the 4 backbone maps. Returns: ``(B, out_channels, h / out_stride, w / out_stride)``."""
        levels = feats[self.first:]
        x = self.lateral[-1](levels[-1])
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(levels[:-1])):
            x = lat(f) + F.interpolate(x, size=f.shape[-2:], mode="nearest")
        return self.output(x)


def load_backbone_weights(backbone: nn.Module, path: str | Path) -> None:
    """Load a LOCAL state dict into ``backbone`` (classifier ``fc.*`` keys are ignored).

    Accepts a plain state dict or one wrapped under ``"state_dict"`` / ``"model"``, with an
    optional ``"backbone."`` / ``"module."`` prefix. Never downloads anything.

    Args:
        backbone: the module to fill.
        path: file written by ``torch.save``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: keys or shapes do not match (the message lists a few of them).

    Example:
        >>> import tempfile, os
        >>> a, b = ResNetBackbone(widths=(8, 8, 8, 8)), ResNetBackbone(widths=(8, 8, 8, 8))
        >>> f = os.path.join(tempfile.mkdtemp(), "w.pt"); torch.save(a.state_dict(), f)
        >>> load_backbone_weights(b, f); bool(torch.equal(a.conv1.weight, b.conv1.weight))
        True
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"backbone_pretrained: no such local file {str(path)!r} (weights are never downloaded)")
    state = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("state_dict", "model"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    if not isinstance(state, dict):
        raise ValueError(f"backbone_pretrained: expected a state dict in {str(path)!r}, got {type(state).__name__}")
    clean = {}
    for k, v in state.items():
        for prefix in ("module.", "backbone.", "img_backbone."):
            if k.startswith(prefix):
                k = k[len(prefix):]
        if not k.startswith("fc."):
            clean[k] = v
    own = backbone.state_dict()
    missing = sorted(set(own) - set(clean))
    unexpected = sorted(set(clean) - set(own))
    bad_shape = sorted(k for k in set(own) & set(clean) if tuple(own[k].shape) != tuple(clean[k].shape))
    if missing or unexpected or bad_shape:
        raise ValueError(
            f"backbone_pretrained: {str(path)!r} does not fit the backbone: missing {missing[:5]} "
            f"({len(missing)}), unexpected {unexpected[:5]} ({len(unexpected)}), shape mismatch "
            f"{bad_shape[:5]} ({len(bad_shape)}); check backbone_widths/backbone_blocks/backbone_norm")
    backbone.load_state_dict(clean, strict=True)
