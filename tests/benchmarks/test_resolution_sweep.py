"""Tests of benchmarks/resolution_sweep.py: gradient-quality metrics on hand-made
cases, the geometry helpers against independent references, fitting, and a tiny smoke run.

The sweep's helpers are imported as the package ``benchmarks.sweep`` (the project root is on
pytest's ``pythonpath``).
"""
from __future__ import annotations

import doctest
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks import resolution_sweep as rs
from benchmarks.sweep import backend, fit, geometry, gradients, studies
from benchmarks.sweep.backend import raster_iou
from benchmarks.sweep.geometry import chamfer, nearest_on_polyline, perturb, resample
from benchmarks.sweep.gradients import dice_and_grad, point_quality, summarize
from geomap.render import reference, render_elements
from geomap.render.canvas import Canvas

FAST = render_elements
RENDERERS = [pytest.param(reference.render_elements, id="dense"), pytest.param(FAST, id="geomap")]


def straight_line(n=20, x=0.0, y0=-10.0, y1=10.0, dtype=torch.float64):
    y = torch.linspace(y0, y1, n, dtype=dtype)
    return torch.stack([torch.full_like(y, x), y], dim=-1)[None]


# ----------------------------------------------------------------------------------------
# metrics on fabricated gradients (exact values)
# ----------------------------------------------------------------------------------------
class TestMetricsHandMade:
    def setup_method(self):
        self.gt = straight_line()
        self.pred = self.gt + torch.tensor([0.5, 0.0], dtype=torch.float64)   # correction (-0.5, 0)

    def test_perfect_gradient(self):
        grad = -(self.gt - self.pred) * 3.0                # -grad is along the correction
        s = summarize(point_quality(self.pred, grad, self.gt))
        assert s["cos"] == pytest.approx(1.0)
        assert s["right"] == 1.0 and s["vanish"] == 0.0 and s["n"] == 20
        assert s["spread"] == pytest.approx(1.0)
        assert s["g_med"] == pytest.approx(1.5)

    def test_wrong_way(self):
        grad = (self.gt - self.pred)                        # pushes away
        s = summarize(point_quality(self.pred, grad, self.gt))
        assert s["cos"] == pytest.approx(-1.0) and s["right"] == 0.0

    def test_vanishing_counts_as_not_pushed(self):
        grad = torch.zeros_like(self.pred)
        grad[0, :5, 0] = 1.0                               # 5 points pushed the right way
        grad[0, 5:10, 0] = 1e-6                            # 5 points with a vanishing gradient
        s = summarize(point_quality(self.pred, grad, self.gt))
        assert s["vanish"] == pytest.approx(15 / 20)
        assert s["right"] == pytest.approx(5 / 20)
        assert s["cos"] == pytest.approx(1.0)             # cosine only over non-vanishing points

    def test_perpendicular_and_spread(self):
        mags = torch.arange(1, 21, dtype=torch.float64)
        grad = torch.zeros_like(self.pred)
        grad[0, :, 1] = mags                               # along the line: perpendicular to the correction
        s = summarize(point_quality(self.pred, grad, self.gt))
        assert s["cos"] == pytest.approx(0.0, abs=1e-12)
        assert s["right"] == 0.0
        p10, p90 = np.quantile(mags.numpy(), [0.1, 0.9])
        assert s["spread"] == pytest.approx(p90 / p10)

    def test_undisplaced_points_are_not_scored(self):
        pred = self.gt.clone()
        pred[0, 3, 0] += 1.0                               # only point 3 is displaced
        grad = torch.randn_like(pred)
        s = summarize(point_quality(pred, grad, self.gt))
        assert s["n"] == 1
        expected = float(torch.nn.functional.cosine_similarity(-grad[0, 3], torch.tensor([-1.0, 0.0], dtype=torch.float64), dim=0))
        assert s["cos"] == pytest.approx(expected)

    def test_index_vs_nearest_correction(self):
        # a point slid along the line: nearest correction 0, index correction along the line
        pred = self.gt.clone()
        pred[0, 5, 1] += 0.4
        grad = torch.zeros_like(pred)
        grad[0, 5, 1] = 1.0                               # -grad points back to its own index
        q = point_quality(pred, grad, self.gt)
        s = summarize(q)
        assert s["n"] == 0 and math.isnan(s["cos"])
        assert s["cos_idx"] == pytest.approx(1.0) and s["right_idx"] == pytest.approx(1.0)

    def test_exception(self):
        with pytest.raises(ValueError, match="pred, grad"):
            point_quality(self.pred, self.pred[:, :3], self.gt)
        with pytest.raises(ValueError, match="gt"):
            point_quality(self.pred, self.pred, self.gt[:, :3])
        with pytest.raises(ValueError, match="gt_masks"):
            gradients.dice_loss(torch.zeros(1, 4, 4), torch.zeros(1, 4, 5))


