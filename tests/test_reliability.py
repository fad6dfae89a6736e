"""Bad or unusual input through the CLI and the API: a clear one-line error (exit 2) or the
right result, never a traceback, a partial file, an overwritten input or a silent wrong value.

Each test names the defect class it closes; each failed on the code before the fix.
"""
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from geomap.cli import main
from geomap.data import MapElement, MapFrame, synthetic_frame, write_frames

AV2 = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def run(argv, capsys):
    """``geomap ARGV`` in process: (exit code, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_error_line(err: str, *needles) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("synthetic:", "predict"))]
    assert len(lines) == 1 and lines[0].startswith("geomap: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def frames_file(tmp_path):
    """Two frames with ground truth and predictions (a toolkit file)."""
    frames = []
    for k in range(2):
        f = synthetic_frame(k)
        f.dt = [MapElement(e.class_id, e.points + 0.1, 0.9 * 0.8 ** i) for i, e in enumerate(f.gt)]
        frames.append(f)
    path = tmp_path / "frames.json"
    write_frames(frames, path)
    return path


# -- crashes on valid data --------------------------------------------------------------------
def test_chamfer_chunk_without_ground_truth():
    """A 32-frame chunk with predictions and no ground truth of any class raised IndexError.
    Frames 0-3: one divider each, predicted exactly (score 0.9); frames 4-43: one false
    positive each (score 0.5). By hand: 4 TPs ranked first, then 40 FPs -> AP 1."""
    from geomap.metrics import ap_chamfer

    line = [[0.0, -10.0], [0.0, 10.0]]
    frames = [MapFrame(gt=[MapElement(0, line)], dt=[MapElement(0, line, 0.9)]) for _ in range(4)]
    frames += [MapFrame(dt=[MapElement(0, [[5.0, -10.0], [5.0, 10.0]], 0.5)]) for _ in range(40)]
    res = ap_chamfer(frames, progress=False)
    assert res["divider"] == pytest.approx(1.0)


# -- tracebacks instead of clear errors: output paths ------------------------------------------
def _bad_outputs(tmp_path):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    return {"a directory": tmp_path, "under a file": afile / "x.out", "read-only fs": Path("/proc/geomap_x.out")}


@pytest.mark.parametrize("kind", ["a directory", "under a file", "read-only fs"])
def test_output_path_errors_are_one_line(tmp_path, frames_file, capsys, kind):
    """21 OSError tracebacks (directory, under a file, read-only) became one line, exit 2."""
    bad = _bad_outputs(tmp_path)[kind]
    commands = [["eval", "raster", frames_file, "--quiet", "--out", bad],
                ["data", "synthetic", "--frames", "1", "--quiet", "--out", bad],
                ["data", "show", frames_file, "--out", bad],
                ["export3d", frames_file, "--out", bad, "--quiet"]]
    if kind != "a directory":  # these write into a folder
        commands += [["eval", "raster", frames_file, "--quiet", "--plot", bad],
                     ["views", "--seed", "1", "--quiet", "--out", bad, "--image-size", "18", "32",
                      "--canvas-size", "20", "10"],
                     ["viz", frames_file, "--out", bad]]
    before = frames_file.read_bytes()
    for argv in commands:
        rc, _, err = run(argv, capsys)
        assert rc == 2, argv
        one_error_line(err)
    assert frames_file.read_bytes() == before
    assert not [p for p in tmp_path.rglob(".*.tmp*")]  # no temporary left behind


def test_bug_keeps_its_traceback(monkeypatch):
    """A TypeError/KeyError from inside is a bug: it is not hidden behind exit 2."""
    import geomap.cli.eval_cmd as ec

    def broken(args):
        raise KeyError("internal")

    monkeypatch.setattr(ec, "_frames", broken)
    with pytest.raises(KeyError):
        main(["eval", "raster", "x.json"])


def test_eval_refuses_to_overwrite_its_input(frames_file, capsys):
    before = frames_file.read_bytes()
    rc, _, err = run(["eval", "all", frames_file, "--out", frames_file, "--quiet"], capsys)
    assert rc == 2
    one_error_line(err, "also an input file")
    assert frames_file.read_bytes() == before
    rc, _, err = run(["data", "show", frames_file, "--out", frames_file], capsys)
    assert rc == 2 and frames_file.read_bytes() == before


# -- eval files: strict types ------------------------------------------------------------------
def _toolkit(tmp_path, frames, name="bad.json"):
    p = tmp_path / name
    p.write_text(frames if isinstance(frames, str) else json.dumps(frames))
    return p


GT = {"class": 0, "pts": [[0, 0], [1, 1]]}


@pytest.mark.parametrize("content, needles", [
    ([{"gt": [{"class": 0, "pts": [["0", "1"], ["1", "1"]]}], "dt": []}], ["gt[0]", "field 'pts'", "strings"]),
    ([{"gt": [GT], "dt": [{**GT, "score": "0.9"}]}], ["dt[0]", "field 'score'"]),
    ([{"gt": [GT], "dt": [{**GT, "score": "high"}]}], ["dt[0]", "field 'score'"]),
    ([{"gt": [{"class": 0, "pts": [[0, 0], [1]]}], "dt": []}], ["gt[0]", "field 'pts'", "ragged"]),
    ([{"gt": [GT], "dt": [], "sample_token": "a"}, {"gt": [GT], "dt": [], "sample_token": "a"}],
     ["frame 1", "sample_token", "unique"]),
    ('[{"gt": [], "dt": [], "gt": []}]', ["duplicate key 'gt'"]),
    ([], ["no frames"]),
])
def test_toolkit_eval_file_errors(tmp_path, capsys, content, needles):
    p = _toolkit(tmp_path, content)
    rc, out, err = run(["eval", "all", p, "--quiet"], capsys)
    assert rc == 2 and "mAP" not in out
    one_error_line(err, str(p), *needles)


def test_maptr_eval_file_errors(tmp_path, capsys):
    vec = {"pts": [[0, 0], [1, 1]], "pts_num": 2, "cls_name": "divider", "type": 0}
    gt = _toolkit(tmp_path, {"GTs": [{"sample_token": "a", "vectors": [vec]}]}, "gt.json")
    dup = '{"results": {"a": {"vectors": []}, "a": {"vectors": [%s]}}}' % json.dumps({**vec, "confidence_level": 1})
    for pred, needles in [(dup, ["duplicate key 'a'"]),
                          ({"results": {"a": {"vectors": [{**vec, "pts_num": 3, "confidence_level": 1}]}}},
                           ["field 'pts_num'", "3 does not match the 2 points"]),
                          ({"results": {"a": {"vectors": [{**vec, "confidence_level": "0.9"}]}}},
                           ["field 'confidence_level'"])]:
        p = _toolkit(tmp_path, pred, "pred.json")
        rc, _, err = run(["eval", "chamfer", "--pred", p, "--gt", gt, "--quiet"], capsys)
        assert rc == 2
        one_error_line(err, "pred.json", *needles)


# -- values validated where they enter ---------------------------------------------------------
def test_cli_values(tmp_path, frames_file, capsys):
    out = tmp_path / "o.json"
    for argv, needle in [(["data", "show", frames_file, "--frame", "-1", "--out", tmp_path / "k.png"], "--frame"),
                         (["data", "synthetic", "--frames", "0", "--out", out], "--frames"),
                         (["data", "av2", tmp_path, "--rate", "0", "--out", out], "--rate"),
                         (["data", "av2", tmp_path, "--rate", "nan", "--out", out], "--rate"),
                         (["predict", "--checkpoint", frames_file, "--frames", "0", "--out", out], "--frames"),
                         (["viz", frames_file, "--frame", "-1", "--out", tmp_path / "v"], "--frame"),
                         (["export3d", frames_file, "--frame", "-1", "--out", tmp_path / "k.glb"], "--frame")]:
        rc, _, err = run(argv, capsys)
        assert rc == 2, argv
        one_error_line(err, needle)
    assert not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a CPU-only machine")
def test_predict_cuda_without_gpu(tmp_path, frames_file, capsys):
    """Was an AssertionError from torch (train already gave a clear error)."""
    rc, _, err = run(["predict", "--checkpoint", frames_file, "--device", "cuda", "--out", tmp_path / "p.json"],
                     capsys)
    assert rc == 2
    one_error_line(err, "--device", "CUDA is not available")


def test_viz_log_given_a_frames_file(tmp_path, frames_file, capsys):
    """Was an AttributeError: a frames file is not a training log."""
    rc, _, err = run(["viz", "--log", frames_file, "--out", tmp_path / "c.png"], capsys)
    assert rc == 2
    one_error_line(err, str(frames_file), "line 1", "training-log record")
    assert not (tmp_path / "c.png").exists()


def test_quiet_hides_only_the_progress_bar(tmp_path, capsys):
    rc, out, err = run(["data", "synthetic", "--frames", "2", "--quiet", "--out", tmp_path / "s.json"], capsys)
    assert rc == 0 and "wrote 2 frames" in out and err == ""


def test_config_values_enter_validated():
    from geomap.engine.config import TrainConfig

    with pytest.raises(ValueError, match="train.lr: expected a finite number, got inf"):
        TrainConfig.from_dict({}, ["train.lr=.inf"])
    with pytest.raises(ValueError, match=r"data.train_frames: expected an integer in \(0, 1e\+07\], got 0"):
        TrainConfig.from_dict({}, ["data.train_frames=0"])


def test_squared_must_be_a_bool():
    from geomap.render import soft_polyline

    with pytest.raises(TypeError, match="squared: expected True or False, got str 'no'"):
        soft_polyline(torch.zeros(1, 2, 2), (8, 8), squared="no")


# -- export3d ----------------------------------------------------------------------------------
def test_huge_coordinates_one_rule_for_every_command(tmp_path, capsys):
    """export3d wrote a +-1e12 m ribbon that eval refused: every command reads frames through
    MapElement, whose coordinates stop at 1e6 m; the same message from each, nothing written."""
    from geomap.data.elements import MAX_COORD_M

    p = tmp_path / "f.json"
    p.write_text(json.dumps([{"gt": [{"class": 2, "pts": [[0, -5], [0, 5]]}, {"class": 0, "pts": [[-1e12, 0], [1e12, 0]]}],
                              "dt": []}]))
    argvs = {"export3d": ["export3d", p, "--out", tmp_path / "k.glb"],
             "eval": ["eval", "all", p, "--quiet", "--out", tmp_path / "r.json"],
             "show": ["data", "show", p, "--out", tmp_path / "k.png"],
             "viz": ["viz", p, "--out", tmp_path / "viz"]}
    for name, argv in argvs.items():
        rc, _, err = run(argv, capsys)
        assert rc == 2, (name, err)
        one_error_line(err, "f.json", "gt[1]", "within +-1e+06 m")
    assert not [q for q in tmp_path.rglob("*") if q.name != "f.json" and q.is_file()]
    write_frames([MapFrame(gt=[MapElement(0, [[-MAX_COORD_M, 0.0], [MAX_COORD_M, 0.0]])], dt=[])], p)
    rc, out, _ = run(["export3d", p, "--out", tmp_path / "k.glb"], capsys)
    assert rc == 0  # at the limit: accepted, the ribbon work stays bounded
    import trimesh

    assert len(trimesh.load(tmp_path / "k.glb").geometry["000_divider"].vertices) <= 2 * 20_002


@pytest.mark.skipif(not AV2.is_dir(), reason="Argoverse 2 sample log not available")
def test_export3d_ground_of_another_log(tmp_path, capsys):
    """A synthetic frame on an AV2 surface was placed 63 m up, labelled 'AV2 ground surface'."""
    npy = next((AV2 / "map").glob("*ground_height*.npy"))
    sim2 = next((AV2 / "map").glob("*Sim2_city.json"))
    p = tmp_path / "f.json"
    f = synthetic_frame(0)
    f.ego_pose = np.eye(4)
    write_frames([f], p)
    rc, _, err = run(["export3d", p, "--out", tmp_path / "k.glb", "--ground-height", npy, "--sim2", sim2], capsys)
    assert rc == 2 and not (tmp_path / "k.glb").exists()
    one_error_line(err, "not of the same log/city")
    f.meta = {"log_id": "another-log"}
    write_frames([f], p)
    rc, _, err = run(["export3d", p, "--out", tmp_path / "k.glb", "--ground-height", npy, "--sim2", sim2], capsys)
    assert rc == 2
    one_error_line(err, "another-log")


# -- atomic writes -----------------------------------------------------------------------------
def test_atomic_writers_leave_nothing_partial(tmp_path):
    from geomap._io import atomic_path, write_json

    target = tmp_path / "r.json"
    target.write_text('{"old": 1}')
    with pytest.raises(ValueError, match="non-finite"):
        write_json({"x": float("nan")}, target)
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text('{"half')
            raise RuntimeError("killed")
    assert json.loads(target.read_text()) == {"old": 1}
    assert sorted(os.listdir(tmp_path)) == ["r.json"]
    write_json({"new": 2}, target)
    assert json.loads(target.read_text()) == {"new": 2}
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_one_frame_reader():
    """geomap.data and geomap.metrics give the same reader and writer objects."""
    import importlib

    import geomap._io as io
    import geomap.data as gd
    import geomap.metrics as gm

    tr = importlib.import_module("geomap.engine.train")

    assert gd.read_frames is gm.load_frames is tr.read_frames_json is io.read_frames
    assert gd.write_frames is gm.save_frames is io.write_frames


# -- calibration and sensor files, checked where they are read -------------------------------------
@pytest.fixture(scope="module")
def sensor_log(tmp_path_factory):
    from tests.data import sensor_fixtures as fx

    return fx.write_av2(tmp_path_factory.mktemp("av2_sensor")).log


def _edit_table(path, **changes):
    """Rewrite a feather table with columns dropped (``col=None``) or set (``col=[values]``)."""
    import pyarrow as pa
    import pyarrow.feather as feather

    t = feather.read_table(path).to_pydict()
    for k, v in changes.items():
        if v is None:
            del t[k]
        else:
            t[k] = v
    feather.write_feather(pa.table(t), path)


def _sensor_copy(sensor_log, tmp_path):
    log = tmp_path / sensor_log.name
    shutil.copytree(sensor_log, log)
    return log


@pytest.mark.parametrize("table, change, needles", [
    ("intrinsics.feather", {"fx_px": None}, ["intrinsics.feather", "fx_px", "missing column"]),
    ("egovehicle_SE3_sensor.feather", {"qw": None}, ["egovehicle_SE3_sensor.feather", "qw"]),
    ("intrinsics.feather", "zero_f", ["intrinsics.feather", "ring_front_center", "fx_px", "> 0"]),
    ("egovehicle_SE3_sensor.feather", "zero_q", ["egovehicle_SE3_sensor.feather", "unit quaternion"]),
    ("intrinsics.feather", "truncate", ["intrinsics.feather", "not a readable feather file"]),
    ("egovehicle_SE3_sensor.feather", "truncate", ["egovehicle_SE3_sensor.feather", "not a readable"]),
])
def test_calibration_files_are_checked_where_read(sensor_log, tmp_path, capsys, table, change, needles):
    """A calibration feather missing a column crashed with KeyError in rig.py; a truncated one said
    'Not an Arrow file' without the file; fx = fy = 0 and a zero quaternion were accepted."""
    import pyarrow.feather as feather

    log = _sensor_copy(sensor_log, tmp_path)
    path = log / "calibration" / table
    n = feather.read_table(path).num_rows
    if change == "truncate":
        path.write_bytes(path.read_bytes()[:200])
    elif change == "zero_f":
        _edit_table(path, fx_px=[0.0] * n, fy_px=[0.0] * n)
    elif change == "zero_q":
        _edit_table(path, **{k: [0.0] * n for k in ("qw", "qx", "qy", "qz")})
    else:
        _edit_table(path, **change)
    out = tmp_path / "out" / "f.json"
    rc, _, err = run(["data", "av2-sensor", log, "--quiet", "--out", out], capsys)
    assert rc == 2, err
    one_error_line(err, *needles)
    assert not out.exists()


@pytest.mark.parametrize("change, needles", [
    ("nan", ["city_SE3_egovehicle.feather", "row 5", "timestamp_ns", "finite ego pose"]),
    ("zero_q", ["city_SE3_egovehicle.feather", "row 5", "timestamp_ns", "unit quaternion"]),
    ("string_ts", ["city_SE3_egovehicle.feather", "timestamp_ns", "integer nanoseconds"]),
])
def test_ego_pose_errors_name_the_pose(sensor_log, tmp_path, capsys, change, needles):
    """A NaN ego pose and a zero quaternion both said 'cam_to_ego: expected finite values'."""
    import pyarrow.feather as feather

    log = _sensor_copy(sensor_log, tmp_path)
    path = log / "city_SE3_egovehicle.feather"
    t = feather.read_table(path).to_pydict()
    if change == "nan":
        t["tx_m"][5] = float("nan")
        _edit_table(path, tx_m=t["tx_m"])
    elif change == "zero_q":
        for k in ("qw", "qx", "qy", "qz"):
            t[k][5] = 0.0
        _edit_table(path, **{k: t[k] for k in ("qw", "qx", "qy", "qz")})
    else:
        _edit_table(path, timestamp_ns=[str(v) for v in t["timestamp_ns"]])
    rc, _, err = run(["data", "av2-sensor", log, "--quiet", "--out", tmp_path / "f.json"], capsys)
    assert rc == 2
    line = one_error_line(err, *needles)
    if change != "string_ts":
        assert str(sorted(t["timestamp_ns"])[5]) in line or str(t["timestamp_ns"][5]) in line


def test_rotated_camera_image_is_refused(sensor_log, tmp_path, capsys):
    """A rotated front camera (388 x 512 for a 512 x 388 calibration) was accepted, fx and fy
    rescaled unevenly (ratio 1.74)."""
    import cv2

    log = _sensor_copy(sensor_log, tmp_path)
    first = sorted((log / "sensors" / "cameras" / "ring_front_center").glob("*.jpg"))[0]
    img = cv2.imread(str(first))
    cv2.imwrite(str(first), cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE))
    rc, _, err = run(["data", "av2-sensor", log, "--quiet", "--out", tmp_path / "f.json"], capsys)
    assert rc == 2
    one_error_line(err, first.name, "aspect ratio")
    # and where the image is read (a frames file written before the image was replaced)
    from geomap.data.samples import CameraSample

    s = CameraSample("t", ["ring_front_center"], [first], [img.shape[:2]], np.diag([100.0, 100.0, 1.0])[None],
                     np.eye(4)[None], np.eye(4))
    with pytest.raises(ValueError, match="aspect ratio"):
        s.load_images()


def test_truncated_jpeg_is_refused(tmp_path):
    """OpenCV only warned and filled the lower half with grey."""
    import cv2

    from geomap.data.samples import read_image

    p = tmp_path / "a.jpg"
    cv2.imwrite(str(p), np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    assert read_image(p).shape == (64, 64, 3)
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    with pytest.raises(ValueError, match=r"a\.jpg: a truncated JPEG"):
        read_image(p)


def test_zero_focal_length_in_a_frames_file(tmp_path):
    from geomap.data.samples import CameraSample

    with pytest.raises(ValueError, match=r"sample 'tok' \(timestamp 7\), camera 'CAM_FRONT': intrinsics: .*fx 0.0"):
        CameraSample("tok", ["CAM_FRONT"], ["/x.jpg"], [[900, 1600]], np.zeros((1, 3, 3)), np.eye(4)[None],
                     np.eye(4), tokens={"timestamp": 7})


def test_missing_nuscenes_lidar_sweep_is_named(tmp_path, capsys):
    """A missing LiDAR file went unnoticed and was counted."""
    from tests.data import sensor_fixtures as fx

    root = fx.write_nuscenes(tmp_path / "ns").root
    sweep = sorted((root / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[0]
    sweep.unlink()
    rc, _, err = run(["data", "nuscenes", root, "--split", "all", "--quiet", "--out", tmp_path / "f.json"], capsys)
    assert rc == 2
    one_error_line(err, "LiDAR sweep not found", sweep.name)


def test_string_timestamp_is_named(tmp_path, capsys):
    """A string timestamp said "invalid literal for int()"."""
    from tests.data import sensor_fixtures as fx

    root = fx.write_nuscenes(tmp_path / "ns").root
    tab = root / "v1.0-mini" / "sample.json"
    recs = json.loads(tab.read_text())
    recs[0]["timestamp"] = "soon"
    tab.write_text(json.dumps(recs))
    rc, _, err = run(["data", "nuscenes", root, "--split", "all", "--quiet", "--out", tmp_path / "f.json"], capsys)
    assert rc == 2
    one_error_line(err, recs[0]["token"], "'timestamp'", "expected an integer", "'soon'")


# -- a dataset is checked once, when it is built ----------------------------------------------------
def _sample_frame(token, cameras):
    from geomap.data.samples import CameraSample

    c = len(cameras)
    k = np.tile(np.diag([100.0, 100.0, 1.0]), (c, 1, 1))
    return CameraSample(token, cameras, [f"/{n}.jpg" for n in cameras], [[32, 64]] * c, k,
                        np.tile(np.eye(4), (c, 1, 1)), np.eye(4), frame=synthetic_frame(0)).to_frame()


def test_check_frames_camera_counts_and_classes():
    """6 + 7 cameras crashed in torch.stack; json frames were class-checked in a DataLoader worker."""
    from geomap.classes import ClassTable
    from geomap.data.dataset import check_frames

    six = _sample_frame("ns", [f"C{i}" for i in range(6)])
    seven = _sample_frame("av2", [f"R{i}" for i in range(7)])
    with pytest.raises(ValueError, match=r"train: frame 1 \('av2'\) has 7 cameras, frame 0 \('ns'\) has 6"):
        check_frames([six, seven], where="train")
    bad = MapFrame(gt=[MapElement(4, [[0.0, 0.0], [1.0, 1.0]])], sample_token="x")
    with pytest.raises(ValueError, match=r"frame 1 \('x'\), gt\[0\]: class id 4 is not in the class table"):
        check_frames([synthetic_frame(0), bad])
    warns = check_frames([six], classes=ClassTable.nuscenes_extended(), wanted=4, num_cameras=7)
    assert any("4 frames asked, 1 available" in w for w in warns)
    assert any("6 cameras" in w and "num_cameras 7" in w for w in warns)
    assert any("stop_line" in w for w in warns)


def test_train_json_with_unknown_class_fails_at_start(tmp_path, capsys):
    from tests.engine.conftest import tiny_overrides

    f = tmp_path / "f.json"
    frames = [synthetic_frame(k) for k in range(3)]
    frames[2].gt.append(MapElement(5, [[0.0, 0.0], [1.0, 1.0]]))
    write_frames(frames, f)
    (tmp_path / "c.yaml").write_text("{}\n")
    over = tiny_overrides(tmp_path, name="j") + ["data.source=json", f"data.train_json={f}"]
    argv = ["train", "--config", tmp_path / "c.yaml", "--quiet"] + [x for o in over for x in ("--set", o)]
    rc, _, err = run(argv, capsys)
    assert rc == 2
    line = [ln for ln in err.splitlines() if ln.startswith("geomap: error:")][0]
    assert "frame 2 ('synthetic_2')" in line and "class id 5" in line and "DataLoader" not in err
    assert not (tmp_path / "j").exists()  # nothing written


def test_fewer_frames_than_asked_warns(tmp_path, capsys):
    from tests.engine.conftest import tiny_overrides

    f = tmp_path / "f.json"
    write_frames([synthetic_frame(k) for k in range(3)], f)
    (tmp_path / "c.yaml").write_text("{}\n")
    over = tiny_overrides(tmp_path, name="w", steps=1) + ["data.source=json", f"data.train_json={f}",
                                                         "data.train_frames=50"]
    argv = ["train", "--config", tmp_path / "c.yaml", "--quiet"] + [x for o in over for x in ("--set", o)]
    rc, _, err = run(argv, capsys)
    assert rc == 0, err
    assert "geomap: warning: data (train, source json): 50 frames asked, 3 available" in err


# -- scores, no frames, canvas, config -------------------------------------------------------------
def test_scores_outside_unit_interval_are_refused(tmp_path, capsys):
    """A raw logit (-2.3) was dropped by AP_raster's 0.05 threshold and kept by AP_Chamfer."""
    p = tmp_path / "f.json"
    line = [[0.0, -10.0], [0.0, 10.0]]
    p.write_text(json.dumps([{"gt": [{"class": 0, "pts": line}], "dt": [{"class": 0, "pts": line, "score": -2.3}]}]))
    rc, _, err = run(["eval", "all", p, "--quiet", "--out", tmp_path / "r.json"], capsys)
    assert rc == 2 and not (tmp_path / "r.json").exists()
    one_error_line(err, "f.json", "dt[0]", "score", "[0, 1]", "sigmoid")
    with pytest.raises(ValueError, match="sigmoid"):
        MapElement(0, line, 1.5)


