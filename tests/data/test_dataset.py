"""MapDataset / collate_maps: shapes AND values against a direct recomputation."""
import numpy as np
import pytest
import torch

from geomap.classes import ClassTable
from geomap.data import (MapDataset, MapElement, MapFrame, SyntheticWorld, collate_maps, equivalent_permutations,
                         pad_targets, resample_polyline)
from geomap.render.canvas import Canvas


def _frame():
    return MapFrame(gt=[
        MapElement(0, [[0.0, -30.0], [0.0, 30.0]]),
        MapElement(1, [[-3.0, 0.0], [3.0, 0.0], [3.0, 3.0], [-3.0, 3.0], [-3.0, 0.0]]),
        MapElement(2, [[15.0, -30.0], [15.0, 0.0], [10.0, 30.0]]),
    ], sample_token="tok")


def test_smoke_values():
    ds = MapDataset([_frame()])
    it = ds[0]
    assert it["labels"].tolist() == [0, 1, 2] and it["token"] == "tok"
    assert it["points"].shape == (3, 20, 2) and it["points"].dtype == torch.float32
    assert it["perms"].shape == (3, 19, 20, 2) and it["perm_mask"].shape == (3, 19)
    assert it["perm_mask"].sum(1).tolist() == [2, 19, 2]
    # the divider x = 0 spans y -30..30: normalized x = 0.5, y = 0..1 in 19 equal steps
    np.testing.assert_allclose(it["points"][0, :, 0], 0.5)
    np.testing.assert_allclose(it["points"][0, :, 1], np.linspace(0, 1, 20), atol=1e-6)
    # values equal a direct recomputation with the public functions
    c = Canvas()
    for j, el in enumerate(_frame().gt):
        fixed = resample_polyline(el.points, 20)
        np.testing.assert_allclose(it["points"][j].numpy(), c.normalize(fixed), atol=1e-6)
        var = equivalent_permutations(fixed, closed=(el.class_id == 1))
        k = var.shape[0]
        np.testing.assert_allclose(it["perms"][j, :k].numpy(), c.normalize(var), atol=1e-6)
        # padding repeats variant 0
        np.testing.assert_allclose(it["perms"][j, k:].numpy(), np.broadcast_to(c.normalize(var[0]), (19 - k, 20, 2)),
                                   atol=1e-6)
        n = el.points.shape[0]
        assert it["dense_lengths"][j] == n
        np.testing.assert_allclose(it["dense"][j, :n].numpy(), c.normalize(el.points), atol=1e-6)
        np.testing.assert_allclose(it["dense"][j, n:].numpy(), np.broadcast_to(c.normalize(el.points[-1]), (5 - n, 2)),
                                   atol=1e-6)
    # denormalize round trip
    np.testing.assert_allclose(c.denormalize(it["dense"][2, :3].double().numpy()), _frame().gt[2].points, atol=1e-5)


def test_open_polygon_is_closed_and_ring_shifts_are_rings():
    f = MapFrame(gt=[MapElement(1, [[0, 0], [4, 0], [4, 4], [0, 4]])])  # no closing point
    it = MapDataset([f], num_points=9)[0]
    ring = it["points"][0]
    assert torch.equal(ring[0], ring[-1])
    # perimeter 16 in 8 steps of 2 m: corners are sample points
    np.testing.assert_allclose(Canvas().denormalize(ring.double().numpy())[:5],
                               [[0, 0], [2, 0], [4, 0], [4, 2], [4, 4]], atol=1e-5)
    assert torch.equal(it["perms"][0, :, 0], it["perms"][0, :, -1])


def test_both_orientations_and_empty_frame():
    ds = MapDataset([MapFrame(), _frame()], num_points=10, both_orientations=True)
    assert ds.num_variants == 18
    it = ds[0]
    assert it["labels"].shape == (0,) and it["points"].shape == (0, 10, 2)
    assert it["perms"].shape == (0, 18, 10, 2) and it["perm_mask"].shape == (0, 18)
    assert it["dense"].shape == (0, 1, 2) and it["dense_lengths"].shape == (0,)
    assert it["token"] == "0"
    assert ds[1]["perm_mask"].sum(1).tolist() == [2, 18, 2]


def test_line_only_table_has_two_variants():
    t = ClassTable({0: ("divider", "line"), 1: ("boundary", "line")})
    f = MapFrame(gt=[MapElement(0, [[0, 0], [1, 1]]), MapElement(1, [[0, 0], [1, 0], [0, 0]])])
    it = MapDataset([f], classes=t)[0]
    assert it["perms"].shape == (2, 2, 20, 2) and it["perm_mask"].all()


def test_collate():
    ds = MapDataset(SyntheticWorld(length=3))
    items = [ds[i] for i in range(3)]
    b = collate_maps(items)
    for k in ("labels", "points", "perms", "perm_mask", "dense", "dense_lengths", "frame", "token", "frames", "tokens"):
        assert len(b[k]) == 3
    for i in range(3):
        assert torch.equal(b["points"][i], items[i]["points"])
        assert b["tokens"][i] == items[i]["frame"].sample_token
    loader = torch.utils.data.DataLoader(ds, batch_size=2, collate_fn=collate_maps)
    first = next(iter(loader))
    assert torch.equal(first["labels"][1], items[1]["labels"])


def test_pad_targets_values():
    ds = MapDataset([_frame(), MapFrame(), MapFrame(gt=[MapElement(2, [[0, 0], [1, 1]])])])
    items = [ds[i] for i in range(3)]
    p = pad_targets(collate_maps(items))
    assert p["labels"].tolist() == [[0, 1, 2], [-1, -1, -1], [2, -1, -1]]
    assert p["mask"].tolist() == [[True] * 3, [False] * 3, [True, False, False]]
    assert p["points"].shape == (3, 3, 20, 2) and p["perms"].shape == (3, 3, 19, 20, 2)
    assert p["dense"].shape == (3, 3, 5, 2)
    for i, it in enumerate(items):
        n = it["labels"].shape[0]
        assert torch.equal(p["points"][i, :n], it["points"]) and torch.equal(p["perm_mask"][i, :n], it["perm_mask"])
        assert not p["perm_mask"][i, n:].any() and (p["points"][i, n:] == 0).all()
        m = it["dense"].shape[1]
        assert torch.equal(p["dense"][i, :n, :m], it["dense"])
        assert torch.equal(p["dense_lengths"][i, :n], it["dense_lengths"])


def test_exception():
    with pytest.raises(TypeError, match="frames: expected a sequence of MapFrame"):
        MapDataset(3)
    with pytest.raises(ValueError, match="num_points: expected an int >= 3"):
        MapDataset([_frame()], num_points=2)
    with pytest.raises(ValueError, match=r"gt\[0\]: class id 7 is not in the class table"):
        MapDataset([MapFrame(gt=[MapElement(7, [[0, 0], [1, 1]])])])[0]
    with pytest.raises(IndexError):
        MapDataset([_frame()])[1]
    with pytest.raises(ValueError, match="batch: expected a non-empty list"):
        collate_maps([])