# ----------------------------------------------------------------------------------------
# the dice gradient through the renderers
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("render", RENDERERS)
class TestDiceGradient:
    def test_line_shifted_one_pixel_points_back(self, render):
        canvas = Canvas().resized(128, 64)
        px = canvas.metres_per_pixel[0]
        gt = straight_line(x=0.1)                          # generic position (not on a pixel edge)
        for sign in (1.0, -1.0):
            pred = gt + torch.tensor([sign * px, 0.0], dtype=torch.float64)
            dice, grad = dice_and_grad(pred, gt, torch.tensor([0]), canvas, render)
            assert 0 < float(dice) < 1
            # negative gradient points back (towards -sign) for every point
            assert bool((-grad[0, :, 0] * sign < 0).all())
            s = summarize(point_quality(pred, grad, gt))
            assert s["cos"] > 0.99 and s["right"] == 1.0 and s["vanish"] == 0.0

    def test_matches_finite_differences(self, render):
        canvas = Canvas().resized(64, 32)
        gt = straight_line(n=6, x=0.13)
        pred = gt + torch.tensor([[0.3, 0.1]], dtype=torch.float64) * torch.linspace(0.2, 1.0, 6, dtype=torch.float64)[:, None]
        _, grad = dice_and_grad(pred, gt, torch.tensor([0]), canvas, render)
        eps = 1e-5
        for i, c in ((0, 0), (2, 1), (5, 0)):
            hi, lo = pred.clone(), pred.clone()
            hi[0, i, c] += eps
            lo[0, i, c] -= eps
            d_hi, _ = dice_and_grad(hi, gt, torch.tensor([0]), canvas, render)
            d_lo, _ = dice_and_grad(lo, gt, torch.tensor([0]), canvas, render)
            fd = float(d_hi - d_lo) / (2 * eps)
            assert float(grad[0, i, c]) == pytest.approx(fd, rel=1e-4, abs=1e-9)

    def test_out_of_reach_shift_vanishes(self, render):
        # 4 m = 17 px at 256 x 128; tau 0.5 px^2 reaches sqrt(28 * 0.5) = 3.7 px
        canvas = Canvas().resized(256, 128)
        gt = straight_line(x=0.05)
        pred = gt + torch.tensor([4.0, 0.0], dtype=torch.float64)
        _, grad = dice_and_grad(pred, gt, torch.tensor([0]), canvas, render, tau_line=0.5)
        s = summarize(point_quality(pred, grad, gt))
        assert s["vanish"] == 1.0 and s["right"] == 0.0

    def test_slide_is_invisible_to_the_render_loss(self, render):
        canvas = Canvas().resized(128, 64)
        gt = straight_line(x=0.05)
        closed = torch.tensor([False])
        pred = perturb(gt, closed, "slide", 0.5, seed=0)
        _, grad = dice_and_grad(pred, gt, torch.tensor([0]), canvas, render)
        # interior points lie on the ground truth: their gradient vanishes
        assert bool((grad[0, 2:-2].norm(dim=-1) < 1e-4).all())
        s = summarize(point_quality(pred, grad, gt))
        assert s["right_idx"] < 0.25

    def test_polygon_shift_along_normal(self, render):
        canvas = Canvas().resized(256, 128)
        ring = resample(torch.tensor([[[-3.0, -2.0], [3.0, -2.0], [3.0, 2.0], [-3.0, 2.0], [-3.0, -2.0]]],
                                     dtype=torch.float64), 20)
        pred = ring + torch.tensor([0.0, 0.3], dtype=torch.float64)
        _, grad = dice_and_grad(pred, ring, torch.tensor([1]), canvas, render, tau_polygon=4.0)
        # the bottom and top edges (points strictly inside them) are pushed down
        down = grad[0, :, 1] > 0
        ys = pred[0, :, 1]
        xs = pred[0, :, 0]
        on_h_edge = (((ys - 2.3).abs() < 1e-9) | ((ys + 1.7).abs() < 1e-9)) & (xs.abs() < 2.9)
        assert int(on_h_edge.sum()) >= 8
        assert bool(down[on_h_edge].all())


