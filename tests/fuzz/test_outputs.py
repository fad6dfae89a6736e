"""Nothing lost, whatever the user types: no command writes onto a file it reads or into a dataset
folder it reads, and an interrupted write leaves nothing behind for long.

Every case reads the files on disk afterwards: the input folder byte for byte as before, no
output, no temporary file.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from tests.data import sensor_fixtures as fx

from .conftest import error_lines, run_cli

ROOT = Path(__file__).resolve().parents[2]
AV2 = ROOT / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def refused(argv, folder: Path, option: str = "--out"):
    before = snapshot(folder)
    rc, err = run_cli(argv)
    lines = error_lines(err)
    assert rc == 2 and len(lines) == 1 and option in lines[0] and "Traceback" not in err, err
    assert snapshot(folder) == before, "an input file changed"
    assert not [p for p in folder.rglob(".*.tmp*")], "a temporary file was left"
    return lines[0]


@pytest.fixture(scope="module")
def av2_log(tmp_path_factory):
    if not AV2.is_dir():
        pytest.skip("the Argoverse 2 sample log is not available")
    log = tmp_path_factory.mktemp("av2") / AV2.name
    shutil.copytree(AV2, log)
    return log


@pytest.fixture(scope="module")
def sensor_log(tmp_path_factory):
    return fx.write_av2(tmp_path_factory.mktemp("av2_sensor")).log


@pytest.fixture(scope="module")
def nuscenes_root(tmp_path_factory):
    return fx.write_nuscenes(tmp_path_factory.mktemp("nuscenes")).root


@pytest.mark.parametrize("target", ["frames.json", "map/frames.json", "city_SE3_egovehicle.feather",
                                    "map/../calibration/intrinsics.feather", "new/sub/frames.json"])
def test_data_av2_out_inside_the_log(av2_log, target):
    line = refused(["data", "av2", av2_log, "--quiet", "--out", av2_log / target], av2_log)
    assert "inside the input folder" in line


@pytest.mark.parametrize("target", ["frames.json", "city_SE3_egovehicle.feather", "sensors/cameras/f.json"])
def test_data_av2_sensor_out_inside_the_log(sensor_log, target):
    refused(["data", "av2-sensor", sensor_log, "--quiet", "--out", sensor_log / target], sensor_log)


def test_data_av2_sensor_out_through_a_symlink(sensor_log, tmp_path):
    link = tmp_path / "link"
    link.symlink_to(sensor_log, target_is_directory=True)
    refused(["data", "av2-sensor", sensor_log, "--quiet", "--out", link / "frames.json"], sensor_log)


@pytest.mark.parametrize("target", ["v1.0-mini/scene.json", "frames.json", "maps/expansion/boston-seaport.json"])
def test_data_nuscenes_out_inside_the_dataroot(nuscenes_root, target):
    refused(["data", "nuscenes", nuscenes_root, "--version", "v1.0-mini", "--split", "all", "--quiet",
             "--out", nuscenes_root / target], nuscenes_root)


def test_data_synthetic_out_inside_a_real_map(av2_log):
    refused(["data", "synthetic", "--frames", "2", "--real-map", av2_log, "--quiet", "--out", av2_log / "f.json"],
            av2_log)


def test_outside_the_input_is_written(av2_log, tmp_path):
    rc, err = run_cli(["data", "av2", av2_log, "--quiet", "--rate", "0.2", "--out", tmp_path / "f.json"])
    assert rc == 0, err
    assert (tmp_path / "f.json").is_file() and not list(tmp_path.glob(".*.tmp*"))


# -- temporary files of interrupted writes ----------------------------------------------------------
def _dead_pid() -> int:
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporaries_of_the_target_are_cleaned(tmp_path):
    """kill -9 during a write left a hidden temporary file forever: the next write of the same
    target removes those of dead writers, keeps a live writer's and other targets'."""
    out = tmp_path / "f.json"
    dead = tmp_path / f".f.json.{_dead_pid()}.abcd1234.tmp.json"
    live = tmp_path / f".f.json.{os.getppid()}.abcd1234.tmp.json"
    other = tmp_path / f".g.json.{_dead_pid()}.abcd1234.tmp.json"
    for p in (dead, live, other):
        p.write_bytes(b"x" * 2048)
    rc, err = run_cli(["data", "synthetic", "--frames", "1", "--quiet", "--out", out])
    assert rc == 0, err
    assert out.is_file() and not dead.exists() and live.exists() and other.exists()


def test_a_write_error_names_the_target_not_the_temporary(tmp_path, monkeypatch):
    import tempfile

    from geomap._io import write_json

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".f.json.1.x.tmp.json"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(PermissionError) as e:
        write_json({"a": 1}, tmp_path / "f.json")
    assert e.value.filename == str(tmp_path / "f.json") and ".tmp" not in str(e.value)
    rc, err = run_cli(["data", "synthetic", "--frames", "1", "--quiet", "--out", tmp_path / "f.json"])
    assert rc == 2 and error_lines(err) == [f"geomap: error: {tmp_path / 'f.json'}: Permission denied"], err


def test_predict_out_inside_the_data_folder(av2_log, tmp_path):
    ckpt = tmp_path / "c.pt"
    ckpt.write_bytes(b"not read: the output is refused first")
    refused(["predict", "--checkpoint", ckpt, "--data", av2_log, "--quiet", "--out", av2_log / "p.json"], av2_log)


def test_export3d_out_beside_the_ground_raster(av2_log, tmp_path):
    from geomap.data import synthetic_frame, write_frames

    frames = tmp_path / "f.json"
    write_frames([synthetic_frame(0)], frames)
    npy = next((av2_log / "map").glob("*ground_height*.npy"))
    sim2 = next((av2_log / "map").glob("*Sim2_city.json"))
    refused(["export3d", frames, "--ground-height", npy, "--sim2", sim2, "--quiet", "--out", av2_log / "map" / "f.glb"],
            av2_log)
