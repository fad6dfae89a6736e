"""The fused CPU kernel against the torch path and the dense reference: values, gradients,
degenerate cases, both gradient modes, both distances, float32 and float64, dispatch."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from geomap.render import reference as ref
from geomap.render import render_elements, soft, soft_polygon, soft_polyline

pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parents[2]

F64, F32 = torch.float64, torch.float32


def random_walk(gen, n, p, step, size, dtype=F64, margin=0.0):
    h, w = size
    start = torch.rand(n, 1, 2, generator=gen, dtype=dtype) * torch.tensor([w + 2 * margin, h + 2 * margin],
                                                                           dtype=dtype) - margin
    ang = torch.rand(n, 1, 1, generator=gen, dtype=dtype) * 2 * math.pi
    ang = ang + torch.cumsum(torch.randn(n, p, 1, generator=gen, dtype=dtype) * 0.6, 1)
    steps = torch.cat([torch.cos(ang), torch.sin(ang)], -1) * step
    return start + torch.cumsum(steps, 1) - steps[:, :1]


def random_rings(gen, n, p, size, dtype=F64, jitter=0.8):
    h, w = size
    c = torch.rand(n, 1, 2, generator=gen, dtype=dtype) * torch.tensor([w, h], dtype=dtype)
    ang = torch.linspace(0, 2 * math.pi, p + 1, dtype=dtype)[:-1]
    ang = ang + torch.rand(n, p, generator=gen, dtype=dtype) * (2 * math.pi / p) * 0.5
    r = (3.0 + 6.0 * torch.rand(n, 1, generator=gen, dtype=dtype)) * (1 - jitter * torch.rand(n, p, generator=gen,
                                                                                              dtype=dtype))
    return c + torch.stack([torch.cos(ang), torch.sin(ang)], -1) * r[..., None]


def mixed_batch(seed, size, n, p, step, margin, dtype=F64):
    """Lines (some off-canvas, some with repeated points) and rings (some self-intersecting), labels
    and random lengths (padding, zero and one-point elements)."""
    gen = torch.Generator().manual_seed(seed)
    lines = random_walk(gen, n, p, step, size, margin=margin)
    rings = random_rings(gen, n, p, size)
    lines[0, 2:4] = lines[0, 1]  # repeated points: zero-length segments
    rings[0] = rings[0][torch.randperm(p, generator=gen)]  # a self-intersecting ring
    pts = torch.cat([lines, rings]).to(dtype)
    labels = torch.tensor(([0, 2] * n)[:n] + [1] * n)
    lengths = torch.randint(0, p + 1, (2 * n,), generator=gen)
    lengths[1] = 1
    lengths[n] = p
    return pts, labels, lengths, gen


def render_with_grad(fn, pts, weight, **kw):
    x = pts.clone().requires_grad_(True)
    out = fn(x, **kw)
    (g,) = torch.autograd.grad((out * weight).sum(), x)
    return out.detach(), g


def assert_grads_close(ga, gb, rel):
    torch.testing.assert_close(ga, gb, atol=rel * max(1.0, float(gb.abs().max())), rtol=0)


CASES = [  # (seed, size, n, p, step, margin)
    (0, (37, 29), 4, 7, 5.0, 0.0),
    (1, (23, 41), 5, 12, 3.0, 10.0),   # off-canvas starts
    (2, (17, 17), 6, 4, 9.0, 25.0),    # mostly off-canvas
    (3, (64, 48), 3, 20, 0.7, 0.0),    # many short segments
    (4, (9, 50), 4, 6, 12.0, 4.0),
]


# ----------------------------------------------------------------------------------------
# kernel == torch path
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("squared", [True, False])
@pytest.mark.parametrize("line_grad", ["exact", "public"])
def test_kernel_equals_torch_path_float64(case, squared, line_grad):
    seed, size, n, p, step, margin = case
    pts, labels, lengths, gen = mixed_batch(seed, size, n, p, step, margin)
    weight = torch.rand(2 * n, *size, generator=gen, dtype=F64)
    res = {}
    for backend in ("torch", "kernel"):
        res[backend] = render_with_grad(
            lambda x, **kw: render_elements(x, labels, size, lengths=lengths, squared=squared,
                                            line_grad=line_grad, backend=backend), pts, weight)
    torch.testing.assert_close(res["kernel"][0], res["torch"][0], atol=1e-12, rtol=0)
    assert_grads_close(res["kernel"][1], res["torch"][1], 1e-12)
    # the padding gets exactly zero gradient
    pad = torch.arange(p)[None, :] >= lengths[:, None]
    assert bool((res["kernel"][1][pad] == 0).all())


@pytest.mark.parametrize("squared", [True, False])
@pytest.mark.parametrize("fn", ["polyline", "polygon"])
def test_single_kind_functions_equal_torch_path(squared, fn):
    gen = torch.Generator().manual_seed(5)
    size = (31, 27)
    pts = random_walk(gen, 6, 8, 4.0, size, margin=5.0) if fn == "polyline" else random_rings(gen, 6, 8, size)
    render = soft_polyline if fn == "polyline" else soft_polygon
    weight = torch.rand(6, *size, generator=gen, dtype=F64)
    out_t, g_t = render_with_grad(lambda x: render(x, size, squared=squared, backend="torch"), pts, weight)
    out_k, g_k = render_with_grad(lambda x: render(x, size, squared=squared, backend="kernel"), pts, weight)
    torch.testing.assert_close(out_k, out_t, atol=1e-12, rtol=0)
    assert_grads_close(g_k, g_t, 1e-12)


@pytest.mark.parametrize("squared", [True, False])
def test_float32_kernel_is_float64_rounded_and_equals_torch_path(squared):
    """float32: the kernel computes in float64 and rounds once, so it equals the float64 kernel on the
    same (float32) points to float32 rounding; the float32 torch path agrees to its own rounding."""
    for case in CASES:
        seed, size, n, p, step, margin = case
        pts, labels, lengths, gen = mixed_batch(seed, size, n, p, step, margin, dtype=F32)
        weight = torch.rand(2 * n, *size, generator=gen, dtype=F32)
        res = {}
        for name, dtype, backend in (("k32", F32, "kernel"), ("k64", F64, "kernel"), ("t32", F32, "torch")):
            res[name] = render_with_grad(
                lambda x, **kw: render_elements(x, labels, size, lengths=lengths, squared=squared, backend=backend),
                pts.to(dtype), weight.to(dtype))
        torch.testing.assert_close(res["k32"][0].double(), res["k64"][0], atol=1e-7, rtol=0)
        assert_grads_close(res["k32"][1].double(), res["k64"][1], 1e-6)
        torch.testing.assert_close(res["k32"][0], res["t32"][0], atol=2e-6, rtol=0)
        if squared:  # (Euclidean D: the float32 torch path's direction e / |e| is rough near D = 0)
            assert_grads_close(res["k32"][1], res["t32"][1], 1e-4)


def test_no_grad_values_equal_the_gradient_path_and_torch():
    for case in CASES:
        seed, size, n, p, step, margin = case
        pts, labels, lengths, _ = mixed_batch(seed, size, n, p, step, margin)
        for squared in (True, False):
            kw = dict(lengths=lengths, squared=squared)
            with torch.no_grad():
                fast = render_elements(pts, labels, size, backend="kernel", **kw)
                torch_nograd = render_elements(pts, labels, size, backend="torch", **kw)
            grad_path = render_elements(pts.clone().requires_grad_(True), labels, size, backend="kernel", **kw)
            assert torch.equal(fast, grad_path.detach())
            torch.testing.assert_close(fast, torch_nograd, atol=1e-12, rtol=0)


# ----------------------------------------------------------------------------------------
# kernel == dense reference
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", CASES[:3])
@pytest.mark.parametrize("squared", [True, False])
def test_kernel_matches_dense_reference(case, squared):
    seed, size, n, p, step, margin = case
    pts, labels, lengths, gen = mixed_batch(seed, size, n, p, step, margin)
    weight = torch.rand(2 * n, *size, generator=gen, dtype=F64)
    polygon = (labels == 1).tolist()
    taus = [4.0 if q else 2.0 for q in polygon]
    out_k, g_k = render_with_grad(lambda x: render_elements(x, labels, size, lengths=lengths, squared=squared,
                                                            backend="kernel"), pts, weight)
    out_d, g_d = render_with_grad(lambda x: ref.dense_render(x, size, taus, polygon, lengths=lengths,
                                                             squared=squared), pts, weight)
    torch.testing.assert_close(out_k, out_d, atol=1e-11, rtol=0)
    assert_grads_close(g_k, g_d, 1e-9)


DEGENERATE = {
    "one point line": (torch.tensor([[[4.3, 5.1]]], dtype=F64), False),
    "repeated points": (torch.tensor([[[2.0, 3.0], [2.0, 3.0], [9.0, 3.0], [9.0, 3.0], [9.0, 8.5]]], dtype=F64), False),
    "all points equal": (torch.tensor([[[5.5, 5.5]] * 4], dtype=F64), False),
    "one point ring": (torch.tensor([[[6.2, 4.4]]], dtype=F64), True),
    "zero-area ring": (torch.tensor([[[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]]], dtype=F64), True),
    "two point ring": (torch.tensor([[[1.0, 2.0], [8.0, 6.0]]], dtype=F64), True),
    "pentagram": (torch.stack([torch.tensor([6.0 + 5 * math.sin(4 * math.pi * k / 5), 6.0 - 5 * math.cos(4 * math.pi * k / 5)])
                               for k in range(5)])[None].to(F64), True),
    "far off canvas": (torch.tensor([[[-1e4, -3e3], [-1e4, 5e3], [30.0, 5e3]]], dtype=F64), False),
    "ring around the canvas": (torch.tensor([[[-500.0, -500.0], [600.0, -500.0], [600.0, 600.0], [-500.0, 600.0]]],
                                            dtype=F64), True),
}


@pytest.mark.parametrize("name", list(DEGENERATE))
@pytest.mark.parametrize("squared", [True, False])
def test_degenerate_cases_match_reference_and_torch(name, squared):
    pts, polygon = DEGENERATE[name]
    size = (13, 12)
    fn = soft_polygon if polygon else soft_polyline
    weight = torch.rand(1, *size, generator=torch.Generator().manual_seed(3), dtype=F64)
    out_k, g_k = render_with_grad(lambda x: fn(x, size, squared=squared, backend="kernel"), pts, weight)
    out_t, g_t = render_with_grad(lambda x: fn(x, size, squared=squared, backend="torch"), pts, weight)
    tau = 4.0 if polygon else 2.0
    out_d, g_d = render_with_grad(lambda x: ref.dense_render(x, size, tau, polygon, squared=squared), pts, weight)
    assert torch.isfinite(out_k).all() and torch.isfinite(g_k).all()
    torch.testing.assert_close(out_k, out_t, atol=1e-12, rtol=0)
    assert_grads_close(g_k, g_t, 1e-12)
    torch.testing.assert_close(out_k, out_d, atol=1e-11, rtol=0)
    if squared or bool(torch.isfinite(g_d).all()):  # (the reference's sqrt has no gradient at D = 0)
        assert_grads_close(g_k, g_d, 1e-9)
    if name == "pentagram":  # even-odd: the centre is outside
        assert float(out_k[0, 6, 5]) < 0.5
    if name == "ring around the canvas":  # no segment reaches the canvas: exactly the parity, 1
        assert bool((out_k == 1).all())


def test_length_zero_renders_zeros_without_gradient():
    pts = torch.tensor([[[1.0, 1.0], [5.0, 4.0], [2.0, 7.0]]] * 2, dtype=F64)
    labels = torch.tensor([0, 1])
    out, g = render_with_grad(lambda x: render_elements(x, labels, (8, 8), lengths=torch.tensor([0, 0]),
                                                        backend="kernel"), pts, 1.0)
    assert bool((out == 0).all()) and bool((g == 0).all())


def test_tie_goes_to_the_smaller_segment_index():
    # pixel (5, 5) at centre (5.5, 5.5) is equally near to the segments 0 (y = 4.5) and 2 (y = 6.5),
    # which share no vertex: the whole gradient goes to segment 0's endpoints
    pts = torch.tensor([[[0.0, 4.5], [11.0, 4.5], [11.0, 6.5], [0.0, 6.5]]], dtype=F64)
    weight = torch.zeros(1, 11, 11, dtype=F64)
    weight[0, 5, 5] = 1.0
    for backend in ("kernel", "torch"):
        _, g = render_with_grad(lambda x: soft_polyline(x, (11, 11), backend=backend), pts, weight)
        assert float(g[0, :2].abs().sum()) > 0 and float(g[0, 2:].abs().sum()) == 0, backend


# ----------------------------------------------------------------------------------------
# gradients against finite differences, on the kernel path
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("squared", [True, False])
def test_gradcheck_kernel(squared):
    pts = torch.tensor([[[1.3, 2.2], [6.1, 3.7], [4.4, 8.2], [1.9, 6.6]],
                        [[2.4, 1.1], [9.3, 2.5], [7.7, 8.9], [3.1, 7.4]],
                        [[8.3, 7.9], [5.2, 8.6], [1.2, 9.1], [0.0, 0.0]]], dtype=F64, requires_grad=True)
    labels = torch.tensor([0, 1, 2])
    lengths = torch.tensor([4, 4, 3])
    tl, tp = (2.0, 4.0) if squared else (1.5, 2.0)
    fn = lambda x: render_elements(x, labels, (11, 10), lengths=lengths, squared=squared, tau_line=tl,  # noqa: E731
                                   tau_polygon=tp, backend="kernel")
    assert torch.autograd.gradcheck(fn, (pts,), eps=1e-6, atol=1e-6)


def test_public_line_grad_is_the_formula():
    """line_grad="public": dL/dp = sum g * s R (1 - R) / tau * dD/dp, with dD/dp from the dense
    reference's autograd (s = +1 where R >= 0.5)."""
    gen = torch.Generator().manual_seed(8)
    size = (21, 19)
    pts = random_walk(gen, 3, 6, 4.0, size)
    weight = torch.rand(3, *size, generator=gen, dtype=F64)
    out, g = render_with_grad(lambda x: soft_polyline(x, size, line_grad="public", backend="kernel"), pts, weight)
    x = pts.clone().requires_grad_(True)
    r = ref.dense_render(x, size, 2.0, False)
    dist = -2.0 * torch.log(r.clamp(min=1e-300))  # D = -tau log R, differentiable in x
    coef = (torch.where(r >= 0.5, 1.0, -1.0) * r * (1 - r) / 2.0).detach()
    (g_ref,) = torch.autograd.grad((weight * coef * dist).sum(), x)
    assert_grads_close(g, g_ref, 1e-6)


