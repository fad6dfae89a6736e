"""The Triton kernel against the fused CPU kernel, the torch path and the dense reference: values,
gradients (both line_grad modes, both distances), float32 and float64, degenerate cases,
gradcheck, dispatch.

Without CUDA the kernels run under Triton's interpreter: the root ``conftest.py`` sets
``TRITON_INTERPRET=1`` before triton is imported. With CUDA they run compiled on the GPU (the
inputs are moved there; the references stay on the CPU). Sizes are tiny: the interpreter is slow.
"""
from __future__ import annotations

import os

import pytest
import torch

pytest.importorskip("triton")

from geomap.render import _kernel_triton as kt  # noqa: E402
from geomap.render import reference as ref  # noqa: E402
from geomap.render import render_elements, soft, soft_polygon, soft_polyline  # noqa: E402

from .test_kernel import DEGENERATE, F32, F64, assert_grads_close, mixed_batch, random_rings  # noqa: E402

if not kt.INTERPRETED and not torch.cuda.is_available():
    pytest.skip("triton was imported before TRITON_INTERPRET=1 was set and there is no CUDA device",
                allow_module_level=True)

DEV = torch.device("cpu" if kt.INTERPRETED else "cuda")


def grad_on(fn, pts, weight, dev):
    """Values and gradient of ``sum(weight * fn(points))`` with the points on ``dev``; CPU results."""
    x = pts.to(dev).requires_grad_(True)
    out = fn(x)
    (g,) = torch.autograd.grad((out * weight.to(dev)).sum(), x)
    return out.detach().cpu(), g.cpu()


def mixed(backend, labels, size, lengths, squared, line_grad="exact"):
    def fn(x):
        return render_elements(x, labels.to(x.device), size, lengths=lengths.to(x.device), squared=squared,
                               line_grad=line_grad, backend=backend)
    return fn


CASES = [  # (seed, size, n, p, step, margin): lines (some off the canvas, repeated points) and rings
    (0, (37, 29), 3, 6, 5.0, 0.0),
    (1, (23, 41), 3, 8, 3.0, 10.0),
]


@pytest.mark.parametrize("squared", [True, False])
@pytest.mark.parametrize("line_grad", ["exact", "public"])
def test_triton_equals_cpu_kernel_and_torch_path_float64(squared, line_grad):
    for case in CASES:
        seed, size, n, p, step, margin = case
        pts, labels, lengths, gen = mixed_batch(seed, size, n, p, step, margin)
        weight = torch.rand(2 * n, *size, generator=gen, dtype=F64)
        tri = grad_on(mixed("triton", labels, size, lengths, squared, line_grad), pts, weight, DEV)
        for backend in ("kernel", "torch"):
            other = grad_on(mixed(backend, labels, size, lengths, squared, line_grad), pts, weight, torch.device("cpu"))
            torch.testing.assert_close(tri[0], other[0], atol=1e-12, rtol=0)
            assert_grads_close(tri[1], other[1], 1e-12)
        pad = torch.arange(p)[None, :] >= lengths[:, None]
        assert bool((tri[1][pad] == 0).all())


@pytest.mark.parametrize("squared", [True, False])
def test_triton_matches_dense_reference(squared):
    seed, size, n, p, step, margin = CASES[0]
    pts, labels, lengths, gen = mixed_batch(seed, size, n, p, step, margin)
    weight = torch.rand(2 * n, *size, generator=gen, dtype=F64)
    polygon = (labels == 1).tolist()
    taus = [4.0 if q else 2.0 for q in polygon]
    out_t, g_t = grad_on(mixed("triton", labels, size, lengths, squared), pts, weight, DEV)
    out_d, g_d = grad_on(lambda x: ref.dense_render(x, size, taus, polygon, lengths=lengths, squared=squared),
                         pts, weight, torch.device("cpu"))
    torch.testing.assert_close(out_t, out_d, atol=1e-11, rtol=0)
    assert_grads_close(g_t, g_d, 1e-9)


