"""Synthetic camera views of a frame's map: a painted road seen by a camera rig.

:func:`paint_bev` paints a BEV ground texture from the frame's map elements (OpenCV on the
canvas grid): asphalt with low- and high-frequency noise and repair patches; lane paint solid,
double or dashed, white or yellow (``frame.meta["divider_style"]`` / ``["divider_colour"]``
of the synthetic world when present, else drawn by seed); curbs along boundaries; zebra
stripes inside crossings; worn paint. Colours, widths, dash lengths and wear vary with ``seed``.

:func:`render_views` renders the texture into every camera with
:func:`~geomap.bev.lift.render_ground` and makes the images harder than a plain warp: sky
above the horizon, road beyond the canvas fading into haze, vehicle-like boxes standing on the
road (ray-cast per camera inside the box's projected bounding rectangle, shaded, with a contact
shadow), per-camera exposure and colour cast, vignetting and Gaussian sensor noise. Lifting
these images back is therefore not trivially perfect: occluders hide the road and the
photometric changes differ between overlapping cameras.

>>> from geomap.data import MapElement, MapFrame
>>> from geomap.render.canvas import Canvas
>>> frame = MapFrame(gt=[MapElement(0, [[-1.75, -30], [-1.75, 30]]), MapElement(2, [[5, -30], [5, 30]])])
>>> out = render_views(frame, CameraRig.nuscenes((64, 112)), Canvas(), seed=1)
>>> out["images"].shape, float(out["images"].min()) >= 0, float(out["images"].max()) <= 1
(torch.Size([6, 3, 64, 112]), True, True)
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas
from ._frame_args import check_frame_args, meta_list
from .lift import _render_ground, ground_hits, pixel_rays
from .relief import GroundRelief, render_relief_ground
from . import world
from .rig import CameraRig
from .scene import Appearance

__all__ = ["paint_bev", "render_views", "place_occluders"]

_SHIFT = 4  # OpenCV sub-pixel bits
_WHITE = np.array([0.92, 0.92, 0.90])
_YELLOW = np.array([0.93, 0.76, 0.18])


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TypeError(f"seed: expected a non-negative int, got {seed!r}")
    return int(seed)


def _smooth_noise(rng, h, w, cell, amplitude):
    """Value noise: a coarse normal grid of ``cell`` pixel spacing, bicubic upsampled."""
    gh, gw = max(2, int(math.ceil(h / cell)) + 2), max(2, int(math.ceil(w / cell)) + 2)
    grid = rng.normal(0.0, 1.0, (gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC) * amplitude


def _cv_pts(canvas, pts):
    """Metres (P, 2) -> OpenCV fixed-point pixel coordinates (integer pixel centres)."""
    pix = canvas.to_pixels(np.asarray(pts, dtype=np.float64)) - 0.5
    return np.round(pix * (1 << _SHIFT)).astype(np.int32)


def _offset(pts, d):
    """A polyline shifted sideways by ``d`` metres (left of the direction of travel for d > 0)."""
    p = np.asarray(pts, dtype=np.float64)
    if len(p) < 2:
        return p
    t = np.gradient(p, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return p + d * n


def _dashes(pts, dash, gap, phase):
    """Split a polyline into its dash pieces (arc-length intervals [k (dash + gap) - phase, + dash])."""
    p = np.asarray(pts, dtype=np.float64)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    out = []
    start = -phase
    while start < total:
        a, b = max(start, 0.0), min(start + dash, total)
        if b > a:
            ts = np.concatenate([[a], s[(s > a) & (s < b)], [b]])
            out.append(np.stack([np.interp(ts, s, p[:, 0]), np.interp(ts, s, p[:, 1])], axis=1))
        start += dash + gap
    return out


def _blend(img, mask, colour, alpha):
    """img (H, W, 3) <- colour where mask (H, W) in [0, 1], weighted by alpha (H, W or scalar);
    only the bounding rectangle of the mask is touched."""
    x, y, bw, bh = cv2.boundingRect((mask > 0).astype(np.uint8))
    if bw == 0 or bh == 0:
        return
    sl = (slice(y, y + bh), slice(x, x + bw))
    a = mask[sl] * (alpha[sl] if isinstance(alpha, np.ndarray) else alpha)
    a = a[..., None]
    img[sl] = img[sl] * (1.0 - a) + a * colour


def _asphalt(rng, h, w, mpp):
    """(H, W, 3) float32 asphalt: base grey with a tint, value noise at ~4 m and ~0.5 m, fine
    grain and repair patches."""
    base = rng.uniform(0.22, 0.40)
    colour = base + rng.normal(0.0, 0.012, 3)
    shade = (_smooth_noise(rng, h, w, max(2.0, 4.0 / mpp), rng.uniform(0.015, 0.05))
             + _smooth_noise(rng, h, w, max(1.5, 0.5 / mpp), rng.uniform(0.005, 0.02))
             + rng.normal(0.0, rng.uniform(0.01, 0.03), (h, w)).astype(np.float32))
    img = np.clip(colour[None, None, :] + shade[..., None], 0, 1).astype(np.float32)
    patches = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(0, 5))):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (max(1, int(rng.uniform(1, 4) / mpp)), max(1, int(rng.uniform(0.5, 2.5) / mpp)))
        cv2.ellipse(patches, c, ax, float(rng.uniform(0, 180)), 0, 360, float(rng.choice([-1.0, 1.0])), -1)
    img += (patches * rng.uniform(0.03, 0.08))[..., None]
    return img


class _Paint:
    """The painting style of one seed (wear alpha, widths, dash pattern, colours) and the masks
    drawn on its canvas."""

    def __init__(self, rng, canvas):
        self.rng, self.canvas = rng, canvas
        h, w = self.size = canvas.size
        self.mpp = mpp = float(np.mean(canvas.metres_per_pixel))
        # paint wear: multiplicative alpha, low-frequency blotches and grain
        wear = rng.uniform(0.0, 0.6)
        self.alpha = np.clip(1.0 - wear * (0.5 + _smooth_noise(rng, h, w, max(1.5, 0.6 / mpp), 0.5))
                             - rng.uniform(0, 0.25) * rng.random((h, w)), 0.15, 1.0).astype(np.float32)
        self.width = rng.uniform(0.12, 0.2)
        self.dash, self.gap = rng.uniform(2.0, 4.0), rng.uniform(3.0, 7.0)
        self.white = np.clip(_WHITE * rng.uniform(0.85, 1.0) + rng.normal(0, 0.01, 3), 0, 1)
        self.yellow = np.clip(_YELLOW * rng.uniform(0.85, 1.0) + rng.normal(0, 0.02, 3), 0, 1)
        self.curb = np.clip(rng.uniform(0.55, 0.75) + rng.normal(0, 0.02, 3), 0, 1)
        self._xy = None

    def line_mask(self, polylines, width_m):
        """(H, W) float32 anti-aliased mask of polylines ``width_m`` metres wide."""
        m = np.zeros(self.size, np.uint8)
        pts = [_cv_pts(self.canvas, p) for p in polylines if len(p) >= 2]
        if pts:
            cv2.polylines(m, pts, False, 255, max(1, int(round(width_m / self.mpp))), cv2.LINE_AA, _SHIFT)
        return m.astype(np.float32) / 255.0

    def divider(self, img, points, style, colour):
        """Lane paint: solid, double solid or dashed (style and colour drawn by seed when None)."""
        rng = self.rng
        style = style or str(rng.choice(["solid", "dashed", "dashed"]))
        colour = colour or str(rng.choice(["white", "white", "yellow"]))
        colour = self.yellow if colour == "yellow" else self.white
        if style == "double_solid":
            pieces = [_offset(points, 0.15), _offset(points, -0.15)]
        elif style == "dashed":
            pieces = _dashes(points, self.dash, self.gap, rng.uniform(0, self.dash + self.gap))
        else:
            pieces = [points]
        _blend(img, self.line_mask(pieces, self.width), colour, self.alpha)

    def area(self, img, points, zebra):
        """A polygon: zebra stripes across its long axis (principal axis of its ring) when
        ``zebra``, else a translucent tinted area."""
        rng = self.rng
        m = np.zeros(self.size, np.uint8)
        cv2.fillPoly(m, [_cv_pts(self.canvas, points)], 255, cv2.LINE_AA, _SHIFT)
        mask = m.astype(np.float32) / 255.0
        if not zebra:
            _blend(img, mask, np.clip(rng.uniform(0.3, 0.8, 3), 0, 1), 0.35 * self.alpha)
            return
        if self._xy is None:
            self._xy = self.canvas.pixel_centres(torch.float64).numpy()
        _, _, vt = np.linalg.svd(points - points.mean(0), full_matrices=False)
        s = self._xy @ vt[0]
        period = rng.uniform(0.9, 1.3)
        stripes = (np.mod(s - rng.uniform(0, period), period) < period * rng.uniform(0.45, 0.55))
        _blend(img, mask * stripes.astype(np.float32), self.white, self.alpha)


def paint_bev(frame: MapFrame, canvas: Canvas, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0,
              dtype=torch.float32, device=None) -> torch.Tensor:
    """Paint a BEV ground texture (RGB) from a frame's ground-truth map elements.

    Classes are painted by name: ``divider`` as lane paint, ``boundary`` as a curb,
    ``ped_crossing`` as zebra stripes; any other line class as solid white paint and any other
    polygon class as a translucent tinted area.

    Args:
        frame: the frame; its ``gt`` elements are painted (metres, ego BEV frame).
        canvas: the BEV canvas ``H x W`` (any resolution; 0.1 m per pixel looks good).
        classes: the class table of the frame's class ids.
        seed: varies colours, widths, noise, dash lengths and wear.
        dtype: floating dtype of the result.
        device: device of the result.

    Returns:
        ``(3, H, W)`` RGB in ``[0, 1]``, row 0 = ``y_min`` (canvas convention).

    Example:
        >>> from geomap.data import MapElement
        >>> tex = paint_bev(MapFrame(gt=[MapElement(0, [[0, -30], [0, 30]])]), Canvas(), seed=0)
        >>> tex.shape, bool(tex[:, :, 64].mean() > tex[:, :, 20].mean() + 0.2)  # paint on x = 0
        (torch.Size([3, 256, 128]), True)
    """
    check_frame_args(frame, canvas, classes)
    rng = np.random.default_rng(_check_seed(seed))
    h, w = canvas.size
    img = _asphalt(rng, h, w, float(np.mean(canvas.metres_per_pixel)))
    paint = _Paint(rng, canvas)
    styles = meta_list(frame, "divider_style") or None
    colours = meta_list(frame, "divider_colour") or None
    for k, e in enumerate(frame.gt):
        if len(e.points) < 2:
            continue
        name, geometry = classes.name(e.class_id), classes.geometry(e.class_id)
        if name == "boundary":
            # curb: a light concrete band on a dark gutter line
            _blend(img, paint.line_mask([e.points], 0.45), paint.curb, 1.0)
            _blend(img, paint.line_mask([e.points], 0.08), paint.curb * 0.35, 1.0)
        elif name == "divider":
            paint.divider(img, e.points, styles and styles[k], colours and colours[k])
        elif geometry == "line":
            _blend(img, paint.line_mask([e.points], paint.width), paint.white, paint.alpha)
        else:
            paint.area(img, e.points, name == "ped_crossing")
    img = np.clip(img, 0, 1) ** rng.uniform(0.85, 1.15)  # contrast varies by seed
    out = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
    return out.to(device=device, dtype=dtype)


def place_occluders(frame: MapFrame, canvas: Canvas, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0,
                    count: int | None = None) -> torch.Tensor:
    """Vehicle-like boxes standing in the lanes: next to dividers, aligned with them.

    Args:
        frame: the frame whose dividers guide the placement (random placement without any).
        canvas: the range to place them in.
        classes: class table of the frame.
        seed: the random stream.
        count: number of boxes (default 2 to 6 by seed); fewer when no free spot is found.

    Returns:
        ``(K, 6)`` float64 ``(x, y, yaw, length, width, height)``: footprint centre (metres),
        yaw of the length axis counter-clockwise from ``+y`` (radians), sizes (metres). Boxes
        keep clear of the ego vehicle (|x| < 2.5 m, -5 < y < 6 m) and of each other.

    Example:
        >>> place_occluders(MapFrame(), Canvas(), seed=0, count=3).shape
        torch.Size([3, 6])
    """
    check_frame_args(frame, canvas, classes)
    rng = np.random.default_rng(_check_seed(seed) + 7919)
    n = int(rng.integers(2, 7)) if count is None else int(count)
    if n < 0:
        raise ValueError(f"count: expected a non-negative int, got {count!r}")
    lines = [e.points for e in frame.gt if len(e.points) >= 2 and classes.name(e.class_id) == "divider"]
    boxes = []
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    for _ in range(60 * max(n, 1)):
        if len(boxes) >= n:
            break
        if lines:
            p = lines[int(rng.integers(0, len(lines)))]
            i = int(rng.integers(0, len(p) - 1))
            a, b = p[i], p[i + 1]
            t = rng.random()
            d = b - a
            norm = float(np.hypot(*d))
            if norm < 1e-6:
                continue
            d = d / norm
            c = a + t * (b - a) + rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 2.0) * np.array([-d[1], d[0]])
            yaw = math.atan2(-d[0], d[1]) + rng.normal(0, 0.05) + (math.pi if rng.random() < 0.3 else 0.0)
        else:
            c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            yaw = rng.normal(0, 0.1)
        if not (x0 <= c[0] <= x1 and y0 <= c[1] <= y1):
            continue
        if abs(c[0]) < 2.5 + 1.0 and -5.0 - 2.5 < c[1] < 6.0 + 2.5:
            continue
        length, width, height = rng.uniform(3.8, 5.2), rng.uniform(1.7, 2.0), rng.uniform(1.4, 1.9)
        if any(math.hypot(c[0] - bx, c[1] - by) < 0.5 * (length + bl) + 0.5 for bx, by, _, bl, _, _ in boxes):
            continue
        boxes.append((float(c[0]), float(c[1]), float(yaw), length, width, height))
    return torch.tensor(boxes, dtype=torch.float64).reshape(-1, 6)


def _box_corners(box, margin=0.0):
    x, y, yaw, length, width, height = box
    c, s = math.cos(yaw), math.sin(yaw)
    # local axes: u = width axis (right of the length axis), v = length axis
    ax_v = np.array([-s, c])
    ax_u = np.array([c, s])
    hw, hl = width / 2 + margin, length / 2 + margin
    corners = []
    for su in (-1, 1):
        for sv in (-1, 1):
            p = np.array([x, y]) + su * hw * ax_u + sv * hl * ax_v
            for z in (0.0, height):
                corners.append((p[0], p[1], z))
    return np.array(corners)


def _ground_views(tex, rig, canvas, surface, march):
    """The textured ground in every camera: ``(C, 3, h, w)`` image, ``(C, h, w)`` on-canvas,
    ``(C, h, w, 3)`` rays, ``(C, h, w)`` ground depth and ``(C, h, w, 2)`` ground hits."""
    rays = pixel_rays(rig)
    if march:  # a surface that is not the plane z = 0
        ground, on_canvas, t_ground, xy = render_relief_ground(tex, rig, canvas, surface, rays)
    else:
        ground, on_canvas = _render_ground(tex, rig, canvas, 0.0)
        t_ground, xy = ground_hits(rig, 0.0, rays)
    return ground, on_canvas, rays, t_ground, xy


def _sky_and_haze(rng, tex, ground, on_canvas, rays, t_ground):
    """(C, 3, h, w): sky from horizon haze to zenith blue by elevation; the road beyond the
    canvas in mean asphalt; haze towards the horizon colour with the distance (fully at t = inf)."""
    c_n, _, h, w = ground.shape
    dt, dev = ground.dtype, ground.device

    def col(v):
        return torch.tensor(np.asarray(v, dtype=np.float64), dtype=dt, device=dev)[:, None, None]

    horizon = col(np.clip(rng.uniform(0.75, 0.92) + rng.normal(0, 0.02, 3), 0, 1))
    zenith = col(np.clip(np.array([0.35, 0.55, 0.85]) * rng.uniform(0.8, 1.1) + rng.normal(0, 0.03, 3), 0, 1))
    dz = rays[..., 2]
    to_ground = ((dz < 0) | torch.isfinite(t_ground))[:, None]  # rays that meet the road (uphill too)
    sky_t = (dz * torch.rsqrt((rays * rays).sum(-1))).mul_(1 / 0.55).clamp_(0, 1)[:, None]  # (C, 1, h, w)
    far = tex.mean(dim=(1, 2))[:, None, None]
    img = torch.where(on_canvas[:, None], ground, far.expand(c_n, 3, h, w))
    fog = torch.exp(t_ground * (-1.0 / rng.uniform(150.0, 400.0)))[:, None].neg_().add_(1.0)
    fog = torch.where(to_ground, fog, torch.ones_like(fog))
    img.mul_(1.0 - fog).add_(fog * horizon)
    img.add_(sky_t * (1.0 - to_ground.to(dt)) * (zenith - horizon))
    return img, horizon[:, 0, 0]


def _box_window(uv, cdepth, h, w):
    """Pixel window ``(v0, v1, u0, u1)`` of a box's margin corners in one camera (``uv`` (8, 2),
    ``cdepth`` (8,)): the whole image when some corner is behind it; None when all are or the
    window is empty."""
    if bool((cdepth <= 1e-3).all()):
        return None
    if bool((cdepth <= 1e-3).any()):
        u0, u1, v0, v1 = 0, w, 0, h
    else:
        u0 = max(0, int(math.floor(float(uv[:, 0].min()))))
        u1 = min(w, int(math.ceil(float(uv[:, 0].max()))) + 1)
        v0 = max(0, int(math.floor(float(uv[:, 1].min()))))
        v1 = min(h, int(math.ceil(float(uv[:, 1].max()))) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _box_colour(paint, rot, sun, d, o, tnear, face, height):
    """Shaded box colour ``(3, ...)``: Lambert with the sun, a glass band in the upper part and
    a dark wheels band (local ray directions ``d``, origin ``o``, entry depth and face)."""
    sign = torch.sign(torch.gather(-d, -1, face[..., None]))[..., 0]
    normal_local = torch.nn.functional.one_hot(face, 3).to(d.dtype) * sign[..., None]
    normal = normal_local @ rot.T
    lam = 0.45 + 0.55 * (normal @ sun).clamp(min=0)
    zloc = o[2] + tnear * d[..., 2] + o.new_tensor(height / 2)  # height above the road
    colour = paint[:, None, None] * lam[None]
    glass = (zloc > 0.55 * height) & (zloc < 0.9 * height) & (face != 2)
    colour = torch.where(glass[None], 0.12 * lam[None] + 0.05, colour)
    return torch.where((zloc < 0.3)[None] & (face != 2)[None], 0.06 * lam[None], colour)


class _Box:
    """One occluder box in the rig's dtype: rotation (columns u = width, v = length, z), half
    sizes, centre standing on the relief, paint colour and margin corners."""

    def __init__(self, box, rng, surface, dt, dev):
        x, y, yaw, length, width, height = box
        self.height = height
        self.paint = torch.tensor(np.clip(rng.choice([rng.uniform(0.05, 0.9, 3), np.full(3, rng.uniform(0.05, 0.95))]),
                                          0, 1), dtype=dt, device=dev)
        cy, sy = math.cos(yaw), math.sin(yaw)
        self.rot = torch.tensor([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]], dtype=dt, device=dev)
        self.half = torch.tensor([width / 2, length / 2, height / 2], dtype=dt, device=dev)
        base = float(surface.height(torch.tensor([x, y], dtype=torch.float64)))  # stands on the relief
        self.centre = torch.tensor([x, y, height / 2 + base], dtype=dt, device=dev)
        self.corners = torch.tensor(_box_corners(box, margin=0.4), dtype=dt, device=dev)
        self.corners[:, 2] += base


def _draw_box(img, depth, occ, ci, win, box, ray, centre_cam, road, gxy, sun):
    """Ray-cast one box in camera ``ci`` inside its window: contact shadow on the visible road
    around the footprint, then the shaded box where it is nearer than ``depth``."""
    v0, v1, u0, u1 = win
    rot, half, centre = box.rot, box.half, box.centre
    d = ray @ rot  # local directions (rot^T d)
    o = (centre_cam - centre) @ rot
    dsafe = torch.where(d.abs() > 1e-12, d, torch.full_like(d, 1e-12))
    t1 = (-half - o) / dsafe
    t2 = (half - o) / dsafe
    tmin, tmax = torch.minimum(t1, t2), torch.maximum(t1, t2)
    tnear, face = tmin.max(dim=-1)
    tfar = tmax.min(dim=-1).values
    hit = (tnear < tfar) & (tnear > 1e-3)
    gl = (gxy - centre[:2]) @ rot[:2, :2]
    dist = torch.maximum(gl[..., 0].abs() - half[0], gl[..., 1].abs() - half[1])
    shadow = (dist / 0.4).clamp_(0, 1).mul_(0.6).add_(0.4)  # 0.4 inside, 1 from 0.4 m out
    img[ci, :, v0:v1, u0:u1] *= torch.where(road, shadow, 1.0)
    front = hit & (tnear < depth[ci, v0:v1, u0:u1])
    if not bool(front.any()):
        return
    colour = _box_colour(box.paint, rot, sun, d, o, tnear, face, box.height)
    region = img[ci, :, v0:v1, u0:u1]
    img[ci, :, v0:v1, u0:u1] = torch.where(front[None], colour, region)
    depth[ci, v0:v1, u0:u1] = torch.where(front, tnear, depth[ci, v0:v1, u0:u1])
    occ[ci, v0:v1, u0:u1] |= front


def _draw_occluders(img, boxes, rng, rig, surface, rays, t_ground, xy, sun=None):
    """Draw the ``(K, 6)`` boxes into ``img`` (in place), lit by ``sun`` (default: drawn from
    ``rng``); returns the ``(C, h, w)`` occluder mask and the camera depth of what is seen."""
    c_n, _, h, w = img.shape
    dt, dev = img.dtype, img.device
    occ = torch.zeros(c_n, h, w, dtype=torch.bool, device=dev)
    depth = t_ground.clone()
    if not len(boxes):
        return occ, depth
    road = torch.isfinite(t_ground)  # pixels whose ray meets the road plane
    centres, e = rig.centres, rig.ego_to_cam
    drawn = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.6, 1.5)])
    sun = drawn if sun is None else np.asarray(sun, np.float64)
    sun = torch.tensor(sun / np.linalg.norm(sun), dtype=dt, device=dev)
    for raw in boxes.tolist():
        box = _Box(raw, rng, surface, dt, dev)
        uv, _ = rig.project(box.corners)
        cdepth = box.corners @ e[:, 2, :3].T + e[:, 2, 3]  # (8, C)
        for ci in range(c_n):
            win = _box_window(uv[ci], cdepth[:, ci], h, w)
            if win is None:
                continue
            v0, v1, u0, u1 = win
            _draw_box(img, depth, occ, ci, win, box, rays[ci, v0:v1, u0:u1], centres[ci],
                      road[ci, v0:v1, u0:u1], xy[ci, v0:v1, u0:u1], sun)
    return occ, depth


def _photometry(img, rng, seed):
    """Per-camera exposure and colour cast, vignetting and luminance sensor noise (in place)."""
    c_n, _, h, w = img.shape
    dt, dev = img.dtype, img.device
    gen = torch.Generator().manual_seed(seed)
    gain = torch.tensor(rng.uniform(0.75, 1.25) * rng.uniform(0.88, 1.12, c_n), dtype=dt, device=dev)
    cast = torch.tensor(rng.normal(1.0, 0.04, (c_n, 3)), dtype=dt, device=dev)
    vs = torch.linspace(-1, 1, h, dtype=dt, device=dev)[:, None]
    us = torch.linspace(-1, 1, w, dtype=dt, device=dev)[None, :]
    vignette = 1.0 - rng.uniform(0.05, 0.3) * (us ** 2 + vs ** 2) / 2
    gc = (gain[:, None] * cast)[:, :, None, None]  # (C, 3, 1, 1)
    img.mul_(gc * vignette)
    # sensor noise: luminance grain shared by the channels (colour comes from the casts)
    sigma = rng.uniform(0.005, 0.03)
    img.add_(torch.randn((c_n, 1, h, w), generator=gen, dtype=dt).to(dev), alpha=sigma)


def render_views(frame: MapFrame, rig: CameraRig, canvas: Canvas, *, classes: ClassTable = DEFAULT_CLASSES,
                 seed: int = 0, occluders: bool = True, num_occluders: int | None = None,
                 noise: bool = True, relief: float = 0.0, appearance: Appearance | None = None) -> dict:
    """Synthetic camera images of a frame's map, painted road plus distractions.

    Args:
        frame: the frame (its ``gt`` elements are painted).
        rig: the ``C`` cameras (their dtype and device are used).
        canvas: the BEV canvas of the painted texture (its resolution is the texture's).
        classes: the class table of the frame's class ids.
        seed: drives painting, occluder placement and photometry.
        occluders: add vehicle-like boxes.
        num_occluders: number of boxes (default 2 to 6 by seed).
        noise: add per-camera exposure, colour cast, vignetting and sensor noise.
        relief: strength of a non-flat ground (:meth:`GroundRelief.from_seed` of ``seed``:
            grades, hills, crown); the map is draped on it and the boxes stand on it. 0: flat.
        appearance: the roadside world and weather (:class:`~geomap.bev.scene.Appearance`:
            poles, facades, vegetation, lighting, fog, wet road, texture variation; drawn by
            :func:`~geomap.bev.world.draw_world` before the photometry). ``None`` or all off:
            the plain views.

    Returns:
        dict with ``images`` ``(C, 3, h, w)`` in ``[0, 1]``; ``bev_texture`` ``(3, H, W)`` (the
        painted ground, :func:`paint_bev`); ``ground`` ``(C, 3, h, w)`` the plain
        :func:`~geomap.bev.lift.render_ground` of it; ``ground_mask`` ``(C, 1, h, w)`` bool,
        pixels showing the canvas ground unoccluded; ``occluder_mask`` ``(C, 1, h, w)`` bool;
        ``occluders`` ``(K, 6)`` boxes of :func:`place_occluders`; ``relief`` the
        :class:`GroundRelief` (flat when ``relief=0``); ``depth`` ``(C, 1, h, w)`` camera depth
        of the surface each pixel shows (``inf``: sky). With an ``appearance`` that adds objects
        also ``poles``, ``facades``, ``vegetation``, ``sidewalks``, ``shadows`` and ``sun``
        (:func:`~geomap.bev.world.draw_world`); its objects count in ``occluder_mask``. With
        ``appearance.facades`` the sidewalks are paved and raised
        (:func:`~geomap.bev.world.prepare_ground`: ``relief`` is then a
        :class:`~geomap.bev.relief.RaisedGround`); with ``appearance.lighting > 0`` the facades,
        boxes and poles cast shadows on the ground texture.

    Example:
        >>> from geomap.data import MapElement
        >>> f = MapFrame(gt=[MapElement(0, [[1.75, -30], [1.75, 30]])])
        >>> out = render_views(f, CameraRig.nuscenes((32, 56)), Canvas(), seed=0, num_occluders=2)
        >>> out["occluders"].shape, out["ground_mask"].shape
        (torch.Size([2, 6]), torch.Size([6, 1, 32, 56]))
    """
    check_frame_args(frame, canvas, classes)
    if not isinstance(rig, CameraRig):
        raise TypeError(f"rig: expected a CameraRig, got {type(rig).__name__}")
    seed = _check_seed(seed)
    if appearance is None:
        appearance = Appearance()
    if not isinstance(appearance, Appearance):
        raise TypeError(f"appearance: expected an Appearance or None, got {type(appearance).__name__}")
    rng = np.random.default_rng(seed + 104729)
    tex = paint_bev(frame, canvas, classes=classes, seed=seed, dtype=rig.dtype, device=rig.device)
    surface = GroundRelief.from_seed(seed, relief)
    boxes = (place_occluders(frame, canvas, classes=classes, seed=seed, count=num_occluders) if occluders
             else torch.zeros(0, 6, dtype=torch.float64))
    tex, surface, scene = world.prepare_ground(tex, surface, frame, canvas, boxes, appearance, classes=classes,
                                               seed=seed)
    ground, on_canvas, rays, t_ground, xy = _ground_views(tex, rig, canvas, surface, relief > 0 or
                                                          bool(scene["sidewalks"]))
    img, horizon = _sky_and_haze(rng, tex, ground, on_canvas, rays, t_ground)
    sun = world.sample_light(seed, appearance.lighting)[0] if appearance.lighting > 0 else None
    occ, depth = _draw_occluders(img, boxes, rng, rig, surface, rays, t_ground, xy, sun)
    extra = (world.draw_world(img, depth, occ, scene, rig, surface, rays, horizon, appearance, seed=seed)
             if appearance.enabled else {})
    if noise:
        _photometry(img, rng, seed)
    img = img.clamp_(0, 1)
    return {"images": img, "bev_texture": tex, "ground": ground,
            "ground_mask": (on_canvas & ~occ)[:, None], "occluder_mask": occ[:, None], "occluders": boxes,
            "relief": surface, "depth": depth[:, None], **extra}