# ----------------------------------------------------------------------------------------
# dispatch, threads, inputs
# ----------------------------------------------------------------------------------------
def test_auto_uses_the_kernel_on_cpu_and_torch_is_forced(monkeypatch):
    kern = soft._kernel_module()
    calls = []
    real = kern.forward
    monkeypatch.setattr(kern, "forward", lambda *a, **k: calls.append(1) or real(*a, **k))
    pts = torch.tensor([[1.0, 1.5], [6.0, 1.5]])
    with torch.no_grad():
        a = soft_polyline(pts, (3, 8))
        assert calls == [1]
        b = soft_polyline(pts, (3, 8), backend="torch")
        assert calls == [1]
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)


def test_without_numba_auto_falls_back_and_kernel_is_an_error(monkeypatch):
    monkeypatch.setattr(soft, "_KERNEL", False)
    pts = torch.tensor([[1.0, 1.5], [6.0, 1.5]])
    out = soft_polyline(pts, (3, 8))
    assert round(float(out[0, 3]), 4) == 0.6065
    with pytest.raises(RuntimeError, match="backend"):
        soft_polyline(pts, (3, 8), backend="kernel")


def test_backend_errors(monkeypatch):
    monkeypatch.setattr(soft, "_TRITON", False)  # (with triton, "auto" renders CUDA tensors with it)
    pts = torch.tensor([[1.0, 1.5], [6.0, 1.5]])
    with pytest.raises(ValueError, match="backend"):
        soft_polyline(pts, (3, 8), backend="numba")
    with pytest.raises(ValueError, match="CPU tensors only"):
        soft._check_backend("kernel", torch.device("cuda"))
    assert soft._check_backend("auto", torch.device("cuda")) is False
    with pytest.raises(ValueError, match="backend"):
        render_elements(pts[None], torch.tensor([0]), (3, 8), backend="")


