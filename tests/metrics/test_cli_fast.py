"""A fast ``geomap`` command line: what it imports, and the fast paths equal the plain ones.

The import checks run the command in a fresh interpreter (``python -X importtime``), so they see
exactly what a user's shell sees.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from geomap._io import gc_paused, read_frames
from geomap.cli import COMMANDS, main
from geomap.cli._values import int_range
from geomap.data import MapFrame
from geomap.metrics.chamfer import _searchsorted_rows

ROOT = Path(__file__).resolve().parents[2]


def _imported(*args):
    """Top-level module names imported by ``python -m geomap ARGS`` (and its exit code)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "geomap", *args], capture_output=True,
                       text=True, env=env, cwd=ROOT)
    names = {line.split("|")[-1].strip().split(".")[0] for line in r.stderr.splitlines()
             if line.startswith("import time:") and "|" in line}
    return names, r.returncode


def test_help_and_version_import_no_torch_and_no_command_module():
    names, rc = _imported("--help")
    assert rc == 0 and "geomap" in names and "torch" not in names and "numpy" not in names
    names, rc = _imported("eval", "--help")
    assert rc == 0 and "torch" not in names


def test_eval_imports_no_torch(tmp_path):
    p = tmp_path / "f.json"
    p.write_text(json.dumps([{"gt": [{"class": 0, "pts": [[0, 0], [0, 9]]}, {"class": 1, "pts": [[0, 0], [3, 0], [3, 3]]}],
                              "dt": [{"class": 0, "pts": [[0.2, 0], [0.2, 9]], "score": 0.7}]}]))
    names, rc = _imported("eval", "raster", str(p), "--quiet")
    assert rc == 0 and "torch" not in names and "shapely" not in names and "cv2" in names
    names, rc = _imported("eval", "chamfer", str(p), "--quiet")
    assert rc == 0 and "torch" not in names and "shapely" in names


def test_version_and_required_subcommands(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == "geomap 0.1.0"
    assert main([]) == 2 and "required: COMMAND" in capsys.readouterr().err
    assert main(["eval"]) == 2 and "required: METRIC" in capsys.readouterr().err
    assert main(["data"]) == 2 and "required: SOURCE" in capsys.readouterr().err
    assert main(["eval", "raster", "x.json", "--workers", "0"]) == 2
    assert "--workers: expected an integer in [1, 256], got 0" in capsys.readouterr().err


def test_every_command_has_a_module_that_registers_it():
    import importlib

    registered = set()
    for module in {m for m, _ in COMMANDS.values()}:
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        assert all(COMMANDS[name][0] == module for name in sub.choices)  # each in the table, with its module
        registered |= set(sub.choices)
    assert registered == set(COMMANDS)


def test_int_range():
    assert int_range(0)("0") == 0 and int_range(1, 3)("3") == 3
    for text in ("-1", "x", "4"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected an integer in \\[0, 3\\]"):
            int_range(0, 3)(text)


def test_searchsorted_rows_equals_numpy_per_row():
    rng = np.random.default_rng(0)
    for trial in range(200):
        n, m, k = int(rng.integers(1, 30)), int(rng.integers(1, 25)), int(rng.integers(1, 110))
        if trial % 2:  # integer values: many ties between and within rows
            a = np.sort(rng.integers(0, 6, (n, m)).astype(float), axis=1)
            v = np.sort(rng.integers(-1, 7, (n, k)).astype(float), axis=1)
        else:
            a = np.cumsum(rng.uniform(0, 2, (n, m)), axis=1)
            v = np.sort(rng.uniform(-1, a[:, -1:] + 1, (n, k)), axis=1)
        want = np.stack([np.searchsorted(a[r], v[r], side="right") for r in range(n)])
        assert np.array_equal(_searchsorted_rows(a, v), want)


def test_collector_paused_while_reading_and_restored(tmp_path):
    p = tmp_path / "f.json"
    p.write_text(json.dumps([{"gt": [], "dt": []}]))
    seen = []
    real = MapFrame.from_toolkit.__func__

    def spy(cls, d, index=None):
        seen.append(gc.isenabled())
        return real(cls, d, index)

    MapFrame.from_toolkit = classmethod(spy)
    try:
        assert len(read_frames(p)) == 1
    finally:
        MapFrame.from_toolkit = classmethod(real)
    assert seen == [False] and gc.isenabled()
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()  # a collector that was off stays off
    finally:
        gc.enable()


def test_lazy_packages():
    import geomap
    import geomap.render

    assert "soft_polyline" in dir(geomap.render) and geomap.render.soft_polyline.__name__ == "soft_polyline"
    assert geomap.Canvas().size == (256, 128) and geomap.data.MapFrame is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        geomap.render.nope  # noqa: B018


def test_default_workers_two_for_large_raster_runs_only(tmp_path, monkeypatch):
    import geomap.metrics.chamfer as chamfer
    import geomap.metrics.raster as raster
    from geomap.cli import eval_cmd

    seen = {}
    real_r, real_c = raster.ap_raster, chamfer.ap_chamfer
    monkeypatch.setattr(raster, "ap_raster", lambda f, **kw: seen.setdefault("raster", kw["workers"]) and real_r(f, **kw))
    monkeypatch.setattr(chamfer, "ap_chamfer", lambda f, **kw: seen.setdefault("chamfer", kw["workers"]) and real_c(f, **kw))
    frame = {"gt": [{"class": 0, "pts": [[0, 0], [5, 5]]}], "dt": [{"class": 0, "pts": [[0, 0], [5, 5]], "score": 0.9}]}
    p = tmp_path / "f.json"
    p.write_text(json.dumps([frame] * 3))
    assert main(["eval", "all", str(p), "--quiet"]) == 0
    assert seen == {"raster": 1, "chamfer": 1}  # 3 frames: no pool
    monkeypatch.setattr(eval_cmd, "RASTER_WORKERS_MIN_FRAMES", 2)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)  # a 2-core machine, whatever runs the test
    seen.clear()
    assert main(["eval", "all", str(p), "--quiet"]) == 0
    assert seen == {"raster": 2, "chamfer": 1}
    seen.clear()
    assert main(["eval", "all", str(p), "--quiet", "--workers", "1"]) == 0
    assert seen == {"raster": 1, "chamfer": 1}  # an explicit count wins