def test_no_frames_is_one_error_for_both_metrics():
    from geomap.metrics import ap_chamfer, ap_raster

    for f in (ap_raster, ap_chamfer):
        with pytest.raises(ValueError, match="frames: expected at least one frame, got none"):
            f([])


def test_canvas_limits_and_nan():
    from geomap.render.canvas import Canvas

    with pytest.raises(ValueError, match=r"\(height, width\): expected each side <= 16384"):
        Canvas(height=10 ** 6, width=10 ** 6)
    with pytest.raises(ValueError, match=r"height \* width <= 67108864"):
        Canvas(height=16384, width=8192)
    assert Canvas(height=16384, width=4096).size == (16384, 4096)
    with pytest.raises(ValueError, match="x_range: expected an extent"):
        Canvas(x_range=(-1e7, 1e7))
    with pytest.raises(ValueError, match="points: expected finite values"):
        Canvas().normalize([[float("nan"), 0.0]])
    with pytest.raises(ValueError, match="points: expected finite values"):
        Canvas().normalize(torch.tensor([[0.0, float("inf")]]))


def test_set_value_yaml_cannot_read(tmp_path, capsys):
    (tmp_path / "c.yaml").write_text("{}\n")
    rc, _, err = run(["train", "--config", tmp_path / "c.yaml", "--set", "classes={0:[divider,curve]}"], capsys)
    assert rc == 2
    one_error_line(err, "--set classes", "'{0:[divider,curve]}'", "space after each ':'")
    # a cross-field error the override causes is not blamed on the (valid) file
    rc, _, err = run(["train", "--config", tmp_path / "c.yaml", "--set", "data.source=json"], capsys)
    assert rc == 2
    line = one_error_line(err, "data.train_json", "--set data.source")
    assert "c.yaml" not in line


