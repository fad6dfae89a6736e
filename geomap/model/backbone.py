"""Image backbone: ResNet-18/34/50 on torchvision's modules, and MapTR's one-level FPN neck.

:class:`ResNetBackbone` assembles torchvision's own ``BasicBlock`` / ``Bottleneck`` modules
under torchvision's module names (``conv1``, ``bn1``, ``layer1.0.conv1``, ...,
``downsample.0``), so a LOCAL state dict saved from ``torchvision.models.resnet50()``
(``fc.*`` ignored) loads with :func:`load_backbone_weights` and the features are those of
torchvision's forward. Narrower widths, fewer blocks and GroupNorm give a CPU-sized model.
``frozen_stages`` and ``norm_eval`` follow mmdet's ResNet. Nothing is ever downloaded.

>>> net = ResNetBackbone(18, widths=(8, 16, 32, 64), blocks=(1, 1, 1, 1))
>>> [f.shape[-1] for f in net(torch.zeros(1, 3, 64, 64))]
[16, 8, 4, 2]
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["make_norm", "BasicBlock", "ResNetBackbone", "FPNNeck", "load_backbone_weights", "torchvision_resnet"]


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


_DEPTHS = {18: ("basic", (2, 2, 2, 2)), 34: ("basic", (3, 4, 6, 3)), 50: ("bottleneck", (3, 4, 6, 3))}


def torchvision_resnet():
    """``torchvision.models.resnet``, imported without torchvision's compiled operators if needed.

    A torchvision wheel built for another torch (e.g. the CUDA wheel next to a CPU-only torch)
    cannot load its C++ operators, and its import then stops at the registration of
    ``torchvision::nms``. The ResNet modules are plain PyTorch, so in that case the two operator
    schemas it registers against are declared (without kernels: ``torchvision.ops.nms`` stays
    unusable) and the import is retried.

    Returns:
        The ``torchvision.models.resnet`` module.

    Raises:
        ImportError: torchvision is not installed.

    Example:
        >>> torchvision_resnet().Bottleneck.expansion
        4
    """
    import sys

    try:
        import torchvision.models.resnet as tv_resnet
        return tv_resnet
    except RuntimeError as e:
        if "torchvision::nms" not in str(e):
            raise
    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]
    lib = torch.library.Library("torchvision", "FRAGMENT")
    for op in ("nms", "qnms"):
        lib.define(f"{op}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    _KEEP.append(lib)
    import torchvision.models.resnet as tv_resnet
    return tv_resnet


_KEEP: list = []  # the operator-schema library of torchvision_resnet() must outlive the import


class ResNetBackbone(nn.Module):
    """ResNet-18/34/50 of torchvision's blocks; returns the features at strides 4, 8, 16, 32.

    Args:
        depth: 18 or 34 (``BasicBlock``) or 50 (``Bottleneck``, 4x expansion).
        in_channels: image channels.
        widths: ``planes`` of the 4 stages (torchvision: 64, 128, 256, 512); the stem has
            ``widths[0]`` channels.
        blocks: blocks per stage (``None``: the depth's, e.g. 3, 4, 6, 3 for ResNet-50).
        norm: ``"batch"`` (torchvision's) or ``"group"`` (batch independent).
        frozen_stages: ``-1`` trains everything; ``k >= 0`` freezes the stem and stages
            ``1..k`` (parameters without gradient, norms in eval mode), as mmdet.
        norm_eval: keep every BatchNorm in eval mode (running statistics) while training.

    Attributes:
        out_channels: channels of the 4 returned maps (``widths * expansion``).

    Example:
        >>> ResNetBackbone(50, widths=(8, 16, 32, 64), blocks=(1, 1, 1, 1)).out_channels
        (32, 64, 128, 256)
    """

    def __init__(self, depth: int = 18, in_channels: int = 3, widths=(64, 128, 256, 512), blocks=None,
                 norm: str = "batch", frozen_stages: int = -1, norm_eval: bool = False):
        super().__init__()
        if depth not in _DEPTHS:
            raise ValueError(f"depth: expected one of {sorted(_DEPTHS)}, got {depth!r}")
        kind, default_blocks = _DEPTHS[depth]
        blocks = tuple(default_blocks if blocks is None else blocks)
        widths = tuple(int(w) for w in widths)
        if len(widths) != 4 or len(blocks) != 4 or min(widths) < 1 or min(blocks) < 1:
            raise ValueError(f"widths, blocks: expected 4 positive integers each, got {widths} and {blocks}")
        if not -1 <= int(frozen_stages) <= 4:
            raise ValueError(f"frozen_stages: expected -1..4, got {frozen_stages!r}")
        make_norm(norm, 8)  # validates the name
        tv = torchvision_resnet()
        block = tv.BasicBlock if kind == "basic" else tv.Bottleneck
        norm_layer = lambda c: make_norm(norm, c)  # noqa: E731
        self.frozen_stages, self.norm_eval = int(frozen_stages), bool(norm_eval)
        self.out_channels = tuple(w * block.expansion for w in widths)
        self.conv1 = nn.Conv2d(in_channels, widths[0], 7, 2, 3, bias=False)
        self.bn1 = norm_layer(widths[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = widths[0]
        for k, (w, n) in enumerate(zip(widths, blocks)):
            stride = 1 if k == 0 else 2
            down = None
            if stride != 1 or cin != w * block.expansion:
                down = nn.Sequential(tv.conv1x1(cin, w * block.expansion, stride), norm_layer(w * block.expansion))
            layers = [block(cin, w, stride, down, norm_layer=norm_layer)]
            cin = w * block.expansion
            layers += [block(cin, w, norm_layer=norm_layer) for _ in range(n - 1)]
            setattr(self, f"layer{k + 1}", nn.Sequential(*layers))
        for m in self.modules():  # torchvision's initialization
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        self._freeze()

    def _stages(self) -> list[nn.Module]:
        return [nn.ModuleList([self.conv1, self.bn1])] + [getattr(self, f"layer{k}") for k in range(1, 5)]

    def _freeze(self) -> None:
        for stage in self._stages()[: self.frozen_stages + 1]:
            stage.eval()
            for p in stage.parameters():
                p.requires_grad_(False)

    def train(self, mode: bool = True) -> "ResNetBackbone":
        """Train mode, except frozen stages and (with ``norm_eval``) BatchNorms stay in eval."""
        super().train(mode)
        self._freeze()
        if mode and self.norm_eval:
            for m in self.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Args: ``x`` ``(B, C, h, w)``. Returns: 4 maps ``(B, out_channels[k], h / 2^(k+2), w / 2^(k+2))``."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        feats = []
        for k in range(4):
            x = getattr(self, f"layer{k + 1}")(x)
            feats.append(x)
        return feats


class FPNNeck(nn.Module):
    """mmdet's FPN (1 x 1 laterals, top-down nearest upsampling and sum, one 3 x 3 output
    convolution, no norm, no activation), reduced to its single finest output level.

    With ``out_stride=32`` it reads only the last stage: MapTR-tiny's neck
    (``in_channels=[2048], num_outs=1``). Smaller strides add the finer stages top-down.

    Args:
        in_channels: the backbone's 4 stage widths (strides 4, 8, 16, 32).
        out_channels: output width.
        out_stride: 4, 8, 16 or 32 (4: every stage, the stem's resolution: at 64 x 112 images
            a 16 x 28 map where stride 16 leaves 4 x 7 cells).

    Example:
        >>> neck = FPNNeck((8, 16, 32, 64), 24, out_stride=16)
        >>> feats = [torch.zeros(1, c, 16 // 2 ** k, 16 // 2 ** k) for k, c in enumerate((8, 16, 32, 64))]
        >>> neck(feats).shape
        torch.Size([1, 24, 4, 4])
    """

    def __init__(self, in_channels, out_channels: int, out_stride: int = 16):
        super().__init__()
        if out_stride not in (4, 8, 16, 32):
            raise ValueError(f"out_stride: expected 4, 8, 16 or 32, got {out_stride!r}")
        self.first = {4: 0, 8: 1, 16: 2, 32: 3}[out_stride]
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels[self.first:])
        self.output = nn.Conv2d(out_channels, out_channels, 3, 1, 1)
        for m in self.modules():  # mmdet's xavier init of the FPN convolutions
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        """Args: the 4 backbone maps. Returns: ``(B, out_channels, h / out_stride, w / out_stride)``."""
        levels = feats[self.first:]
        x = self.lateral[-1](levels[-1])
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(levels[:-1])):
            x = lat(f) + F.interpolate(x, size=f.shape[-2:], mode="nearest")
        return self.output(x)


def load_backbone_weights(backbone: nn.Module, path: str | Path, *, what: str = "backbone") -> None:
    """Load a LOCAL state dict into ``backbone`` (classifier ``fc.*`` keys are ignored).

    Accepts a plain state dict or one wrapped under ``"state_dict"`` / ``"model"``, with an
    optional ``"backbone."`` / ``"module."`` prefix. Never downloads anything.

    Args:
        backbone: the module to fill (the image backbone, or its neck).
        path: file written by ``torch.save``.
        what: the module's name in error messages (``"backbone"``, ``"neck"``).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: keys or shapes do not match (the message lists a few of them).

    Example:
        >>> import tempfile, os
        >>> a, b = (ResNetBackbone(18, widths=(8, 8, 8, 8), blocks=(1, 1, 1, 1)) for _ in range(2))
        >>> f = os.path.join(tempfile.mkdtemp(), "w.pt"); torch.save(a.state_dict(), f)
        >>> load_backbone_weights(b, f); bool(torch.equal(a.conv1.weight, b.conv1.weight))
        True
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} weights: no such local file {str(path)!r} (weights are never downloaded)")
    state = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("state_dict", "model"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    if not isinstance(state, dict):
        raise ValueError(f"{what} weights: expected a state dict in {str(path)!r}, got {type(state).__name__}")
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
            f"{what} weights: {str(path)!r} does not fit the {what}: missing {missing[:5]} "
            f"({len(missing)}), unexpected {unexpected[:5]} ({len(unexpected)}), shape mismatch "
            f"{bad_shape[:5]} ({len(bad_shape)}); check the backbone depth, widths, blocks and norm")
    backbone.load_state_dict(clean, strict=True)