def test_fast_and_dense_give_the_same_metrics():
    canvas = Canvas().resized(128, 64)
    el = synthetic_like()
    pred = perturb(el.gt, el.closed, "jitter", 0.25, seed=3)
    _, g_fast = dice_and_grad(pred, el.gt, el.labels, canvas, FAST)
    _, g_dense = dice_and_grad(pred, el.gt, el.labels, canvas, reference.render_elements)
    # a closed ring repeats its first point: pixels nearest to that vertex tie between segments,
    # and the two renderers split that subgradient differently between points 0 and P - 1
    # (geomap: the smaller segment index; torch.amin: evenly). Compare per physical vertex.
    def merged(g):
        g = g.clone()
        g[2, 0] += g[2, -1]
        g[2, -1] = 0
        return g
    assert torch.allclose(merged(g_fast), merged(g_dense), rtol=1e-5, atol=1e-10)
    assert torch.allclose(g_fast[:2], g_dense[:2], rtol=1e-5, atol=1e-10)


def synthetic_like():
    """Two curved lines and a crossing, made by hand (metres)."""
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    a = torch.stack([-5 + 3 * torch.sin(3 * t), -20 + 40 * t], -1)
    b = torch.stack([-12 + 24 * t, 5 + 4 * t ** 2], -1)
    ring = geometry.resample(torch.tensor([[[-4.0, 10.0], [4.0, 10.0], [4.0, 13.0], [-4.0, 13.0], [-4.0, 10.0]]],
                                          dtype=torch.float64), 20)[0]
    gt = torch.stack([a, b, ring])
    labels = torch.tensor([0, 2, 1])
    return studies.Elements(gt, labels, torch.tensor([False, False, True]), ["hand"] * 3)


# ----------------------------------------------------------------------------------------
# geometry helpers vs independent references
# ----------------------------------------------------------------------------------------
def test_resample_matches_geomap_data():
    from geomap.data import resample_polyline
    rng = np.random.default_rng(0)
    pts = np.cumsum(rng.normal(size=(4, 7, 2)), axis=1)
    ours = resample(torch.as_tensor(pts), 20).numpy()
    ref = np.stack([resample_polyline(p, 20) for p in pts])
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_nearest_on_polyline_vs_dense_sampling():
    rng = np.random.default_rng(1)
    line = torch.as_tensor(np.cumsum(rng.normal(size=(2, 6, 2)), axis=1))
    q = torch.as_tensor(rng.normal(size=(2, 9, 2)) * 2)
    near = nearest_on_polyline(q, line)
    dense = resample(line, 20001)                                         # ~ every 0.001 of the length
    d_ref = torch.cdist(q, dense).min(dim=-1).values
    assert torch.allclose((near - q).norm(dim=-1), d_ref, atol=2e-3)


def test_chamfer_hand_case():
    a = straight_line(n=2, y0=0.0, y1=10.0)
    assert float(chamfer(a, a)) == pytest.approx(0.0, abs=1e-12)
    assert float(chamfer(a, a + torch.tensor([0.3, 0.0], dtype=torch.float64))) == pytest.approx(0.3)
    # a line and its first half, both sampled at 100 points: brute force over the samples
    half = straight_line(n=2, y0=0.0, y1=5.0)
    p, g = np.linspace(0, 5, 100), np.linspace(0, 10, 100)
    d = np.abs(p[:, None] - g[None, :])
    expected = 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())
    assert float(chamfer(half, a)) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("kind", sorted(geometry.PERTURBATIONS))