def test_two_threads_give_identical_results():
    from geomap.render import _kernel_cpu

    pts, labels, lengths, gen = mixed_batch(11, (40, 33), 7, 9, 4.0, 5.0)
    weight = torch.rand(14, 40, 33, generator=gen, dtype=F64)
    fn = lambda x: render_elements(x, labels, (40, 33), lengths=lengths, backend="kernel")  # noqa: E731
    one = render_with_grad(fn, pts, weight)
    old = _kernel_cpu.set_threads(2)
    try:
        two = render_with_grad(fn, pts, weight)
    finally:
        _kernel_cpu.set_threads(old)
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])
    with pytest.raises(ValueError, match="n"):
        _kernel_cpu.set_threads(0)


def test_non_contiguous_points_and_expanded_gradient():
    gen = torch.Generator().manual_seed(4)
    rings = random_rings(gen, 3, 6, (20, 18))
    pts = rings.transpose(0, 1).contiguous().transpose(0, 1).requires_grad_(True)  # non-contiguous
    assert not pts.is_contiguous()
    out = soft_polygon(pts, (20, 18), backend="kernel")
    (g1,) = torch.autograd.grad(out.sum(), pts, retain_graph=True)  # expanded (stride 0) upstream
    (g2,) = torch.autograd.grad(out, pts, grad_outputs=torch.ones_like(out))
    torch.testing.assert_close(g1, g2, atol=1e-12, rtol=0)
    torch.testing.assert_close(out, soft_polygon(rings, (20, 18), backend="torch"), atol=1e-12, rtol=0)


