"""geomap.render.soft against the dense reference: values, gradients, degenerate cases, errors."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.classes import ClassTable
from geomap.render import reference as ref
from geomap.render import render_elements, soft_polygon, soft_polyline

F64 = torch.float64
CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def random_walk(gen, n, p, step, size, dtype=F64, margin=0.0):
    h, w = size
    start = torch.rand(n, 1, 2, generator=gen, dtype=dtype) * torch.tensor([w + 2 * margin, h + 2 * margin], dtype=dtype) - margin
    ang = torch.rand(n, 1, 1, generator=gen, dtype=dtype) * 2 * math.pi
    ang = ang + torch.cumsum(torch.randn(n, p, 1, generator=gen, dtype=dtype) * 0.6, 1)
    steps = torch.cat([torch.cos(ang), torch.sin(ang)], -1) * step
    return start + torch.cumsum(steps, 1) - steps[:, :1]


def random_rings(gen, n, p, size, dtype=F64, radius=(3.0, 9.0), jitter=0.6):
    """Star-shaped rings with radial noise: concave for large jitter."""
    h, w = size
    c = torch.rand(n, 1, 2, generator=gen, dtype=dtype) * torch.tensor([w, h], dtype=dtype)
    ang = torch.linspace(0, 2 * math.pi, p + 1, dtype=dtype)[:-1]
    ang = ang + torch.rand(n, p, generator=gen, dtype=dtype) * (2 * math.pi / p) * 0.5
    r = radius[0] + (radius[1] - radius[0]) * torch.rand(n, 1, generator=gen, dtype=dtype)
    r = r * (1 - jitter * torch.rand(n, p, generator=gen, dtype=dtype))
    return c + torch.stack([torch.cos(ang), torch.sin(ang)], -1) * r[..., None]


def grads(out, pts, weight):
    (g,) = torch.autograd.grad((out * weight).sum(), pts, retain_graph=True)
    return g


def compare(fast, dense, pts, gen, atol=1e-6, rtol=1e-4, dense_pts=None):
    """Values and gradients of ``fast`` against ``dense`` (of ``dense_pts``, default ``pts``);
    a float32 ``fast`` is held to float32 rounding against a float64 ``dense``."""
    dense_pts = pts if dense_pts is None else dense_pts
    single = fast.dtype == torch.float32
    torch.testing.assert_close(fast.to(dense.dtype), dense, atol=3e-5 if single else atol, rtol=0)
    weight = torch.rand(fast.shape, generator=gen, dtype=dense.dtype).to(dense.device)
    ga, gb = grads(fast, pts, weight.to(fast.dtype)), grads(dense, dense_pts, weight)
    scale = max(1.0, float(gb.abs().max()))
    torch.testing.assert_close(ga.to(gb.dtype), gb, rtol=1e-3 if single else rtol, atol=(1e-4 if single else 1e-9) * scale)


def on(pts, device, dtype=F64):
    """``pts`` (float64, CPU) as the leaf the renderer gets and the float64 leaf of the reference."""
    return pts.to(device, dtype).requires_grad_(True), pts.to(device).requires_grad_(True)


# ----------------------------------------------------------------------------------------
# exactness against the dense reference
# ----------------------------------------------------------------------------------------
CASES = [  # (seed, size, n, p, step, margin)
    (0, (37, 29), 6, 7, 5.0, 0.0),
    (1, (23, 41), 5, 12, 3.0, 10.0),   # off-canvas starts
    (2, (17, 17), 8, 3, 9.0, 25.0),    # mostly off-canvas
    (3, (50, 31), 4, 20, 2.0, 0.0),
    (4, (7, 13), 5, 5, 4.0, 3.0),      # tiny canvas
]


@pytest.mark.parametrize("squared", [True, False])
@pytest.mark.parametrize("case", CASES)
def test_polyline_matches_reference(case, squared, device, dtype):
    seed, size, n, p, step, margin = case
    gen = torch.Generator().manual_seed(seed)
    pts, pts64 = on(random_walk(gen, n, p, step, size, margin=margin), device, dtype)
    tau = 2.0 if squared else 1.1
    compare(soft_polyline(pts, size, tau, squared=squared), ref.soft_polyline(pts64, size, tau, squared=squared),
            pts, gen, dense_pts=pts64)


@pytest.mark.parametrize("squared", [True, False])
@pytest.mark.parametrize("case", CASES)
def test_polygon_matches_reference(case, squared, device, dtype):
    seed, size, n, p, _, _ = case
    gen = torch.Generator().manual_seed(100 + seed)
    pts, pts64 = on(random_rings(gen, n, max(p, 3), size, jitter=0.7), device, dtype)
    tau = 4.0 if squared else 1.7
    compare(soft_polygon(pts, size, tau, squared=squared), ref.soft_polygon(pts64, size, tau, squared=squared),
            pts, gen, dense_pts=pts64)


@pytest.mark.parametrize("polygon", [False, True])
def test_padding_matches_reference_and_gets_zero_gradient(polygon):
    gen = torch.Generator().manual_seed(7)
    size = (31, 26)
    pts = (random_rings(gen, 7, 9, size) if polygon else random_walk(gen, 7, 9, 4.0, size))
    pts[:, 6:] = 1e4 * torch.randn(7, 3, 2, generator=gen, dtype=F64)  # padding: garbage, far away
    pts.requires_grad_(True)
    lengths = torch.tensor([9, 6, 3, 2, 1, 0, 5])
    fn = soft_polygon if polygon else soft_polyline
    tau = 4.0 if polygon else 2.0
    fast = fn(pts, size, lengths=lengths)
    dense = ref.dense_render(pts, size, tau, polygon, lengths)
    compare(fast, dense, pts, gen)
    g = grads(fast, pts, torch.rand(fast.shape, generator=gen, dtype=F64))
    for k, length in enumerate(lengths.tolist()):
        assert torch.equal(g[k, length:], torch.zeros_like(g[k, length:]))
    assert torch.equal(fast[5], torch.zeros(size, dtype=F64))  # 0 points: all zeros


def test_self_intersecting_and_concave_rings_match_reference():
    gen = torch.Generator().manual_seed(11)
    size = (40, 36)
    star = torch.stack([torch.tensor([18 + 14 * math.sin(4 * math.pi * k / 5), 20 + 14 * math.cos(4 * math.pi * k / 5)])
                        for k in range(5)]).to(F64)
    bowtie = torch.tensor([[3.3, 3.1], [15.2, 13.7], [15.1, 3.4], [3.2, 13.9], [3.3, 3.1]], dtype=F64)[:5]
    concave = random_rings(gen, 1, 5, size, jitter=0.9)[0]
    pts = torch.stack([torch.cat([star, star[:0]]), bowtie, concave]).requires_grad_(True)
    compare(soft_polygon(pts, size), ref.dense_render(pts, size, 4.0, True), pts, gen)
    # even-odd: the pentagram's centre is outside
    assert float(soft_polygon(star, size)[20, 18]) < 0.05  # 4.3 px inside the inner pentagon


def test_zero_length_segments_match_reference():
    gen = torch.Generator().manual_seed(5)
    size = (29, 33)
    for polygon in (False, True):
        base = (random_rings(gen, 4, 6, size) if polygon else random_walk(gen, 4, 6, 5.0, size)).requires_grad_(True)
        idx = torch.tensor([0, 1, 1, 2, 3, 3, 3, 4, 5, 0 if polygon else 5])
        pts = base[:, idx]  # repeated points: zero-length segments; gradients summed on base
        fn = soft_polygon if polygon else soft_polyline
        fast = fn(pts, size)
        dense = ref.dense_render(pts, size, 4.0 if polygon else 2.0, polygon)
        compare(fast, dense, base, gen)
        assert torch.isfinite(grads(fast, base, torch.ones_like(fast))).all()


@pytest.mark.parametrize("squared", [True, False])
def test_render_elements_matches_reference(squared, device):
    gen = torch.Generator().manual_seed(3)
    size = (44, 27)
    lines = random_walk(gen, 4, 8, 4.0, size, margin=5.0)
    rings = random_rings(gen, 3, 8, size)
    pts = torch.cat([lines[:2], rings[:2], lines[2:], rings[2:]]).to(device).requires_grad_(True)
    labels = torch.tensor([0, 2, 1, 1, 2, 0, 1], device=device)
    lengths = torch.tensor([8, 5, 8, 4, 1, 8, 2], device=device)
    tl, tp = (2.0, 4.0) if squared else (0.9, 1.6)
    kw = dict(lengths=lengths, squared=squared, tau_line=tl, tau_polygon=tp)
    fast = render_elements(pts, labels, size, **kw)
    compare(fast, ref.render_elements(pts, labels, size, **kw), pts, gen)
    # the same as the single-geometry renderers
    torch.testing.assert_close(fast[2:4], soft_polygon(pts[2:4], size, tp, lengths=lengths[2:4], squared=squared))
    torch.testing.assert_close(fast[:2], soft_polyline(pts[:2], size, tl, lengths=lengths[:2], squared=squared))


def test_render_elements_extended_table():
    table = ClassTable({0: ("divider", "line"), 5: ("carpark", "polygon")})
    sq = torch.tensor([[[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]]] * 2, dtype=F64)
    out = render_elements(sq, torch.tensor([5, 0]), (10, 10), classes=table)
    torch.testing.assert_close(out[0], soft_polygon(sq[0], (10, 10)))
    torch.testing.assert_close(out[1], soft_polyline(sq[1], (10, 10)))


# ----------------------------------------------------------------------------------------
# hand-computed cases and degenerate inputs
# ----------------------------------------------------------------------------------------
def test_hand_computed_values():
    # horizontal segment y = 1.5 from x = 1 to 6: pixel (1, 3) is on it, pixel (0, 3) is 1 px away
    m = soft_polyline(torch.tensor([[1.0, 1.5], [6.0, 1.5]], dtype=F64), (3, 8))
    assert float(m[1, 3]) == pytest.approx(1.0, abs=1e-15)
    assert float(m[0, 3]) == pytest.approx(math.exp(-1 / 2), abs=1e-15)
    # beyond the end: pixel (1, 7) centre (7.5, 1.5) is 1.5 px from (6, 1.5)
    assert float(m[1, 7]) == pytest.approx(math.exp(-2.25 / 2), abs=1e-15)
    # Euclidean distance
    m = soft_polyline(torch.tensor([[1.0, 1.5], [6.0, 1.5]], dtype=F64), (3, 8), tau=0.5, squared=False)
    assert float(m[1, 7]) == pytest.approx(math.exp(-1.5 / 0.5), abs=1e-15)
    # polygon: square [2, 8]^2, pixel (5, 5) inside 2.5 px from the edge, (0, 0) outside
    sq = torch.tensor([[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]], dtype=F64)
    m = soft_polygon(sq, (10, 10))
    assert float(m[5, 5]) == pytest.approx(1 / (1 + math.exp(-6.25 / 4)), abs=1e-15)
    assert float(m[0, 0]) == pytest.approx(1 / (1 + math.exp(4.5 / 4)), abs=1e-15)
    # far from the boundary: exactly 1 inside, exactly 0 outside
    big = torch.tensor([[5.0, 5.0], [95.0, 5.0], [95.0, 95.0], [5.0, 95.0]], dtype=F64)
    m = soft_polygon(big, (120, 120))
    assert float(m[50, 50]) == 1.0 and float(m[0, 119]) == 0.0 and float(m[119, 0]) == 0.0


def test_single_point_line_is_a_dot():
    x, y = 3.2, 4.7
    m = soft_polyline(torch.tensor([[x, y]], dtype=F64), (9, 8))
    i, j = torch.meshgrid(torch.arange(9, dtype=F64), torch.arange(8, dtype=F64), indexing="ij")
    expect = torch.exp(-((j + 0.5 - x) ** 2 + (i + 0.5 - y) ** 2) / 2.0)
    torch.testing.assert_close(m, expect, atol=1e-12, rtol=0)


@pytest.mark.parametrize("ring", [
    [[3.0, 3.0]],                                   # one point
    [[3.0, 3.0], [9.0, 7.0]],                       # two points
    [[3.0, 3.0], [9.0, 7.0], [3.0, 3.0]],           # two distinct points
    [[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]],           # collinear: zero area
    [[2.0, 2.0], [8.0, 2.0], [8.0, 2.0], [2.0, 2.0]],
])
def test_degenerate_polygon_has_nothing_inside(ring):
    pts = torch.tensor(ring, dtype=F64, requires_grad=True)
    m = soft_polygon(pts, (12, 11))
    top = float(m.detach().max())
    assert 0.3 < top <= 0.5  # a soft edge, never inside
    torch.testing.assert_close(m, ref.dense_render(pts[None], (12, 11), 4.0, True)[0], atol=1e-12, rtol=0)
    (g,) = torch.autograd.grad(m.sum(), pts)
    assert torch.isfinite(g).all()


def test_far_off_canvas_points():
    pts = torch.tensor([[[-1e6, -1e6], [1e6, 1e6]], [[-5e7, 3.0], [-4e7, 3.0]]], dtype=F64, requires_grad=True)
    m = soft_polyline(pts, (16, 16))
    # the first crosses the canvas diagonally; pixel (i, i) centres lie on it
    assert float(m[0, 7, 7].detach()) == pytest.approx(1.0, abs=1e-9)
    assert float(m[1].detach().abs().max()) == 0.0
    (g,) = torch.autograd.grad(m.sum(), pts)
    assert torch.isfinite(g).all()
    ring = torch.tensor([[-1e5, -1e5], [1e5, -1e5], [1e5, 1e5], [-1e5, 1e5]], dtype=F64)
    assert torch.equal(soft_polygon(ring, (8, 8)), torch.ones(8, 8, dtype=F64))


# elements far off the canvas (20 x 16): (points, polygon); every coordinate is exact in float32
FAR = [
    ([[-3e8, 5.3], [3e8, 5.3]], False),                      # a line across, ends at +-3e8 px
    ([[-3e8, 7.5], [2e8, 7.5], [2e8, 7.5]], False),          # ... ending in a repeated point
    ([[3.7, -1e9], [3.7, 1e9]], False),                      # vertical
    ([[-1e9, -50.0], [50.0, -1e9], [8.0, 8.0]], False),      # a segment missing the canvas, then one into it
    ([[-3e8, 2.0], [3e8, 2.0], [3e8, 9.25], [-3e8, 9.25]], True),  # no exact tie between its edges
    ([[-1e9, 6.0], [12.0, 1.5], [13.0, 14.0]], True),       # one vertex far left
    ([[6.0, -1e9], [11.0, 3e8], [14.0, 3e8], [13.0, 7.0]], True),
]


@pytest.mark.parametrize("case", range(len(FAR)))
def test_far_coordinates_match_the_float64_reference(case, device, dtype):
    """Far segments are clipped exactly before the working-dtype arithmetic: float32 with ends
    at 1e9 px renders right (values and gradients), as float64 does."""
    points, polygon = FAR[case]
    size = (16, 20)
    pts, pts64 = on(torch.tensor(points, dtype=torch.float32).double(), device, dtype)
    fast = (soft_polygon if polygon else soft_polyline)(pts, size)
    dense = (ref.soft_polygon if polygon else ref.soft_polyline)(pts64, size)
    assert float(dense.detach().max()) > 0.5  # the element does reach the canvas
    compare(fast, dense, pts, torch.Generator().manual_seed(case), dense_pts=pts64)


@pytest.mark.parametrize("dtype_limit", [(torch.float32, 3e38), (F64, 1e300)])
def test_coordinates_at_the_dtype_limit_render_like_their_near_part(dtype_limit, device):
    """Ends near the largest finite value: the pixels are those of the same line (or ring) with
    ends at 1e4 px (values only: the reference cannot resolve such coordinates itself)."""
    dtype, big = dtype_limit
    size = (16, 20)
    cases = [  # (far points, the same element with near ends)
        ([[-big, 5.3], [big, 5.3]], [[-1e4, 5.3], [1e4, 5.3]], False),
        ([[-big, -big], [big, big]], [[-1e4, -1e4], [1e4, 1e4]], False),
        ([[-big, 2.0], [big, 2.0], [big, 9.0], [-big, 9.0]], [[-1e4, 2.0], [1e4, 2.0], [1e4, 9.0], [-1e4, 9.0]], True),
    ]
    for far, near, polygon in cases:
        fn = soft_polygon if polygon else soft_polyline
        got = fn(torch.tensor(far, dtype=dtype, device=device), size)
        want = (ref.soft_polygon if polygon else ref.soft_polyline)(torch.tensor(near, dtype=F64, device=device), size)
        torch.testing.assert_close(got.double(), want, atol=3e-5 if dtype == torch.float32 else 1e-9, rtol=0)


def test_tie_goes_to_the_smaller_segment_index():
    # pixel (5, 5), centre (5.5, 5.5), is 2 px from segment 0 (y = 3.5) and segment 2 (y = 7.5)
    pts = torch.tensor([[1.0, 3.5], [10.0, 3.5], [10.0, 7.5], [1.0, 7.5]], dtype=F64, requires_grad=True)
    m = soft_polyline(pts, (12, 12))
    (g,) = torch.autograd.grad(m[5, 5], pts)
    assert torch.equal(g[2:], torch.zeros_like(g[2:]))
    # R = exp(-(5.5 - y)^2 / 2): dR/dy = R (5.5 - y) = 2 e^-2, split (1 - t, t) with t = 0.5
    expect = math.exp(-2.0)
    torch.testing.assert_close(g[:2], torch.tensor([[0.0, expect], [0.0, expect]], dtype=F64), atol=1e-12, rtol=0)


def test_empty_batch_and_shapes():
    assert soft_polyline(torch.zeros(0, 5, 2), (6, 7)).shape == (0, 6, 7)
    assert soft_polygon(torch.zeros(2, 0, 4, 2), (6, 7)).shape == (2, 0, 6, 7)
    assert render_elements(torch.zeros(0, 3, 2), torch.zeros(0, dtype=torch.long), (4, 5)).shape == (0, 4, 5)
    assert torch.equal(soft_polyline(torch.zeros(3, 0, 2), (4, 5)), torch.zeros(3, 4, 5))
    gen = torch.Generator().manual_seed(0)
    pts = random_walk(gen, 6, 5, 3.0, (14, 9))
    batched = soft_polyline(pts.reshape(2, 3, 5, 2), (14, 9), lengths=torch.tensor([[5, 4, 3], [2, 1, 0]]))
    assert batched.shape == (2, 3, 14, 9)
    flat = soft_polyline(pts, (14, 9), lengths=torch.tensor([5, 4, 3, 2, 1, 0]))
    torch.testing.assert_close(batched.reshape(6, 14, 9), flat)
    single = torch.stack([soft_polyline(pts[k, :l], (14, 9)) if l else torch.zeros(14, 9, dtype=F64)
                          for k, l in enumerate([5, 4, 3, 2, 1, 0])])
    torch.testing.assert_close(flat, single)


@pytest.mark.parametrize("fn", [soft_polyline, soft_polygon])
def test_dtypes_float32_matches_float64(fn):
    gen = torch.Generator().manual_seed(9)
    pts = random_rings(gen, 5, 8, (33, 20))
    m64 = fn(pts, (33, 20))
    m32 = fn(pts.float(), (33, 20))
    assert m32.dtype == torch.float32 and m64.dtype == F64
    torch.testing.assert_close(m32.double(), m64, atol=2e-5, rtol=0)
    p32 = pts.float().requires_grad_(True)
    p64 = pts.clone().requires_grad_(True)
    g32 = grads(fn(p32, (33, 20)), p32, 1.0)
    g64 = grads(fn(p64, (33, 20)), p64, 1.0)
    torch.testing.assert_close(g32.double(), g64, atol=1e-3 * float(g64.abs().max()), rtol=1e-3)


def test_values_are_in_unit_interval_and_finite():
    gen = torch.Generator().manual_seed(4)
    pts = random_rings(gen, 10, 6, (25, 25), jitter=0.95) * 1.5 - 5
    for m in (soft_polyline(pts, (25, 25)), soft_polygon(pts, (25, 25)), soft_polygon(pts, (25, 25), squared=False)):
        assert torch.isfinite(m).all() and float(m.min()) >= 0 and float(m.max()) <= 1


# ----------------------------------------------------------------------------------------
# gradients: gradcheck, dice loss, the public kernel's defect
# ----------------------------------------------------------------------------------------
def test_gradcheck_polyline():
    pts = torch.tensor([[[1.31, 1.17], [6.73, 2.21], [5.12, 7.43]], [[2.2, 5.9], [2.61, 1.4], [7.3, 6.1]]],
                       dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: soft_polyline(x, (9, 8)), (pts,))
    assert torch.autograd.gradcheck(lambda x: soft_polyline(x, (9, 8), tau=0.8, squared=False), (pts,))


def test_gradcheck_polygon():
    pts = torch.tensor([[1.31, 1.17], [6.73, 2.21], [5.12, 7.43], [2.21, 5.93], [3.4, 3.6]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: soft_polygon(x, (9, 8)), (pts,))
    assert torch.autograd.gradcheck(lambda x: soft_polygon(x, (9, 8), tau=1.3, squared=False), (pts,))


def test_gradcheck_render_elements():
    pts = torch.tensor([[[1.31, 1.17], [6.73, 2.21], [5.12, 7.43]], [[2.2, 5.9], [2.61, 1.4], [7.3, 6.1]],
                        [[0.7, 0.3], [4.1, 8.2], [8.3, 3.9]]], dtype=F64, requires_grad=True)
    labels = torch.tensor([1, 0, 2])
    lengths = torch.tensor([3, 3, 2])
    assert torch.autograd.gradcheck(lambda x: render_elements(x, labels, (9, 8), lengths=lengths), (pts,))


def dice_loss(p, g):
    return 1 - (2 * (p * g).sum() + 1) / (p.sum() + g.sum() + 1)


@pytest.mark.parametrize("polygon", [False, True])
def test_dice_loss_gradient_matches_finite_differences(polygon):
    gen = torch.Generator().manual_seed(21)
    size = (24, 19)
    fn = soft_polygon if polygon else soft_polyline
    target = fn(random_rings(gen, 1, 6, size)[0], size)
    pred = (random_rings(gen, 1, 6, size)[0] if polygon else random_walk(gen, 1, 6, 3.0, size)[0]).requires_grad_(True)
    (g,) = torch.autograd.grad(dice_loss(fn(pred, size), target), pred)
    eps = 1e-6
    fd = torch.zeros_like(pred)
    with torch.no_grad():
        for idx in range(pred.numel()):
            d = torch.zeros_like(pred).view(-1)
            d[idx] = eps
            d = d.view_as(pred)
            fd.view(-1)[idx] = (dice_loss(fn(pred + d, size), target) - dice_loss(fn(pred - d, size), target)) / (2 * eps)
    torch.testing.assert_close(g, fd, rtol=1e-4, atol=1e-7)
    assert float(g.abs().max()) > 1e-4  # a real signal, not a vanishing one


def public_kernel_line_backward(pts, size, tau, weight):
    """The public MapVR kernel's backward for lines: dR/dD = sign(R >= 0.5) * R (1 - R) / tau."""
    pix = ref.pixel_centres(size, pts.dtype, pts.device)
    a, b = ref.segments_of(pts, pts.shape[0], False)
    d2 = ref.segment_distances(pix, a, b).min(1).values
    r = torch.exp(-d2 / tau).detach()
    sign = torch.where(r >= 0.5, 1.0, -1.0).to(pts.dtype)
    dr_dd = sign * r * (1 - r) / tau
    (g,) = torch.autograd.grad(d2, pts, grad_outputs=weight.reshape(-1) * dr_dd)
    return g


