"""The point-cloud BEV branch in plain PyTorch: dynamic pillars, a pillar feature net, a BEV
backbone, and the camera + LiDAR ``ConvFuser``.

- :func:`pillar_index`: each valid point's pillar (batch, row, column) on a grid of
  ``pillar_size`` cells over ``x_range x y_range``, points outside the range (or outside
  ``z_range``) dropped. Rows run along ``y`` (row 0 = ``y_min``), columns along ``x``: the
  Canvas convention of every BEV map in geomap.
- :func:`scatter_mean`, :func:`scatter_max`: reductions of per-point rows into their groups
  (``index_add_`` / ``scatter_reduce_``; no fixed number of points per pillar, no
  ``max_voxels``: dynamic voxelization).
- :class:`PillarFeatureNet`: PointPillars-style decorated points ``(x, y, z, intensity / 255,
  time lag, offsets to the pillar's point mean, offsets to the pillar centre)`` -> two PointNet
  layers (linear, LayerNorm, ReLU, max per pillar; the second sees each point's pillar maximum
  too). The time lag (seconds from the point's sweep to the key frame; column 4 of the points,
  the layout of :func:`geomap.data.lidar.model_points` and of mmdet3d's multi-sweep loader) is
  an input unless ``time_lag=False``; points without that column (``D = 4``) have lag 0, the
  key frame's.
- :class:`PillarEncoder`: points -> pillar features scattered into a dense
  ``(B, C, H, W)`` grid -> a small conv backbone (stride-2 stages) -> the camera BEV grid
  ``bev_size``.
- :class:`ConvFuser`: MapTR's fusion of camera and LiDAR BEV: concatenate, 3 x 3 conv,
  BatchNorm, ReLU.

>>> enc = PillarEncoder((-15.0, 15.0), (-30.0, 30.0), (-5.0, 3.0), (0.6, 0.6), bev_size=(50, 25))
>>> pts = torch.tensor([[[0.0, 10.0, 0.0, 40.0, 3.0], [1.0, -5.0, 0.2, 10.0, 2.0]]])
>>> enc(pts, torch.tensor([2])).shape
torch.Size([1, 64, 50, 25])
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

PILLAR_FEATURES = ("metres", "unit")

__all__ = ["PILLAR_FEATURES", "pillar_index", "scatter_mean", "scatter_max", "PillarFeatureNet", "PillarEncoder",
           "ConvFuser", "check_points_input", "pad_points"]


def pad_points(clouds) -> tuple[torch.Tensor, torch.Tensor]:
    """Batch point clouds of different sizes: zero-padded ``(B, max N_i, D)`` and counts ``(B,)``.

    Args:
        clouds: ``B`` tensors ``(N_i, D)`` with the same ``D``.

    Returns:
        ``points`` ``(B, N, D)`` and ``num_points`` ``(B,)`` int64.

    Example:
        >>> p, n = pad_points([torch.ones(2, 5), torch.ones(0, 5)])
        >>> p.shape, n.tolist(), float(p[1].abs().sum())
        (torch.Size([2, 2, 5]), [2, 0], 0.0)
    """
    clouds = list(clouds)
    if not clouds:
        raise ValueError("clouds: expected at least one point cloud, got none")
    dims = {c.shape[1] if isinstance(c, torch.Tensor) and c.dim() == 2 else None for c in clouds}
    if None in dims or len(dims) != 1:
        raise ValueError(f"clouds: expected tensors (N_i, D) with one D, got shapes "
                         f"{[tuple(getattr(c, 'shape', ())) for c in clouds]}")
    counts = torch.tensor([c.shape[0] for c in clouds], dtype=torch.int64)
    out = clouds[0].new_zeros(len(clouds), int(counts.max()), dims.pop())
    for b, c in enumerate(clouds):
        out[b, :c.shape[0]] = c
    return out, counts


def check_points_input(points, num_points, dims: int | None = None) -> None:
    """Validate a padded point batch ``points (B, N, D)`` with counts ``num_points (B,)``.

    Example:
        >>> check_points_input(torch.zeros(2, 3, 5), torch.tensor([3, 0]))
        >>> check_points_input(torch.zeros(2, 3), torch.tensor([3, 0]))
        Traceback (most recent call last):
        ...
        ValueError: points: expected shape (B, N, D) with D >= 4, got shape (2, 3)
    """
    if not isinstance(points, torch.Tensor) or not points.dtype.is_floating_point:
        raise TypeError(f"points: expected a float torch.Tensor of shape (B, N, D), got "
                        f"{getattr(points, 'dtype', type(points).__name__)}")
    if points.dim() != 3 or points.shape[-1] < 4 or (dims is not None and points.shape[-1] != dims):
        want = f"D = {dims}" if dims is not None else "D >= 4"
        raise ValueError(f"points: expected shape (B, N, D) with {want}, got shape {tuple(points.shape)}")
    if not isinstance(num_points, torch.Tensor) or num_points.dtype.is_floating_point or num_points.dim() != 1:
        raise TypeError(f"num_points: expected an integer tensor of shape (B,), got "
                        f"{getattr(num_points, 'dtype', type(num_points).__name__)} "
                        f"{tuple(getattr(num_points, 'shape', ()))}")
    if num_points.shape[0] != points.shape[0]:
        raise ValueError(f"num_points: expected shape ({points.shape[0]},), got {tuple(num_points.shape)}")
    if num_points.numel() and (int(num_points.min()) < 0 or int(num_points.max()) > points.shape[1]):
        raise ValueError(f"num_points: expected counts in [0, {points.shape[1]}], got {num_points.tolist()}")


def pillar_index(points: torch.Tensor, num_points: torch.Tensor, x_range, y_range, z_range, pillar_size):
    """The pillar of every valid point.

    Args:
        points: ``(B, N, D)`` padded points, ``x, y, z`` first (ego frame, metres).
        num_points: ``(B,)`` valid points per sample (the first ``num_points[b]`` rows).
        x_range, y_range, z_range: ``(min, max)`` of the grid; points outside are dropped
            (``min <= v < max``).
        pillar_size: ``(size_x, size_y)`` metres.

    Returns:
        ``keep`` ``(B, N)`` bool (valid and inside), and for the kept points in row-major
        order: ``batch``, ``row``, ``col`` ``(M,)`` int64 (``row`` along y, ``col`` along x).

    Example:
        >>> p = torch.tensor([[[0.05, 0.25, 0.0], [0.35, 0.05, 0.0], [9.0, 0.0, 0.0]]])
        >>> keep, b, r, c = pillar_index(p, torch.tensor([3]), (0, 1), (0, 1), (-1, 1), (0.1, 0.1))
        >>> keep.tolist(), r.tolist(), c.tolist()
        ([[True, True, False]], [2, 0], [0, 3])
    """
    B, N = points.shape[:2]
    valid = torch.arange(N, device=points.device)[None, :] < num_points.to(points.device)[:, None]
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    inside = ((x >= x_range[0]) & (x < x_range[1]) & (y >= y_range[0]) & (y < y_range[1])
              & (z >= z_range[0]) & (z < z_range[1]))
    keep = valid & inside
    W, H = _grid_shape(x_range, y_range, pillar_size)
    col = torch.floor((x[keep] - x_range[0]) / pillar_size[0]).long().clamp_(0, W - 1)
    row = torch.floor((y[keep] - y_range[0]) / pillar_size[1]).long().clamp_(0, H - 1)
    batch = torch.arange(B, device=points.device)[:, None].expand(B, N)[keep]
    return keep, batch, row, col


def _grid_shape(x_range, y_range, pillar_size) -> tuple[int, int]:
    w = (x_range[1] - x_range[0]) / pillar_size[0]
    h = (y_range[1] - y_range[0]) / pillar_size[1]
    if abs(w - round(w)) > 1e-6 * max(1.0, w) or abs(h - round(h)) > 1e-6 * max(1.0, h):
        raise ValueError(f"pillar_size: expected a size that divides the range {tuple(x_range)} x {tuple(y_range)}, "
                         f"got {tuple(pillar_size)}")
    return int(round(w)), int(round(h))


def _check_scatter(src, index, size):
    if not isinstance(src, torch.Tensor) or src.dim() != 2:
        raise ValueError(f"src: expected a tensor of shape (M, C), got {getattr(src, 'shape', type(src).__name__)}")
    if not isinstance(index, torch.Tensor) or index.dtype != torch.int64 or tuple(index.shape) != (src.shape[0],):
        raise ValueError(f"index: expected an int64 tensor of shape ({src.shape[0]},), got "
                         f"{getattr(index, 'dtype', type(index).__name__)} {tuple(getattr(index, 'shape', ()))}")
    if index.numel() and (int(index.min()) < 0 or int(index.max()) >= size):
        raise ValueError(f"index: expected values in [0, {size}), got [{int(index.min())}, {int(index.max())}]")


def scatter_mean(src: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    """Mean of the rows of ``src`` per group ``index``; empty groups are 0.

    Args:
        src: ``(M, C)``.
        index: ``(M,)`` int64 group of every row, in ``[0, size)``.
        size: number of groups ``G``.

    Returns:
        ``(G, C)``.

    Example:
        >>> scatter_mean(torch.tensor([[1.0], [3.0], [5.0]]), torch.tensor([0, 0, 2]), 3).tolist()
        [[2.0], [0.0], [5.0]]
    """
    _check_scatter(src, index, size)
    total = src.new_zeros(size, src.shape[1]).index_add_(0, index, src)
    count = torch.bincount(index, minlength=size).clamp_(min=1).to(src.dtype)
    return total / count[:, None]


def scatter_max(src: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    """Maximum of the rows of ``src`` per group ``index`` (gradient to the maxima); empty groups are 0.

    Args:
        src, index, size: as for :func:`scatter_mean`: ``(M, C)`` rows, their ``(M,)`` int64
            groups in ``[0, size)`` and the number of groups ``G``.

    Returns:
        ``(G, C)`` maxima.

    Example:
        >>> scatter_max(torch.tensor([[1.0], [-3.0], [-5.0]]), torch.tensor([0, 0, 2]), 3).tolist()
        [[1.0], [0.0], [-5.0]]
    """
    _check_scatter(src, index, size)
    out = src.new_zeros(size, src.shape[1])
    return out.scatter_reduce(0, index[:, None].expand_as(src), src, reduce="amax", include_self=False)


class PillarFeatureNet(nn.Module):
    """PointNet over the points of each pillar (dynamic: any number of points per pillar).

    Args:
        channels: output width ``C`` of both layers (the input columns used are ``x, y, z,
            intensity`` and, with ``time_lag``, column 4; intensity is divided by 255).
        time_lag: use each point's time lag (column 4, seconds; 0 where the points have only
            4 columns) as a feature.
        position_centre, position_scale: the decorated ``x, y, z`` are ``(xyz - centre) /
            scale`` (defaults: metres as given).
        offset_scale: the offsets to the pillar mean and centre are divided by it (default 1:
            metres).

    Example:
        >>> net = PillarFeatureNet(8)
        >>> out = net(torch.rand(5, 5), torch.tensor([0, 0, 1, 1, 1]), torch.rand(5, 2), 2)
        >>> out.shape, net.in_features, PillarFeatureNet(8, time_lag=False).in_features
        (torch.Size([2, 8]), 10, 9)
    """

    IN_FEATURES = 9  # x, y, z, intensity, 3 offsets to the pillar mean, 2 offsets to its centre (+ time lag)

    def __init__(self, channels: int = 32, *, time_lag: bool = True, position_centre=(0.0, 0.0, 0.0),
                 position_scale=(1.0, 1.0, 1.0), offset_scale: float = 1.0):
        super().__init__()
        if not isinstance(time_lag, bool):
            raise TypeError(f"time_lag: expected a bool, got {time_lag!r}")
        self.position_centre = _three(position_centre, "position_centre")
        self.position_scale = _three(position_scale, "position_scale", positive=True)
        try:
            self.offset_scale = float(offset_scale)
        except (TypeError, ValueError):
            self.offset_scale = math.nan
        if not math.isfinite(self.offset_scale) or self.offset_scale <= 0:
            raise ValueError(f"offset_scale: expected a positive number, got {offset_scale!r}")
        self.time_lag = time_lag
        self.in_features = self.IN_FEATURES + int(time_lag)
        self.layer1 = nn.Sequential(nn.Linear(self.in_features, channels, bias=False), nn.LayerNorm(channels),
                                    nn.ReLU(inplace=True))
        self.layer2 = nn.Sequential(nn.Linear(2 * channels, channels, bias=False), nn.LayerNorm(channels),
                                    nn.ReLU(inplace=True))

    def decorate(self, points, pillar, centres, num_pillars: int) -> torch.Tensor:
        """The decorated points ``(M, in_features)``: position, intensity / 255, (time lag),
        offsets to the pillar's point mean, offsets to its centre (see the class)."""
        xyz = points[:, :3]
        mean = scatter_mean(xyz, pillar, num_pillars)[pillar]
        pos = xyz
        if self.position_centre != (0.0, 0.0, 0.0) or self.position_scale != (1.0, 1.0, 1.0):
            pos = (xyz - xyz.new_tensor(self.position_centre)) / xyz.new_tensor(self.position_scale)
        cols = [pos, points[:, 3:4] / 255.0]
        if self.time_lag:
            cols.append(points[:, 4:5] if points.shape[1] > 4 else points.new_zeros(len(points), 1))
        offsets = torch.cat([xyz - mean, xyz[:, :2] - centres], 1)
        if self.offset_scale != 1.0:
            offsets = offsets / self.offset_scale
        return torch.cat(cols + [offsets], 1)

    def forward(self, points, pillar, centres, num_pillars: int) -> torch.Tensor:
        """Pillar features ``(P, C)`` from points ``(M, >= 4)``, their pillar ``(M,)`` int64
        in ``[0, P)`` and their pillar centres ``(M, 2)`` (x, y)."""
        h = self.layer1(self.decorate(points, pillar, centres, num_pillars))
        h = torch.cat([h, scatter_max(h, pillar, num_pillars)[pillar]], 1)
        return scatter_max(self.layer2(h), pillar, num_pillars)