@pytest.mark.parametrize("name", list(DEGENERATE))
def test_degenerate_cases_match_cpu_kernel_and_reference(name):
    pts, polygon = DEGENERATE[name]
    size = (13, 12)
    fn = soft_polygon if polygon else soft_polyline
    weight = torch.rand(1, *size, generator=torch.Generator().manual_seed(3), dtype=F64)
    tau = 4.0 if polygon else 2.0
    for squared in (True, False):
        out_t, g_t = grad_on(lambda x: fn(x, size, squared=squared, backend="triton"), pts, weight, DEV)
        out_k, g_k = grad_on(lambda x: fn(x, size, squared=squared, backend="kernel"), pts, weight,
                             torch.device("cpu"))
        out_d = ref.dense_render(pts, size, tau, polygon, squared=squared)
        assert torch.isfinite(out_t).all() and torch.isfinite(g_t).all()
        torch.testing.assert_close(out_t, out_k, atol=1e-12, rtol=0)
        assert_grads_close(g_t, g_k, 1e-12)
        torch.testing.assert_close(out_t, out_d, atol=1e-11, rtol=0)
        if name == "ring around the canvas":  # no segment reaches the canvas: exactly the parity, 1
            assert bool((out_t == 1).all())


def test_float32_equals_the_cpu_kernel_float32():
    """Both compute in float64 and round once: float32 results agree to float32 rounding."""
    seed, size, n, p, step, margin = CASES[1]
    pts, labels, lengths, gen = mixed_batch(seed, size, n, p, step, margin, dtype=F32)
    weight = torch.rand(2 * n, *size, generator=gen, dtype=F32)
    for squared in (True, False):
        out_t, g_t = grad_on(mixed("triton", labels, size, lengths, squared), pts, weight, DEV)
        out_k, g_k = grad_on(mixed("kernel", labels, size, lengths, squared), pts, weight, torch.device("cpu"))
        assert out_t.dtype == F32 and g_t.dtype == F32
        torch.testing.assert_close(out_t, out_k, atol=1e-7, rtol=0)
        assert_grads_close(g_t, g_k, 1e-6)


def test_length_zero_and_no_grad_path():
    pts = torch.tensor([[[1.0, 1.0], [5.0, 4.0], [2.0, 7.0]]] * 2, dtype=F64)
    labels = torch.tensor([0, 1])
    out, g = grad_on(mixed("triton", labels, (8, 8), torch.tensor([0, 0]), True), pts, torch.ones(2, 8, 8, dtype=F64),
                     DEV)
    assert bool((out == 0).all()) and bool((g == 0).all())
    rings = random_rings(torch.Generator().manual_seed(4), 2, 5, (9, 10)).to(DEV)
    with torch.no_grad():
        fast = soft_polygon(rings, (9, 10), backend="triton")
    grad_path = soft_polygon(rings.clone().requires_grad_(True), (9, 10), backend="triton")
    assert torch.equal(fast, grad_path.detach())


@pytest.mark.parametrize("squared", [True, False])
def test_gradcheck_triton(squared):
    pts = torch.tensor([[[1.3, 2.2], [6.1, 3.7], [4.4, 8.2]],
                        [[2.4, 1.1], [7.3, 2.5], [3.1, 7.4]]], dtype=F64, device=DEV, requires_grad=True)
    labels = torch.tensor([0, 1], device=DEV)
    tl_, tp = (2.0, 4.0) if squared else (1.5, 2.0)
    fn = lambda x: render_elements(x, labels, (9, 8), squared=squared, tau_line=tl_, tau_polygon=tp,  # noqa: E731
                                   line_grad="exact", backend="triton")
    assert torch.autograd.gradcheck(fn, (pts,), eps=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------------------
# dispatch
# ----------------------------------------------------------------------------------------
def test_dispatch_and_errors(monkeypatch):
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert soft._check_backend("auto", cpu) == "kernel"  # CPU tensors: the CPU kernel
    assert soft._check_backend("auto", cuda) == ("triton" if not kt.INTERPRETED else False)
    monkeypatch.setattr(kt, "INTERPRETED", False)
    assert soft._check_backend("auto", cuda) == "triton"
    with pytest.raises(ValueError, match="renders CUDA tensors"):
        soft._check_backend("triton", cpu)
    monkeypatch.setenv("GEOMAP_TRITON", "0")
    assert soft._check_backend("auto", cuda) is False
    monkeypatch.setattr(kt, "INTERPRETED", True)
    with pytest.raises(ValueError, match="interpreter"):
        soft._check_backend("triton", cuda)
    monkeypatch.setattr(soft, "_TRITON", False)
    with pytest.raises(RuntimeError, match="needs triton"):
        soft._check_backend("triton", cpu)
    monkeypatch.delenv("GEOMAP_TRITON")
    assert soft._check_backend("auto", cuda) is False  # without triton: the torch path


def test_interpreter_is_on_without_cuda():
    if not torch.cuda.is_available():
        assert kt.INTERPRETED and os.environ.get("TRITON_INTERPRET") == "1"