def test_public_kernel_line_gradient_is_wrong_ours_is_right():
    size, tau = (16, 16), 2.0
    pts = torch.tensor([[2.3, 3.1], [8.7, 9.4], [13.2, 6.6]], dtype=F64, requires_grad=True)
    gen = torch.Generator().manual_seed(0)
    weight = torch.rand(size, generator=gen, dtype=F64)
    loss = lambda x: (soft_polyline(x, size, tau) * weight).sum()  # noqa: E731
    ours = torch.autograd.grad(loss(pts), pts)[0]
    public = public_kernel_line_backward(pts, size, tau, weight)
    direction = torch.randn(pts.shape, generator=gen, dtype=F64)
    eps = 1e-6
    with torch.no_grad():
        fd = (loss(pts + eps * direction) - loss(pts - eps * direction)) / (2 * eps)
    assert float((ours * direction).sum()) == pytest.approx(float(fd), rel=1e-6)
    # the public kernel's directional derivative is off (scaled by 1 - R, sign flipped on the ridge)
    assert abs(float((public * direction).sum()) - float(fd)) > 0.2 * abs(float(fd))
    # per coordinate: the public gradient points the wrong way for some coordinates
    assert bool(((public * ours) < 0).any())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_line_grad_public_matches_the_public_formula(seed):
    size, tau = (23, 19), 2.0
    gen = torch.Generator().manual_seed(seed)
    pts = random_walk(gen, 1, 5, 4.0, size)[0].requires_grad_(True)
    weight = torch.rand(size, generator=gen, dtype=F64)
    out = soft_polyline(pts, size, tau, line_grad="public")
    torch.testing.assert_close(out, soft_polyline(pts, size, tau), atol=0, rtol=0)  # forward unchanged
    (ours,) = torch.autograd.grad((out * weight).sum(), pts)
    torch.testing.assert_close(ours, public_kernel_line_backward(pts, size, tau, weight), rtol=1e-7, atol=1e-10)