def _three(values, name: str, *, positive: bool = False) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 3 or not all(math.isfinite(v) and (v > 0 or not positive) for v in out):
        want = "three positive numbers" if positive else "three finite numbers"
        raise ValueError(f"{name}: expected {want} (x, y, z), got {values!r}")
    return out


def _conv(cin, cout, stride=1):
    groups = math.gcd(8, cout)
    return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.GroupNorm(groups, cout), nn.ReLU(inplace=True)]


class PillarEncoder(nn.Module):
    """Points -> LiDAR BEV features on the camera BEV grid.

    Args:
        x_range, y_range, z_range: the point-cloud range (metres, ego frame).
        pillar_size: ``(size_x, size_y)`` of a pillar; must divide the range.
        pillar_channels: width of the pillar feature net.
        out_channels: width of the output BEV map.
        bev_size: ``(Hb, Wb)`` output grid (the camera BEV's).
        time_lag: the pillar feature net reads each point's time lag (column 4; see
            :class:`PillarFeatureNet`).
        features: ``"metres"``: the decorated positions and offsets in metres (PointPillars');
            ``"unit"``: positions divided to ``[-1, 1]`` over the range (``z`` over
            ``z_range``) and offsets in pillar widths (the mean of ``pillar_size``).

    Example:
        >>> enc = PillarEncoder((-15.0, 15.0), (-30.0, 30.0), (-5.0, 3.0), (0.3, 0.3), bev_size=(50, 25))
        >>> enc.grid, enc.stages
        ((200, 100), 2)
    """

    def __init__(self, x_range, y_range, z_range, pillar_size, *, pillar_channels: int = 32, out_channels: int = 64,
                 bev_size=(50, 25), time_lag: bool = True, features: str = "metres"):
        super().__init__()
        if features not in PILLAR_FEATURES:
            raise ValueError(f"features: expected one of {PILLAR_FEATURES}, got {features!r}")
        self.features = features
        self.x_range, self.y_range, self.z_range = tuple(x_range), tuple(y_range), tuple(z_range)
        self.pillar_size = tuple(float(v) for v in pillar_size)
        w, h = _grid_shape(self.x_range, self.y_range, self.pillar_size)
        self.grid = (h, w)
        self.bev_size = tuple(int(v) for v in bev_size)
        scale = {}
        if features == "unit":
            ranges = (self.x_range, self.y_range, self.z_range)
            scale = dict(position_centre=[(lo + hi) / 2 for lo, hi in ranges],
                         position_scale=[(hi - lo) / 2 for lo, hi in ranges],
                         offset_scale=sum(self.pillar_size) / 2)
        self.pfn = PillarFeatureNet(pillar_channels, time_lag=time_lag, **scale)
        self.stages = max(0, int(math.floor(math.log2(max(1.0, min(h / self.bev_size[0], w / self.bev_size[1]))))))
        layers, c = [], pillar_channels
        for _ in range(self.stages):
            layers += _conv(c, out_channels, 2) + _conv(out_channels, out_channels)
            c = out_channels
        if not self.stages:
            layers += _conv(c, out_channels)
        self.backbone = nn.Sequential(*layers)

    def scatter(self, points: torch.Tensor, num_points: torch.Tensor) -> torch.Tensor:
        """The dense pillar grid ``(B, pillar_channels, H, W)`` (empty pillars are 0)."""
        B = points.shape[0]
        H, W = self.grid
        keep, b, row, col = pillar_index(points, num_points, self.x_range, self.y_range, self.z_range,
                                         self.pillar_size)
        C = self.pfn.layer1[0].out_features
        dense = points.new_zeros(B * H * W, C)
        if b.numel():
            flat = (b * H + row) * W + col
            uniq, pillar = torch.unique(flat, return_inverse=True)
            sx, sy = self.pillar_size
            centres = torch.stack([self.x_range[0] + (col.to(points.dtype) + 0.5) * sx,
                                   self.y_range[0] + (row.to(points.dtype) + 0.5) * sy], 1)
            feats = self.pfn(points[keep], pillar, centres, int(uniq.numel()))
            dense = dense.index_copy(0, uniq, feats)
        return dense.view(B, H, W, C).permute(0, 3, 1, 2)

    def forward(self, points: torch.Tensor, num_points: torch.Tensor) -> torch.Tensor:
        """LiDAR BEV ``(B, out_channels, Hb, Wb)`` from ``points (B, N, D >= 4)`` (x, y, z,
        intensity, time lag, ...) and ``num_points (B,)``."""
        check_points_input(points, num_points)
        x = self.backbone(self.scatter(points, num_points))
        if tuple(x.shape[-2:]) != self.bev_size:
            x = F.interpolate(x, size=self.bev_size, mode="bilinear", align_corners=False)
        return x


