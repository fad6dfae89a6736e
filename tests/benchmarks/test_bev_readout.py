"""benchmarks/bev_readout.py: the table's columns and the picture from readout results."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_script(name: str):
    """The module of ``benchmarks/<name>.py`` (with ``benchmarks/`` on the path, as when run)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bev_readout():
    return load_script("bev_readout")


def _result(ap, prior):
    names = ["divider", "ped_crossing", "boundary"]
    return {"readout_ap": {"mean": ap, **dict.fromkeys(names, ap)},
            "prior_ap": {"mean": prior, "divider": prior, "ped_crossing": float("nan"), "boundary": prior},
            "ap_chamfer": 4.0, "ap_raster": 0.5,
            "_frame0": (np.random.rand(3, 10, 5), (np.random.rand(3, 10, 5) > 0.8).astype(float), names)}


def test_table_rows_say_the_gain_over_the_prior(bev_readout):
    lines = bev_readout.table({"floor": _result(15.6, 15.6), "raster": _result(72.9, 15.6)})
    assert lines[0].startswith("| run | AP_Chamfer | AP_raster | readout AP | prior AP | readout - prior")
    assert lines[2] == "| floor | 4.0 | 0.5 | 15.6 | 15.6 | +0.0 | 15.6 / 15.6 | 15.6 / - | 15.6 / 15.6 |"
    assert "| +57.3 |" in lines[3]


def test_picture_is_written(bev_readout, tmp_path):
    path = bev_readout.draw({"floor": _result(15.6, 15.6), "raster": _result(72.9, 15.6)}, tmp_path / "r.png")
    assert path.is_file() and path.stat().st_size > 1000


def test_last_val_reads_the_last_validation_record(bev_readout, tmp_path):
    log = tmp_path / "log.jsonl"
    log.write_text('{"kind": "val", "step": 1, "x": 1}\n{"kind": "train", "step": 2}\n{"kind": "val", "step": 3}\n')
    assert bev_readout.last_val(log)["step"] == 3
    assert bev_readout.last_val(tmp_path / "missing.jsonl") is None