def test_perturbations(kind):
    el = synthetic_like()
    out = perturb(el.gt, el.closed, kind, seed=5)
    again = perturb(el.gt, el.closed, kind, seed=5)
    assert torch.equal(out, again)
    assert torch.allclose(out[2, 0], out[2, -1])                        # rings stay closed
    d = (out - el.gt).norm(dim=-1)
    mag = geometry.PERTURBATIONS[kind][1]
    if kind == "shift":
        assert torch.allclose(d, torch.full_like(d, mag))
    elif kind == "rotate":
        assert float(d[:, 0].abs().max()) == 0.0                          # pivot: the first point
        assert torch.allclose(d.max(dim=1).values, torch.full((3,), mag, dtype=d.dtype), rtol=0.01)
    elif kind == "bend":
        assert float(d.max()) == pytest.approx(mag, rel=0.05)
        assert float((d > 0.01).sum(dim=1).max()) <= 7                    # local
    elif kind == "slide":
        # rings: every point stays on the ring; lines: interior points stay on the line
        near = nearest_on_polyline(out, el.gt)
        assert float((near - out).norm(dim=-1)[2].max()) < 1e-9
        assert float((near - out).norm(dim=-1)[:, 1:-1].max()) < 1e-9
        spacing = geometry.arc_length(el.gt) / 19
        assert float(d[0, 5]) == pytest.approx(float(0.5 * spacing[0]), rel=0.2)
    with pytest.raises(ValueError, match="kind"):
        perturb(el.gt, el.closed, "twist")


def test_raster_iou_hand_cases():
    g = np.array([[[0.0, -10.0], [0.0, 10.0]]])
    assert raster_iou(g, g, np.array([False]))[0] == 1.0
    # 1 px (0.125 m) lateral: dilated strips of 5 columns overlap in 4 of 6
    assert raster_iou(g + [0.125, 0.0], g, np.array([False]))[0] == pytest.approx(4 / 6, abs=0.01)
    assert raster_iou(g + [0.625, 0.0], g, np.array([False]))[0] == 0.0
    sq = np.array([[[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0], [-2.0, -2.0]]])
    # filled 4 m squares (32 px + dilation), shifted by 2 m along x: (36-16+1)/(36+16+1) in columns
    iou = raster_iou(sq + [2.0, 0.0], sq, np.array([True]))[0]
    assert iou == pytest.approx(21 / 53, abs=0.01)


# ----------------------------------------------------------------------------------------
# fitting
# ----------------------------------------------------------------------------------------
def test_equivalent_orders_and_direction():
    g = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]])
    orders = fit.equivalent_orders(g, torch.tensor([False]))
    assert torch.equal(orders[0, 1], g[0].flip(0))
    straight = fit.direction_loss(g)
    assert float(straight) == 0.0


@pytest.mark.parametrize("render", [RENDERERS[-1]])      # geomap's renderer (the dense one is slow)
def test_fit_recovers_a_shift(render):
    canvas = Canvas().resized(64, 32)
    el = synthetic_like().subset(torch.tensor([True, True, False]))
    start = perturb(el.gt, el.closed, "shift", 0.5, seed=0)
    for loss in ("l1", "l1+render"):
        out = fit.fit(start, el.gt, el.labels, el.closed, canvas, render, loss=loss, steps=30, lr=0.03, tol=0.1)
        assert bool((out["chamfer"] < out["chamfer0"] * 0.5).all()), loss
        assert int(out["steps_to_tol"].max()) <= 30
    # the reversed ground truth is as good a target for L1 (permutation equivalence)
    out = fit.fit(start, el.gt.flip(1), el.labels, el.closed, canvas, render, loss="l1", steps=30, lr=0.03)
    assert bool((out["chamfer"] < 0.1).all())
    with pytest.raises(ValueError, match="loss"):
        fit.fit(start, el.gt, el.labels, el.closed, canvas, render, loss="l2", steps=1)


def test_peak_memory_helper_sees_an_allocation():
    def work():
        x = torch.ones(1024, 1024)      # 4 MiB
        y = x * 2                        # + 4 MiB
        return float(y.sum())
    peak = studies._peak_cpu_bytes(work)
    assert 8 * 2 ** 20 <= peak < 64 * 2 ** 20


def test_tau_scaling():
    assert studies.tau_px(2.0, (128, 64), "px") == 2.0
    assert studies.tau_px(2.0, (128, 64), "metres") == pytest.approx(0.5)
    assert studies.tau_px(2.0, (512, 256), "metres", squared=False) == pytest.approx(4.0)
    assert studies.sigma_m(2.0, (256, 128)) == pytest.approx(60 / 256)


