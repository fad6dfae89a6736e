"""Property tests (hypothesis) of the soft rasterizers: range, translation, order invariance,
and agreement with the hard (OpenCV) rasterizers away from the edges."""
from __future__ import annotations

import os

import numpy as np
import shapely
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from geomap.render import hard
from geomap.render import reference as ref
from geomap.render import soft_polygon, soft_polyline


F64 = torch.float64
# GEOMAP_HYPOTHESIS_EXAMPLES=500 for a deeper local run; the suite default stays small and fast
SETTINGS = settings(max_examples=int(os.environ.get("GEOMAP_HYPOTHESIS_EXAMPLES", "40")), deadline=None)

coord = st.floats(min_value=-6.0, max_value=22.0, allow_nan=False, allow_infinity=False, width=64)
point_lists = st.lists(st.tuples(coord, coord), min_size=1, max_size=7)
sizes = st.tuples(st.integers(4, 15), st.integers(4, 15))
renderers = st.sampled_from([("line", True), ("line", False), ("polygon", True), ("polygon", False)])


def render(kind, squared, pts, size):
    if kind == "line":
        return soft_polyline(pts, size, 2.0 if squared else 1.0, squared=squared)
    return soft_polygon(pts, size, 4.0 if squared else 1.5, squared=squared)


@SETTINGS
@given(points=point_lists, size=sizes, mode=renderers)
def test_values_in_unit_interval(points, size, mode):
    pts = torch.tensor(points, dtype=F64)
    m = render(*mode, pts, size)
    assert m.shape == size
    assert torch.isfinite(m).all()
    assert float(m.min()) >= 0.0 and float(m.max()) <= 1.0


@SETTINGS
@given(points=point_lists, size=sizes, mode=renderers, shift=st.tuples(st.integers(-3, 3), st.integers(-3, 3)))
def test_integer_translation_translates_the_mask(points, size, mode, shift):
    pts = torch.tensor(points, dtype=F64)
    dx, dy = shift
    a = render(*mode, pts, size)
    b = render(*mode, pts + torch.tensor([dx, dy], dtype=F64), size)
    h, w = size
    # b[i, j] == a[i - dy, j - dx] wherever both pixels are on the canvas
    ai = slice(max(0, -dy), min(h, h - dy))
    aj = slice(max(0, -dx), min(w, w - dx))
    bi = slice(max(0, dy), min(h, h + dy))
    bj = slice(max(0, dx), min(w, w + dx))
    torch.testing.assert_close(b[bi, bj], a[ai, aj], atol=1e-9, rtol=0)


@SETTINGS
@given(points=point_lists, size=sizes, mode=renderers)
def test_reversing_the_order_changes_nothing(points, size, mode):
    pts = torch.tensor(points, dtype=F64)
    torch.testing.assert_close(render(*mode, pts.flip(0), size), render(*mode, pts, size), atol=1e-9, rtol=0)


@SETTINGS
@given(points=point_lists, size=sizes, squared=st.booleans(), k=st.integers(0, 6))
def test_ring_start_point_changes_nothing(points, size, squared, k):
    pts = torch.tensor(points, dtype=F64)
    rolled = torch.roll(pts, k % len(points), 0)
    torch.testing.assert_close(render("polygon", squared, rolled, size), render("polygon", squared, pts, size),
                               atol=1e-9, rtol=0)


@SETTINGS
@given(points=point_lists, size=sizes, mode=renderers)
def test_matches_dense_reference(points, size, mode):
    kind, squared = mode
    pts = torch.tensor(points, dtype=F64)
    tau = (2.0 if squared else 1.0) if kind == "line" else (4.0 if squared else 1.5)
    dense = ref.dense_render(pts[None], size, tau, kind == "polygon", squared=squared)[0]
    torch.testing.assert_close(render(*mode, pts, size), dense, atol=1e-6, rtol=0)


# ----------------------------------------------------------------------------------------
# soft thresholded at 0.5 vs the hard rasterizers (geomap.render.hard), away from edges
# ----------------------------------------------------------------------------------------
def _edge_distance(pts, size, polygon):
    """Euclidean distance (H, W) from every pixel centre to the element's segments."""
    pix = ref.pixel_centres(size, F64, "cpu")
    a, b = ref.segments_of(pts, pts.shape[0], polygon)
    return ref.segment_distances(pix, a, b).min(1).values.sqrt().reshape(size)


@SETTINGS
@given(points=st.lists(st.tuples(st.floats(1.0, 30.0, width=64), st.floats(1.0, 30.0, width=64)),
                       min_size=3, max_size=7))
def test_soft_polygon_agrees_with_hard_polygon_except_along_edges(points):
    # OpenCV's fillPoly fills self-intersecting rings by its own rule, not even-odd: simple rings only
    assume(shapely.LinearRing(points).is_simple)
    size = (32, 32)
    pts = torch.tensor(points, dtype=F64)
    soft = (soft_polygon(pts, size) > 0.5).numpy()
    # OpenCV's integer coordinates are pixel centres: shift by -0.5, keep 4 fractional bits
    filled = np.asarray(hard.hard_polygon((pts - 0.5).numpy(), size, shift=4)) > 0
    far = (_edge_distance(pts, size, True) > 1.5).numpy()  # fillPoly also inks pixels ~1 px outside
    assert (soft[far] == filled[far]).all()


@SETTINGS
@given(points=st.lists(st.tuples(st.floats(1.0, 30.0, width=64), st.floats(1.0, 30.0, width=64)),
                       min_size=2, max_size=6))
def test_soft_polyline_agrees_with_hard_polyline_except_along_edges(points):
    size = (32, 32)
    pts = torch.tensor(points, dtype=F64)
    # exp(-d^2 / 2) > 0.5  <=>  d < 1.18 px; a 1 px hard line covers d <~ 0.5..1 px
    soft = (soft_polyline(pts, size) > 0.5).numpy()
    drawn = np.asarray(hard.hard_polyline((pts - 0.5).numpy(), size, thickness=1, shift=4)) > 0
    dist = _edge_distance(pts, size, False).numpy()
    assert not (drawn & ~soft).any()                # every hard pixel is on the soft ridge
    assert soft[dist < 1.1].all() and not soft[dist > 1.25].any()