class ConvFuser(nn.Module):
    """Camera + LiDAR BEV fusion (MapTR / BEVFusion ``ConvFuser``): concatenate the maps along
    channels, then 3 x 3 conv, BatchNorm and ReLU.

    Args:
        in_channels: channels of each input map, e.g. ``(camera, lidar)``.
        out_channels: output channels.

    Example:
        >>> fuse = ConvFuser((8, 4), 8)
        >>> fuse(torch.rand(2, 8, 5, 3), torch.rand(2, 4, 5, 3)).shape
        torch.Size([2, 8, 5, 3])
    """

    def __init__(self, in_channels, out_channels: int):
        super().__init__()
        self.in_channels = tuple(int(c) for c in in_channels)
        self.net = nn.Sequential(nn.Conv2d(sum(self.in_channels), out_channels, 3, padding=1, bias=False),
                                 nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))

    def forward(self, *maps: torch.Tensor) -> torch.Tensor:
        """Fused ``(B, out_channels, H, W)`` of maps ``(B, C_i, H, W)``."""
        if len(maps) != len(self.in_channels) or any(m.shape[1] != c for m, c in zip(maps, self.in_channels)):
            raise ValueError(f"maps: expected {len(self.in_channels)} maps with channels {self.in_channels}, got "
                             f"shapes {[tuple(m.shape) for m in maps]}")
        if len({(m.shape[0], *m.shape[2:]) for m in maps}) != 1:
            raise ValueError(f"maps: expected equal (B, H, W), got shapes {[tuple(m.shape) for m in maps]}")
        return self.net(torch.cat(maps, 1))
