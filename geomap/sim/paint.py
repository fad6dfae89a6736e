"""The painted ground of a synthetic world: asphalt, lane paint, curbs, crossings, paving, stains, shadows.

:func:`paint_bev` paints a BEV ground texture from the frame's map elements (OpenCV on the
canvas grid): asphalt with low- and high-frequency noise and repair patches; lane paint solid,
double or dashed, white or yellow (``frame.meta["divider_style"]`` / ``["divider_colour"]``
of the synthetic world when present, else drawn by seed); curbs along boundaries; zebra
stripes inside crossings; worn paint. Colours, widths, dash lengths and wear vary with ``seed``.
:func:`pave_sidewalks`, :func:`vary_texture` and :func:`cast_shadows` are the further passes
that :func:`~geomap.sim.make_scene` applies for an :class:`~geomap.sim.Appearance`.

>>> from geomap.data import MapElement, MapFrame
>>> tex = paint_bev(MapFrame(gt=[MapElement(0, [[0, -30], [0, 30]])]), Canvas(), seed=0)
>>> tex.shape, tex.dtype
(torch.Size([3, 256, 128]), torch.float32)
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas
from ._common import SHIFT, check_frame_args, check_seed, cv_pts, dashes, meta_list, offset, smooth_noise

__all__ = ["paint_bev", "sidewalk_labels", "pave_sidewalks", "vary_texture", "cast_shadows", "TEXTURE_SEED",
           "AMBIENT"]

_WHITE = np.array([0.92, 0.92, 0.90])
_YELLOW = np.array([0.93, 0.76, 0.18])
TEXTURE_SEED = 86028122  # seed offset of the texture variation (the paving's is one more)
AMBIENT = 0.45  # the share of an object's light that is not direct sun (its Lambert floor)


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
    shade = (smooth_noise(rng, h, w, max(2.0, 4.0 / mpp), rng.uniform(0.015, 0.05))
             + smooth_noise(rng, h, w, max(1.5, 0.5 / mpp), rng.uniform(0.005, 0.02))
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
        self.alpha = np.clip(1.0 - wear * (0.5 + smooth_noise(rng, h, w, max(1.5, 0.6 / mpp), 0.5))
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
        pts = [cv_pts(self.canvas, p) for p in polylines if len(p) >= 2]
        if pts:
            cv2.polylines(m, pts, False, 255, max(1, int(round(width_m / self.mpp))), cv2.LINE_AA, SHIFT)
        return m.astype(np.float32) / 255.0

    def divider(self, img, points, style, colour):
        """Lane paint: solid, double solid or dashed (style and colour drawn by seed when None)."""
        rng = self.rng
        style = style or str(rng.choice(["solid", "dashed", "dashed"]))
        colour = colour or str(rng.choice(["white", "white", "yellow"]))
        colour = self.yellow if colour == "yellow" else self.white
        if style == "double_solid":
            pieces = [offset(points, 0.15), offset(points, -0.15)]
        elif style == "dashed":
            pieces = dashes(points, self.dash, self.gap, rng.uniform(0, self.dash + self.gap))
        else:
            pieces = [points]
        _blend(img, self.line_mask(pieces, self.width), colour, self.alpha)

    def area(self, img, points, zebra):
        """A polygon: zebra stripes across its long axis (principal axis of its ring) when
        ``zebra``, else a translucent tinted area."""
        rng = self.rng
        m = np.zeros(self.size, np.uint8)
        cv2.fillPoly(m, [cv_pts(self.canvas, points)], 255, cv2.LINE_AA, SHIFT)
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
    rng = np.random.default_rng(check_seed(seed))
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



def vary_texture(tex: torch.Tensor, seed: int, strength: float) -> torch.Tensor:
    """A ground texture ``(3, H, W)`` with a per-sample tint and large stains (``strength`` 0: itself).

    Example:
        >>> t = torch.full((3, 16, 8), 0.5)
        >>> bool(torch.equal(vary_texture(t, 0, 0.0), t)), bool((vary_texture(t, 0, 1.0) - t).abs().max() > 0.01)
        (True, True)
    """
    if strength <= 0:
        return tex
    rng = np.random.default_rng(int(seed) + TEXTURE_SEED)
    _, h, w = tex.shape
    stain = smooth_noise(rng, h, w, max(2.0, h / 6), 0.25 * strength)
    tint = rng.normal(0.0, 0.04 * strength, 3)
    gain = torch.as_tensor(1.0 + stain, dtype=tex.dtype, device=tex.device)[None]
    return (tex * gain + torch.as_tensor(tint, dtype=tex.dtype, device=tex.device)[:, None, None]).clamp_(0, 1)


def sidewalk_labels(polygons: list, canvas: Canvas) -> np.ndarray:
    """Rasterise sidewalk pieces: ``(H, W)`` int32, ``k + 1`` at the pixel centres inside piece
    ``k`` (the last piece wins where they overlap), 0 elsewhere; no anti-aliasing.

    Args:
        polygons: convex ``(P, 2)`` pieces in metres (:func:`~geomap.sim.placement.place_sidewalks`).
        canvas: the BEV raster.

    Example:
        >>> sq = np.array([[0.0, 0.0], [15.0, 0.0], [15.0, 30.0], [0.0, 30.0]])
        >>> sidewalk_labels([sq], Canvas(height=4, width=4)).tolist()  # 7.5 m pixels
        [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 1], [0, 0, 1, 1]]
    """
    labels = np.zeros(canvas.size, np.int32)
    for k, poly in enumerate(polygons):
        poly = np.asarray(poly, np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
            raise ValueError(f"polygons[{k}]: expected a (P >= 3, 2) array, got shape {poly.shape}")
        cv2.fillConvexPoly(labels, cv_pts(canvas, poly), k + 1, cv2.LINE_8, SHIFT)
    return labels


def _piece_frames(polygons):
    """Per piece an origin on the boundary, the boundary direction and whether it is a corner fan."""
    origin = np.array([p[0] for p in polygons], np.float64).reshape(-1, 2)
    edge = np.array([p[1] - p[0] for p in polygons], np.float64).reshape(-1, 2)
    edge /= np.maximum(np.linalg.norm(edge, axis=1, keepdims=True), 1e-12)
    fan = np.array([len(p) == 3 for p in polygons], bool)
    edge[fan] = np.stack([edge[fan, 1], -edge[fan, 0]], 1)  # a fan's first edge is a normal
    return origin, edge, fan


def pave_sidewalks(tex: torch.Tensor, polygons: list, canvas: Canvas, seed: int, labels=None) -> torch.Tensor:
    """Concrete paving on the sidewalks of a BEV texture ``(3, H, W)`` (a new tensor).

    Square slabs (0.9 to 1.6 m, along the boundary) of a light concrete grey, each slab's tone
    varied, with dark joints; the first 0.2 m from the boundary keep the painted curb stone.

    Args:
        tex: the ground texture on ``canvas``.
        polygons: the sidewalk pieces (:func:`~geomap.sim.placement.place_sidewalks`).
        canvas: the texture's canvas.
        seed: the sample seed (colour, slab size).
        labels: :func:`sidewalk_labels` of the pieces when already computed.

    Example:
        >>> sq = np.array([[5.0, -30.0], [5.0, 30.0], [9.0, 30.0], [9.0, -30.0]])
        >>> t = pave_sidewalks(torch.full((3, 64, 32), 0.3), [sq], Canvas(height=64, width=32), 0)
        >>> bool(t[:, :, 22].mean() > 0.4), bool((t[:, :, :20] == 0.3).all())  # x = 7.0 m paved
        (True, True)
    """
    labels = sidewalk_labels(polygons, canvas) if labels is None else labels
    inside = labels > 0
    if not inside.any():
        return tex
    rng = np.random.default_rng(int(seed) + TEXTURE_SEED + 1)
    base = np.clip(rng.uniform(0.52, 0.68) + rng.normal(0.0, 0.015, 3), 0, 1)
    slab = rng.uniform(0.9, 1.6)
    origin, along, fan = _piece_frames(polygons)
    k = labels[inside] - 1
    rel = canvas.pixel_centres(torch.float64).numpy()[inside] - origin[k]
    s = (rel * along[k]).sum(1)
    r = rel[:, 1] * along[k, 0] - rel[:, 0] * along[k, 1]
    gi, gj = np.floor(s / slab), np.floor(r / slab)
    tone = 1.0 + 0.08 * (np.modf(np.abs(np.sin(gi * 12.9898 + gj * 78.233 + seed % 1000) * 43758.5453))[0] - 0.5)
    fs, fr = s / slab - gi, r / slab - gj
    joint = np.minimum(np.minimum(fs, 1 - fs), np.minimum(fr, 1 - fr)) * slab
    mpp = float(np.mean(canvas.metres_per_pixel))
    shade = tone * (1.0 - 0.35 * min(1.0, 0.15 / mpp) * np.clip(1.0 - joint / mpp, 0.0, 1.0))  # ~5 cm joints
    curb = np.where(fan[k], np.hypot(rel[:, 0], rel[:, 1]), np.abs(r)) < 0.2
    out = tex.clone()
    rows, cols = np.nonzero(inside)
    keep = ~curb
    paving = torch.as_tensor((base[:, None] * shade[None, keep]), dtype=tex.dtype, device=tex.device)
    out[:, torch.as_tensor(rows[keep]), torch.as_tensor(cols[keep])] = paving.clamp_(0, 1)
    return out


def cast_shadows(tex: torch.Tensor, polygons: list, canvas: Canvas, sun) -> torch.Tensor:
    """Darken a BEV texture ``(3, H, W)`` inside shadow polygons (a new tensor).

    Shaded like the objects (:func:`~geomap.sim.raycast.draw_world`): the lit ground gets ``0.45 + 0.55 sun_z`` of
    the light, the shadow only the ambient 0.45, so a shadowed texel keeps
    ``0.45 / (0.45 + 0.55 sun_z)`` of its colour (anti-aliased edges, overlaps darken once).

    Args:
        tex: the ground texture on ``canvas``.
        polygons: convex ``(P, 2)`` shadow polygons in metres (:func:`shadow_polygons`).
        canvas: the texture's canvas.
        sun: ``(3,)`` unit direction towards the sun.

    Example:
        >>> sun = np.array([0.0, 0.6, 0.8])
        >>> sq = np.array([[0.0, 0.0], [15.0, 0.0], [15.0, 30.0], [0.0, 30.0]])
        >>> t = cast_shadows(torch.ones(3, 4, 4), [sq], Canvas(height=4, width=4), sun)
        >>> round(float(t[0, 3, 3]), 4), float(t[0, 0, 0]), round(0.45 / (0.45 + 0.55 * 0.8), 4)
        (0.5056, 1.0, 0.5056)
    """
    if not polygons:
        return tex
    mask = np.zeros(canvas.size, np.uint8)
    for poly in polygons:
        cv2.fillConvexPoly(mask, cv_pts(canvas, poly), 255, cv2.LINE_AA, SHIFT)
    keep = AMBIENT / (AMBIENT + (1.0 - AMBIENT) * float(sun[2]))
    dark = torch.as_tensor(mask.astype(np.float32) / 255.0, dtype=tex.dtype, device=tex.device)
    return tex * (1.0 - (1.0 - keep) * dark)