def test_half_precision_input_is_computed_in_float32():
    pts = torch.tensor([[1.0, 1.5], [6.0, 1.5]], dtype=torch.bfloat16)
    out = soft_polyline(pts, (3, 8), backend="kernel")
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), soft_polyline(pts.float(), (3, 8), backend="torch"), atol=1e-2, rtol=0)


def test_device_check_exits_zero_without_cuda(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: the check would run for real")
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "device_check.py"),
                          "--output", str(tmp_path / "device_check.md")],
                         capture_output=True, text=True, cwd=str(ROOT), timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "no CUDA" in res.stdout


def test_float32_far_off_endpoints_are_rendered_right():
    """A float32 horizontal line with its ends at +-3e8 px: the kernel's float64 arithmetic renders
    the canvas as the float64 reference does (a ridge on row 5), with finite gradients."""
    pts = torch.tensor([[[-3e8, 5.5], [3e8, 5.5]]], dtype=F32)
    size = (11, 12)
    out, g = render_with_grad(lambda x: soft_polyline(x, size, backend="kernel"), pts, 1.0)
    dense = ref.dense_render(pts.double(), size, 2.0, False)
    torch.testing.assert_close(out.double(), dense, atol=1e-6, rtol=0)
    assert float(out[0, 5].min()) == 1.0 and torch.isfinite(g).all()


def test_auto_leaves_far_off_points_to_the_clipping_torch_path(monkeypatch):
    kern = soft._kernel_module()
    calls = []
    real = kern.forward
    monkeypatch.setattr(kern, "forward", lambda *a, **k: calls.append(1) or real(*a, **k))
    size = (16, 20)
    with torch.no_grad():
        near = soft_polyline(torch.tensor([[-20.0, 5.3], [40.0, 5.3]]), size)  # inside the box
        assert calls == [1]
        far = soft_polyline(torch.tensor([[-3e8, 5.3], [3e8, 5.3]]), size)
        assert calls == [1]  # the torch path, which clips far-off segments exactly
    torch.testing.assert_close(far, near, atol=1e-6, rtol=0)