def test_settings_that_fail_later_fail_at_start():
    from geomap.engine.config import TrainConfig

    for o, msg in [("eval.workers=-1", "eval.workers"), ("eval.score_threshold=2", "eval.score_threshold"),
                   ("data.input_size=[1, 1]", r"data.input_size: expected \(H, W\) with each side in \[16"),
                   ("data.input_size=[100000, 64]", "8192"), ("train.batch_size=100000", "train.batch_size")]:
        with pytest.raises(ValueError, match=msg):
            TrainConfig.from_dict({}, [o])
    with pytest.raises(ValueError, match=r"data.image_size: .*stride 16"):
        TrainConfig.from_dict({}, ["data.input=camera", "data.image_size=[2, 2]"])


def test_viz_log_empty(tmp_path, capsys):
    log = tmp_path / "log.jsonl"
    log.write_text("")
    rc, _, err = run(["viz", "--log", log, "--out", tmp_path / "c.png"], capsys)
    assert rc == 2 and not (tmp_path / "c.png").exists()
    one_error_line(err, "log.jsonl", "no training or validation records")


def test_nuscenes_zero_quaternion_names_the_pose(tmp_path, capsys):
    """A zero quaternion said 'cam_to_ego: expected finite values'."""
    from tests.data import sensor_fixtures as fx

    root = fx.write_nuscenes(tmp_path / "ns").root
    tab = root / "v1.0-mini" / "ego_pose.json"
    recs = json.loads(tab.read_text())
    recs[0]["rotation"] = [0, 0, 0, 0]
    tab.write_text(json.dumps(recs))
    rc, _, err = run(["data", "nuscenes", root, "--split", "all", "--quiet", "--out", tmp_path / "f.json"], capsys)
    assert rc == 2
    one_error_line(err, f"ego_pose {recs[0]['token']!r}", f"timestamp {recs[0]['timestamp']}", "unit quaternion")
