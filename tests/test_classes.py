import pytest
import torch

from geomap.classes import DEFAULT_CLASSES, ClassTable


def test_default_table():
    t = DEFAULT_CLASSES
    assert t.ids == (0, 1, 2) and t.names == ("divider", "ped_crossing", "boundary")
    assert t.line_ids == (0, 2) and t.polygon_ids == (1,)
    assert t.num_classes == 3 and len(t) == 3


def test_extended_and_config_round_trip():
    t = DEFAULT_CLASSES.extended({3: ("stop_line", "line"), 5: ("carpark", "polygon")})
    assert t.polygon_ids == (1, 5) and t.num_classes == 6
    assert ClassTable.from_config(t.to_config()) == t
    assert ClassTable.from_config({"0": ["a", "line"]}).name(0) == "a"
    assert ClassTable.from_config([{"id": 1, "name": "b", "geometry": "polygon"}]).is_polygon(1)
    assert ClassTable.from_config(None) == DEFAULT_CLASSES


def test_polygon_mask():
    m = DEFAULT_CLASSES.polygon_mask(torch.tensor([[0, 1], [2, 1]]))
    assert m.tolist() == [[False, True], [False, True]]
    assert DEFAULT_CLASSES.polygon_mask(torch.zeros(0, dtype=torch.long)).shape == (0,)


@pytest.mark.parametrize("entries, msg", [
    ({0: ("a", "curve")}, "geometry"),
    ({0: ("a", "line"), 1: ("a", "line")}, "duplicated"),
    ({-1: ("a", "line")}, "non-negative"),
    ({}, "non-empty"),
])
def test_exception_bad_tables(entries, msg):
    with pytest.raises(ValueError, match=msg):
        ClassTable(entries)


def test_exception_unknown_ids():
    with pytest.raises(ValueError, match=r"expected one of \[0, 1, 2\], got 7"):
        DEFAULT_CLASSES.geometry(7)
    with pytest.raises(ValueError, match=r"got \[4\]"):
        DEFAULT_CLASSES.polygon_mask(torch.tensor([0, 4]))
    with pytest.raises(TypeError, match="labels"):
        DEFAULT_CLASSES.polygon_mask(torch.tensor([0.0]))
    with pytest.raises(ValueError, match="class name"):
        DEFAULT_CLASSES.id_of("tree")
