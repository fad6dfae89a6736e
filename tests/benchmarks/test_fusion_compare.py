"""benchmarks/fusion_compare.py: importable, its table formatter and its shared training helper."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from benchmarks import fusion_compare, train_compare

ROOT = Path(__file__).resolve().parents[2]


def test_table_cells_name_each_class_and_the_mean():
    d = {"divider": 12.34, "ped_crossing": -1.0, "boundary": 5.0, "mean": 8.67}
    assert fusion_compare._fmt(d) == "12.3 / n/a / 5.0 / **8.7**"


def test_shares_the_training_helper_of_train_compare():
    assert fusion_compare.fit_fresh is train_compare.fit_fresh


def test_runs_as_a_script():
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "fusion_compare.py"), "--help"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "--inputs" in res.stdout
