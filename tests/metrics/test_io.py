"""Readers and writers of the toolkit and MapTR layouts: round trips and clear errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from geomap.data import MapElement, MapFrame
from geomap.metrics import ap_chamfer, ap_raster, load_frames, load_maptr, save_frames, write_maptr
from geomap.metrics.io import write_json
from tests.metrics import gen


def _frames():
    return [MapFrame.from_toolkit(f, i) for i, f in enumerate(gen.make_frames(3, 5))]


def test_toolkit_round_trip(tmp_path):
    frames = _frames()
    save_frames(frames, tmp_path / "f.json")
    back = load_frames(tmp_path / "f.json")
    assert len(back) == len(frames)
    for a, b in zip(frames, back):
        assert [e.class_id for e in a.dt] == [e.class_id for e in b.dt]
        for x, y in zip(a.gt + a.dt, b.gt + b.dt):
            np.testing.assert_array_equal(x.points, y.points)
            assert x.score == y.score
    assert ap_raster(back) == ap_raster(frames)
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]


def test_maptr_round_trip_and_pairing(tmp_path):
    frames = _frames()
    for i, f in enumerate(frames):
        f.sample_token = f"tok{i}"
    write_maptr(frames, tmp_path / "pred.json", tmp_path / "gt.json")
    pred = json.loads((tmp_path / "pred.json").read_text())
    # predictions in reverse order: pairing is by token, not by position
    pred["results"] = dict(reversed(list(pred["results"].items())))
    (tmp_path / "pred.json").write_text(json.dumps(pred))
    back = load_maptr(tmp_path / "pred.json", tmp_path / "gt.json")
    assert [f.sample_token for f in back] == [f.sample_token for f in frames]
    assert ap_chamfer(back) == ap_chamfer(frames)
    v = pred["results"]["tok0"]["vectors"][0]
    assert set(v) == {"pts", "pts_num", "cls_name", "type", "confidence_level"}
    # the list-of-records variant of the submission
    pred["results"] = [{"sample_token": t, "vectors": r["vectors"]} for t, r in pred["results"].items()]
    (tmp_path / "pred2.json").write_text(json.dumps(pred))
    assert ap_chamfer(load_maptr(tmp_path / "pred2.json", tmp_path / "gt.json")) == ap_chamfer(frames)


def _write(tmp_path, name, obj):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


GT = {"GTs": [{"sample_token": "a", "vectors": [{"pts": [[0, 0], [1, 1]], "pts_num": 2, "cls_name": "divider",
                                                  "type": 0}]}]}
VEC = {"pts": [[0, 0], [1, 1]], "pts_num": 2, "cls_name": "divider", "type": 0, "confidence_level": 0.5}


@pytest.mark.parametrize("pred, message", [
    ({"results": {"b": {"vectors": [VEC]}}}, "no predictions for sample_token 'a'"),
    ({"results": {"a": {"vectors": [VEC]}, "b": {"vectors": []}}}, "sample_token 'b' has no ground truth"),
    ({"results": [{"sample_token": "a", "vectors": []}, {"sample_token": "a", "vectors": []}]},
     "duplicated sample_token 'a'"),
    ({"results": {"a": {"vectors": [{**VEC, "type": 5}]}}}, r"frame a, vectors\[0\], field 'type': unknown class id 5"),
    ({"results": {"a": {"vectors": [{k: v for k, v in VEC.items() if k != "confidence_level"}]}}},
     "missing field 'confidence_level'"),
    ({"results": {"a": {"vectors": [{**VEC, "pts": [[0, 0], [float("nan"), 1]]}]}}}, "field 'pts'"),
    ({"results": {"a": {"vectors": [{**VEC, "cls_name": "boundary"}]}}}, "does not match type 0"),
    ({"meta": {}}, "missing field 'results'"),
])
def test_maptr_errors(tmp_path, pred, message):
    p = _write(tmp_path, "pred.json", pred)
    g = _write(tmp_path, "gt.json", GT)
    with pytest.raises((ValueError, TypeError), match=message):
        load_maptr(p, g)


def test_toolkit_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_frames(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_frames(_write(tmp_path, "a.json", "[{"))
    with pytest.raises(TypeError, match="expected a list of frames"):
        load_frames(_write(tmp_path, "b.json", {"gt": []}))
    with pytest.raises(ValueError, match="frame 0: missing field 'dt'"):
        load_frames(_write(tmp_path, "c.json", [{"gt": []}]))
    with pytest.raises(ValueError, match=r"frame 1, dt\[0\]: missing field 'score'"):
        load_frames(_write(tmp_path, "d.json", [{"gt": [], "dt": []},
                                                  {"gt": [], "dt": [{"class": 0, "pts": [[0, 0], [1, 1]]}]}]))
    with pytest.raises(TypeError, match=r"frame 0, gt\[0\]"):
        load_frames(_write(tmp_path, "e.json", [{"gt": [{"class": "x", "pts": [[0, 0]]}], "dt": []}]))


def test_nothing_half_written(tmp_path):
    target = tmp_path / "r.json"
    target.write_text('{"old": 1}')
    with pytest.raises(TypeError):
        write_json({"bad": object()}, target)
    assert json.loads(target.read_text()) == {"old": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]
    with pytest.raises(ValueError, match="duplicated sample_token"):
        f = MapFrame(gt=[MapElement(0, [[0, 0], [1, 1]])], sample_token="t")
        write_maptr([f, f], tmp_path / "p.json", tmp_path / "g.json")
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "g.json").exists()