def test_doctests_of_the_sweep_modules():
    for mod in (geometry, gradients, backend, fit, studies):
        res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS)
        assert res.failed == 0, mod.__name__


# ----------------------------------------------------------------------------------------
# real data: Argoverse 2 elements through geomap.data
# ----------------------------------------------------------------------------------------
DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def test_real_av2_elements_one_pixel_shift():
    if not (DATA / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede").is_dir():
        pytest.skip(f"Argoverse 2 sample log not found under {DATA.resolve()}")
    cfg = studies.Config(lines_per_source=6, polys_per_source=2, av2_virtual=2)
    el, notes = studies.load_elements(("av2",), cfg, DATA.resolve())
    assert len(el) == 8 and int(el.closed.sum()) == 2, notes
    assert torch.allclose(el.gt[el.closed][:, 0], el.gt[el.closed][:, -1])       # rings closed
    assert float(el.gt.abs()[..., 0].max()) <= 15 + 1e-6 and float(el.gt.abs()[..., 1].max()) <= 30 + 1e-6
    lines = el.subset(~el.closed)
    canvas = Canvas().resized(256, 128)
    pred = perturb(lines.gt, lines.closed, "shift", canvas.metres_per_pixel[0], seed=0)   # 1 px
    _, grad = dice_and_grad(pred, lines.gt, lines.labels, canvas, FAST)
    s = summarize(point_quality(pred, grad, lines.gt))
    assert s["cos"] > 0.9 and s["right"] > 0.95 and s["vanish"] == 0.0


# ----------------------------------------------------------------------------------------
# smoke: the whole script on a tiny configuration
# ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_smoke_tiny_run(tmp_path, monkeypatch):
    cfg = studies.Config(resolutions=[(32, 16), (64, 32)], taus=[2.0], poly_taus=[4.0], shift_mags=[0.5],
                         lines_per_source=3, polys_per_source=1, synthetic_frames=6, fit_steps=3,
                         dir_resolutions=[(64, 32)], aware_shifts=[2.0], euclid_taus=[2.0], euclid_lines=2,
                         cost_elements=4, cost_repeats=1, dense_budget_mb=50)
    args = rs.build_argparser().parse_args(["--quick", "--sources", "synthetic", "--out", str(tmp_path), "--quiet"])
    res = rs.run(args, cfg)
    assert res["elements"].closed.any(), "the tiny run must include a crossing (polygon studies)"
    assert len(res["aware"]) == 4 and len(res["poly"]) > 0
    path = rs.write_results(res, args)
    text = path.read_text()
    for title in ("## 1.", "## 2.", "## 3.", "## 4.", "## 5.", "## 6.", "## 7.", "## 8.", "<!-- reading -->"):
        assert title in text
    assert len(list(tmp_path.glob("*.png"))) == 4
    # pooled values are real numbers in range
    for r in res["grad_px"]:
        assert -1.0 <= r["cos"] <= 1.0 and 0.0 <= r["right"] <= 1.0
    # the reading block survives a re-run
    path.write_text(text.replace("(Write the reading", "KEEP ME (Write the reading"))
    rs.write_results(res, args)
    assert "KEEP ME" in path.read_text()
    check_default_output_folder(res, tmp_path, monkeypatch)


def check_default_output_folder(res, tmp_path, monkeypatch):
    """Without --out the results go to the untracked runs/resolution_sweep/, and the last line says where."""
    import contextlib
    import io
    import subprocess

    root = Path(rs.__file__).resolve().parents[1]
    assert rs.DEFAULT_OUT == root / "runs" / "resolution_sweep"
    if (root / ".git").exists():
        done = subprocess.run(["git", "check-ignore", "-q", str(rs.DEFAULT_OUT / "resolution_sweep_quick.md")],
                              cwd=root)
        assert done.returncode == 0, "runs/resolution_sweep/ must be ignored by git"
    monkeypatch.setattr(rs, "DEFAULT_OUT", tmp_path / "default")
    monkeypatch.setattr(rs, "run", lambda args: res)
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert rs.main(["--quick", "--sources", "synthetic", "--quiet", "--no-plots"]) == 0
    last = stdout.getvalue().strip().splitlines()[-1]
    assert last == (f"results written to {tmp_path / 'default' / 'resolution_sweep_quick.md'} "
                    "(not the committed results: --out benchmarks/results updates those)")
