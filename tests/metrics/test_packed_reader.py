"""The fast toolkit packer and reader against the slow path (elements built, then packed)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from geomap._io import read_frames
from geomap.classes import DEFAULT_CLASSES, ClassTable
from geomap.cli import main
from geomap.data import MapFrame
from geomap.metrics import polyline_quality
from geomap.metrics._frames import iter_packed, pack_frame, pack_toolkit, pack_toolkit_fast, pack_toolkit_many
from geomap.metrics.io import read_packed
from tests.metrics import gen

FIELDS = ("gt_cls", "gt_off", "gt_pts", "dt_cls", "dt_score", "dt_off", "dt_pts")
EXT = ClassTable.nuscenes_extended()


def _slow(d, i, table=DEFAULT_CLASSES):
    return pack_frame(MapFrame.from_toolkit(d, i), i, table)


def _same(a, b):
    assert (a.index, a.token) == (b.index, b.token)
    for k in FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and x.shape == y.shape and x.flags.c_contiguous == y.flags.c_contiguous, k
        np.testing.assert_array_equal(x, y, err_msg=k)


def _valid_frames():
    rng = np.random.default_rng(3)
    frames = gen.make_frames(5, 6, many=True)
    frames[0]["gt"].append({"class": 2, "pts": rng.integers(-30, 30, (5, 2)).tolist()})  # ints
    frames[0]["dt"].append({"class": 0, "pts": [[1, 2], [3.5, 4]], "score": 1})  # mixed, an int score
    frames[1]["gt"].append({"class": 1, "pts": []})  # no points
    frames[1]["dt"].append({"class": 1, "pts": [], "score": 0.25})
    frames[2] = {"gt": [{"class": 0, "pts": [[]]}], "dt": [], "sample_token": None}  # (1, 0): no points
    frames[3].update(sample_token="tok3", ego_pose=np.eye(4).tolist(), meta={"city": "x"})
    frames[4]["dt"].append({"class": 0, "pts": [[999_999, 0.5], [-3, 7]], "score": 0.5})  # large (the coordinate limit is 1e6 m)
    frames[5]["gt"].append({"class": 0, "pts": [[-1e6, 0.5]]})  # at the coordinate limit
    frames.append({"gt": [], "dt": []})
    return frames


def test_fast_packer_equals_the_slow_path_on_valid_frames():
    frames = _valid_frames()
    fast = 0
    for i, d in enumerate(frames):
        _same(pack_toolkit(d, i, DEFAULT_CLASSES, bools_absent=True), _slow(d, i))
        fast += pack_toolkit_fast(d, i, DEFAULT_CLASSES, True) is not None
    assert fast == len(frames) - 1  # only [[]] went the slow way
    assert sum(len(f["gt"]) + len(f["dt"]) for f in frames) > 300
    assert pack_toolkit_fast(frames[0], 0, DEFAULT_CLASSES, False) is None  # no guarantee: slow path


def _el(pts=((0, 0), (1, 1)), cls=0, **kw):
    return {"class": cls, "pts": [list(p) for p in pts] if isinstance(pts, tuple) else pts, **kw}


BAD = {  # each frame must be refused with exactly the slow path's error
    "string in pts": {"gt": [_el([["a", 1], [0, 0]])], "dt": []},
    "pts a string": {"gt": [_el("ab")], "dt": []},
    "pts an object": {"gt": [_el({})], "dt": []},
    "pts a number": {"gt": [_el(5)], "dt": []},
    "row an object": {"gt": [_el([{"x": 1, "y": 2}])], "dt": []},
    "nested too deep": {"gt": [_el([[[0, 0], [1, 1]]])], "dt": []},
    "ragged": {"gt": [_el([[0, 0], [1]])], "dt": []},
    "three columns": {"gt": [_el([[0, 0, 0]])], "dt": []},
    "flat": {"gt": [_el([0, 1])], "dt": []},
    "nan": {"gt": [_el([[math.nan, 0], [1, 1]])], "dt": []},
    "inf in dt": {"gt": [], "dt": [_el([[0, math.inf]], score=0.5)]},
    "huge int": {"gt": [_el([[2 ** 64, 1]])], "dt": []},
    "huge int and a float": {"gt": [_el(), _el([[2 ** 64, 0.5]])], "dt": []},
    "null in pts": {"gt": [_el([[None, 1]])], "dt": []},
    "bool class": {"gt": [_el(cls=True)], "dt": []},
    "float class": {"gt": [_el(cls=1.0)], "dt": []},
    "string class": {"gt": [_el(cls="0")], "dt": []},
    "unknown class": {"gt": [_el(), _el(cls=7)], "dt": []},
    "negative class": {"gt": [], "dt": [_el(cls=-1, score=0.5)]},
    "huge class": {"gt": [_el(cls=2 ** 70)], "dt": []},
    "missing score": {"gt": [], "dt": [_el()]},
    "null score": {"gt": [], "dt": [_el(score=None)]},
    "string score": {"gt": [], "dt": [_el(score="0.5")]},
    "nan score": {"gt": [], "dt": [_el(score=math.nan)]},
    "missing pts": {"gt": [{"class": 0}], "dt": []},
    "element a list": {"gt": [[0, 0]], "dt": []},
    "gt an object": {"gt": {"class": 0}, "dt": []},
    "bad ego_pose": {"gt": [_el()], "dt": [], "ego_pose": [[1, 2]]},
    "nan ego_pose": {"gt": [], "dt": [], "ego_pose": (np.eye(4) * math.nan).tolist()},
    "int token": {"gt": [], "dt": [], "sample_token": 5},
    "meta a list": {"gt": [], "dt": [], "meta": []},
    "bools with the flag off": {"gt": [_el([[True, False], [False, True]])], "dt": []},
}


def _error(fn):
    with pytest.raises((TypeError, ValueError)) as e:
        fn()
    return type(e.value), str(e.value)


@pytest.mark.parametrize("case", BAD)
def test_malformed_frames_raise_the_slow_paths_error(case):
    d = BAD[case]
    flag = case != "bools with the flag off"
    assert pack_toolkit_fast(d, 4, DEFAULT_CLASSES, flag) is None
    want = _error(lambda: _slow(d, 4))
    assert _error(lambda: pack_toolkit(d, 4, DEFAULT_CLASSES, bools_absent=flag)) == want
    assert _error(lambda: pack_toolkit(d, 4, DEFAULT_CLASSES)) == want


def test_bools_mixed_into_numbers_go_the_slow_way():
    d = {"gt": [_el([[True, 1.5], [0, 0]])], "dt": []}  # MapElement accepts a mixed row
    assert pack_toolkit_fast(d, 0, DEFAULT_CLASSES, False) is None
    _same(pack_toolkit(d, 0, DEFAULT_CLASSES), _slow(d, 0))


def _write(tmp_path, name, obj):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def test_whole_file_packer_equals_frame_by_frame():
    frames = _valid_frames()
    doubtful = [i for i, d in enumerate(frames) if pack_toolkit_fast(d, i, DEFAULT_CLASSES, True) is None]
    assert doubtful == [2]
    assert pack_toolkit_many(frames, DEFAULT_CLASSES, True) is None  # one doubt: frame by frame
    ok = [d for i, d in enumerate(frames) if i not in doubtful]
    many = pack_toolkit_many(ok, DEFAULT_CLASSES, True)
    assert len(many) == len(ok)
    for i, (a, d) in enumerate(zip(many, ok)):
        _same(a, _slow(d, i))
        _same(a, pack_toolkit_fast(d, i, DEFAULT_CLASSES, True))
    assert pack_toolkit_many(ok, DEFAULT_CLASSES, False) is None  # no guarantee on booleans
    assert pack_toolkit_many(ok + [{"gt": []}], DEFAULT_CLASSES, True) is None  # a missing side
    assert pack_toolkit_many(ok, ClassTable({0: ("divider", "line")}), True) is None  # an unknown class


def test_reader_equals_read_frames_then_pack(tmp_path):
    frames = _valid_frames()
    for name, body in (("list.json", frames), ("wrapped.json", {"frames": frames})):
        p = _write(tmp_path, name, body)
        got = read_packed(p)
        assert len(got) == len(frames)
        for i, (a, f) in enumerate(zip(got, read_frames(p))):
            _same(a, pack_frame(f, i, DEFAULT_CLASSES))
    p = _write(tmp_path, "bools.json", [{"gt": [_el([[True, 1.5], [0, 0]])], "dt": []}])
    _same(read_packed(p)[0], _slow(json.loads(p.read_text())[0], 0))
    assert read_packed(_write(tmp_path, "empty.json", []), allow_empty=True) == []


FILE_ERRORS = {
    "empty": [],
    "not a list": {"gt": []},
    "not json": "[{",
    "duplicate key": '[{"gt": [], "dt": [], "gt": []}]',
    "missing dt": [{"gt": []}],
    "frame not an object": [[]],
    "duplicate tokens": [{"gt": [], "dt": [], "sample_token": "a"}, {"gt": [], "dt": [], "sample_token": "a"}],
    "bad element": [{"gt": [], "dt": []}, {"gt": [_el("ab")], "dt": []}],
    # the packing's own faults come after the file's (as reading first, then a metric packing)
    "unknown class, then a missing field": [{"gt": [_el(cls=7)], "dt": []}, {"gt": []}],
    "unknown class, then duplicate tokens": [{"gt": [_el(cls=7)], "dt": [], "sample_token": "a"},
                                             {"gt": [], "dt": [], "sample_token": "a"}],
}


@pytest.mark.parametrize("case", FILE_ERRORS)
def test_reader_file_errors_are_read_frames_errors(tmp_path, case):
    p = _write(tmp_path, "f.json", FILE_ERRORS[case])
    want = _error(lambda: read_frames(p))
    assert _error(lambda: read_packed(p)) == want and str(p) in want[1]


def test_reader_packing_errors_name_the_file(tmp_path):
    body = [{"gt": [], "dt": []}, {"gt": [_el(), _el(cls=3)], "dt": []}, {"gt": [], "dt": [_el(score=None)]}]
    p = _write(tmp_path, "f.json", body)
    assert len(read_frames(p)) == 3  # valid as frames: only the packing refuses them
    kind, msg = _error(lambda: read_packed(p))
    assert issubclass(kind, ValueError) and msg == f"{p}: {_error(lambda: _slow(body[1], 1))[1]}"
    assert "unknown class id 3" in msg
    kind, msg = _error(lambda: read_packed(p, EXT))  # the table knows class 3: the null score is next
    assert msg == f"{p}: {_error(lambda: _slow(body[2], 2, EXT))[1]}" and "needs a score" in msg
    with pytest.raises(FileNotFoundError, match="frames file not found"):
        read_packed(tmp_path / "missing.json")


def test_packed_frames_pass_through_checked_against_the_table():
    d = {"gt": [_el(), _el(cls=3)], "dt": [_el(cls=4, score=0.5)], "sample_token": "t"}
    packed = pack_toolkit(d, 2, EXT, bools_absent=True)
    (same,) = iter_packed([packed], EXT)
    assert same is packed  # not packed again
    want = _error(lambda: _slow(d, 2))  # the default table has no class 3
    assert _error(lambda: list(iter_packed([packed], DEFAULT_CLASSES))) == want
    frames = gen.make_frames(8, 4)
    packed = [pack_toolkit(f, i, DEFAULT_CLASSES, bools_absent=True) for i, f in enumerate(frames)]
    assert repr(polyline_quality(packed)) == repr(polyline_quality(frames))  # repr: nan == nan
    f = packed[0]
    assert f.checked[0] == DEFAULT_CLASSES.ids  # the packer's check is remembered ...
    f.gt_cls = np.full_like(f.gt_cls, 5)       # ... for those arrays only
    with pytest.raises(ValueError, match="unknown class id 5"):
        list(iter_packed([f], DEFAULT_CLASSES))


def test_eval_cli_prints_and_writes_what_it_did_before(tmp_path, capsys, monkeypatch):
    from geomap.cli import eval_cmd

    p = _write(tmp_path, "frames.json", gen.make_frames(13, 5))
    runs = {}
    for how in ("packed", "frames"):
        if how == "frames":  # the former reader: elements built, each metric and the quality packing them
            monkeypatch.setattr(eval_cmd, "_frames", lambda args: read_frames(args.frames))
        for metric in ("raster", "chamfer", "all"):
            out = tmp_path / f"{metric}.{how}.json"
            assert main(["eval", metric, str(p), "--out", str(out), "--quiet"]) == 0
            text = capsys.readouterr().out.replace(str(out), "OUT")
            runs[how, metric] = (text, out.read_bytes())
    for metric in ("raster", "chamfer", "all"):
        assert runs["packed", metric] == runs["frames", metric]
    assert "polyline quality" in runs["packed", "all"][0]