def test_line_grad_public_in_render_elements_keeps_polygons_exact():
    size = (20, 20)
    pts = torch.tensor([[[2.0, 3.0], [15.0, 4.0], [14.0, 16.0], [3.0, 15.0]]] * 2, dtype=F64, requires_grad=True)
    labels = torch.tensor([0, 1])
    gen = torch.Generator().manual_seed(3)
    weight = torch.rand(2, *size, generator=gen, dtype=F64)
    (g_pub,) = torch.autograd.grad((render_elements(pts, labels, size, line_grad="public") * weight).sum(), pts)
    (g_ex,) = torch.autograd.grad((render_elements(pts, labels, size) * weight).sum(), pts)
    torch.testing.assert_close(g_pub[1], g_ex[1], rtol=0, atol=0)  # the polygon's gradient is exact
    ref_line = public_kernel_line_backward(pts[0], size, 2.0, weight[0])
    torch.testing.assert_close(g_pub[0], ref_line, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("bad", ["Public", "", None, 1])
def test_line_grad_rejects_unknown_modes(bad):
    pts = torch.tensor([[1.0, 1.0], [4.0, 4.0]])
    with pytest.raises(ValueError, match="line_grad"):
        soft_polyline(pts, (6, 6), line_grad=bad)
    with pytest.raises(ValueError, match="line_grad"):
        render_elements(pts[None], torch.tensor([0]), (6, 6), line_grad=bad)


# ----------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("fn", [soft_polyline, soft_polygon])
def test_exceptions(fn):
    good = torch.rand(3, 4, 2)
    with pytest.raises(TypeError, match="points"):
        fn([[0.0, 0.0]], (4, 4))
    with pytest.raises(ValueError, match=r"points: expected shape \(\.\.\., P, 2\), got shape \(4,\)"):
        fn(torch.rand(4), (4, 4))
    with pytest.raises(ValueError, match=r"got shape \(3, 4, 3\)"):
        fn(torch.rand(3, 4, 3), (4, 4))
    with pytest.raises(TypeError, match="dtype torch.int64"):
        fn(torch.zeros(3, 4, 2, dtype=torch.long), (4, 4))
    with pytest.raises(TypeError, match="dtype torch.complex64"):
        fn(torch.zeros(3, 4, 2, dtype=torch.complex64), (4, 4))
    bad = good.clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        fn(bad, (4, 4))
    bad[1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        fn(bad, (4, 4))
    for tau in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="tau"):
            fn(good, (4, 4), tau)
    with pytest.raises(TypeError, match="tau"):
        fn(good, (4, 4), "2")
    with pytest.raises(ValueError, match="size"):
        fn(good, (4,))
    with pytest.raises(ValueError, match="size"):
        fn(good, (0, 4))
    with pytest.raises(TypeError, match="size"):
        fn(good, (4.0, 4))
    with pytest.raises(ValueError, match=r"lengths: expected shape \(3,\)"):
        fn(good, (4, 4), lengths=torch.tensor([1, 2]))
    with pytest.raises(TypeError, match="lengths"):
        fn(good, (4, 4), lengths=torch.tensor([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match=r"lengths: expected values in \[0, 4\]"):
        fn(good, (4, 4), lengths=torch.tensor([1, 5, 2]))
    with pytest.raises(ValueError, match=r"lengths: expected values in \[0, 4\]"):
        fn(good, (4, 4), lengths=torch.tensor([1, -1, 2]))
    with pytest.raises(ValueError, match="lengths: expected a tensor on cpu"):
        fn(good, (4, 4), lengths=torch.tensor([1, 2, 3], device="meta"))


def test_render_elements_exceptions():
    pts = torch.rand(3, 4, 2)
    with pytest.raises(ValueError, match=r"labels: expected class ids in \[0, 1, 2\], got \[7\]"):
        render_elements(pts, torch.tensor([0, 7, 1]), (5, 5))
    with pytest.raises(TypeError, match="labels"):
        render_elements(pts, torch.tensor([0.0, 1.0, 1.0]), (5, 5))
    with pytest.raises(ValueError, match=r"labels: expected shape \(3,\)"):
        render_elements(pts, torch.tensor([0, 1]), (5, 5))
    with pytest.raises(ValueError, match=r"points: expected shape \(N, P, 2\)"):
        render_elements(pts[0], torch.tensor([0, 1, 1, 0]), (5, 5))
    with pytest.raises(ValueError, match="tau_polygon"):
        render_elements(pts, torch.tensor([0, 1, 1]), (5, 5), tau_polygon=0)
    with pytest.raises(ValueError, match="one device"):
        render_elements(pts, torch.tensor([0, 1, 1], device="meta"), (5, 5))
    with pytest.raises(TypeError, match="classes"):
        render_elements(pts, torch.tensor([0, 1, 1]), (5, 5), classes={0: ("a", "line")})


# ----------------------------------------------------------------------------------------
# CUDA
# ----------------------------------------------------------------------------------------
@CUDA
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_cuda_matches_cpu(dtype):
    gen = torch.Generator().manual_seed(2)
    size = (37, 26)
    pts = torch.cat([random_walk(gen, 4, 7, 4.0, size), random_rings(gen, 3, 7, size)]).to(dtype)
    labels = torch.tensor([0, 2, 0, 2, 1, 1, 1])
    lengths = torch.tensor([7, 5, 1, 0, 7, 3, 6])
    outs, gs = [], []
    for dev in ("cpu", "cuda"):
        p = pts.to(dev).requires_grad_(True)
        out = render_elements(p, labels.to(dev), size, lengths=lengths.to(dev))
        (g,) = torch.autograd.grad(out.sum(), p)
        outs.append(out.cpu())
        gs.append(g.cpu())
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(outs[1], outs[0], atol=tol, rtol=0)
    torch.testing.assert_close(gs[1], gs[0], atol=tol * 100, rtol=1e-4)


# ----------------------------------------------------------------------------------------
# internals that must not change results
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_chunked_evaluation_matches_single_chunk(monkeypatch, dtype):
    from geomap.render import soft

    gen = torch.Generator().manual_seed(13)
    size = (41, 35)
    pts = torch.cat([random_walk(gen, 5, 9, 4.0, size), random_rings(gen, 4, 9, size)]).to(dtype)
    labels = torch.tensor([0, 2, 0, 0, 2, 1, 1, 1, 1])
    p1 = pts.clone().requires_grad_(True)
    whole = render_elements(p1, labels, size)
    (g1,) = torch.autograd.grad((whole * whole).sum(), p1)
    monkeypatch.setattr(soft, "_CHUNK", 97)  # many chunks, some pairs alone in theirs
    p2 = pts.clone().requires_grad_(True)
    chunked = render_elements(p2, labels, size)
    (g2,) = torch.autograd.grad((chunked * chunked).sum(), p2)
    assert torch.equal(whole, chunked)
    assert torch.equal(g1, g2)


def test_expanded_upstream_gradient():
    # out.sum() hands backward an expanded (stride 0) gradient: same result as a dense one
    gen = torch.Generator().manual_seed(17)
    pts = random_rings(gen, 3, 6, (20, 18)).requires_grad_(True)
    out = soft_polygon(pts, (20, 18))
    (g1,) = torch.autograd.grad(out.sum(), pts, retain_graph=True)
    (g2,) = torch.autograd.grad(out, pts, grad_outputs=torch.ones_like(out))
    torch.testing.assert_close(g1, g2, atol=1e-12, rtol=0)


def test_width_one_and_height_one_canvases():
    pts = torch.tensor([[0.2, 0.3], [0.9, 6.1]], dtype=F64, requires_grad=True)
    for size in ((7, 1), (1, 7), (1, 1)):
        fast = soft_polyline(pts, size)
        dense = ref.dense_render(pts[None], size, 2.0, False)[0]
        torch.testing.assert_close(fast, dense, atol=1e-12, rtol=0)
        torch.testing.assert_close(grads(fast, pts, 1.0), grads(dense, pts, 1.0), atol=1e-10, rtol=1e-6)


@pytest.mark.parametrize("layout", ["canvas", "compact"])
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_values_without_gradient_equal_the_gradient_path(monkeypatch, layout, dtype):
    """Without gradients the renderer takes other code paths (no band recompute; for dense ink the
    minimum distance is reduced into the output itself): the distances are the same bits, the
    values equal to the last bit or two (torch's vectorized and scalar exp/sigmoid kernels may
    differ by an ulp), and they match the dense reference."""
    import geomap.render.soft as soft

    monkeypatch.setattr(soft, "_IN_PLACE_MIN_FILL", 0.0 if layout == "canvas" else math.inf)
    gen = torch.Generator().manual_seed(21)
    for seed, size, n, p, step, margin in CASES:
        lines = random_walk(gen, n, p, step, size, dtype=dtype, margin=margin)
        rings = random_rings(gen, n, max(p, 3), size, dtype=dtype, jitter=0.7)
        pts = torch.cat([lines, rings])
        labels = torch.tensor([0, 2] * n)[: n].tolist() + [1] * n
        labels = torch.tensor(labels)
        lengths = torch.randint(0, p + 1, (2 * n,), generator=gen)
        for squared in (True, False):
            for fn, args in ((soft_polyline, (lines, size)), (soft_polygon, (rings, size)),
                             (lambda *a, **k: render_elements(*a, labels, size, **k), (pts,))):
                for lg in (None, lengths[: args[0].shape[0]]):
                    with torch.no_grad():
                        fast = fn(*args, squared=squared, lengths=lg)
                    grad_path = fn(args[0].clone().requires_grad_(True), *args[1:], squared=squared, lengths=lg)
                    torch.testing.assert_close(fast, grad_path.detach(), atol=0,
                                               rtol=4 * torch.finfo(dtype).eps, msg=str((seed, squared, fn)))
            dense = ref.dense_render(lines.double(), size, 2.0, False, squared=True)
            with torch.no_grad():
                torch.testing.assert_close(soft_polyline(lines, size).double(), dense,
                                           atol=1e-6 if dtype == F64 else 1e-5, rtol=0)
