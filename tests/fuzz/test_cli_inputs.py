"""Fuzz every file layout the CLI reads: toolkit frames, MapTR results and ground truth, nuScenes
map expansion and poses, Argoverse 2 map archives and pose feathers, configs, checkpoints.

Each example corrupts one valid file (see ``conftest.py``) and runs the command in process;
the contract is checked by ``check_run``. Benign rewrites must give the clean run's result.
"""
from __future__ import annotations

import functools
import json
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from geomap.data import MapElement, synthetic_frame, write_frames

from .conftest import FUZZ, check_run, dumps, mutate_bytes, mutate_tree, run_cli

ROOT = Path(__file__).resolve().parents[2]
NUSCENES = ROOT / "tests" / "data" / "fixtures" / "nuscenes_map_expansion.json"
AV2 = ROOT / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def _frames():
    frames = []
    for k in range(2):
        f = synthetic_frame(k)
        f.dt = [MapElement(e.class_id, e.points + 0.2, 0.9 - 0.05 * i) for i, e in enumerate(f.gt[:6])]
        frames.append(f)
    return frames


def _corrupt(data, clean: Path, fmt: str):
    """Write a corrupted (or benign) version of ``clean`` over itself; returns (path, op, benign)."""
    kind = data.draw(st.sampled_from(("bytes", "tree", "tree", "benign")), label="kind")
    raw = clean.read_bytes()
    if kind == "bytes":
        new, op = mutate_bytes(data, raw)
        clean.write_bytes(new)
        return None, op, False
    obj = json.loads(raw) if fmt == "json" else __import__("yaml").safe_load(raw)
    if kind == "benign":
        text = json.dumps(obj, indent=2, sort_keys=fmt == "json" and not isinstance(obj, dict)) if fmt == "json" \
            else __import__("yaml").safe_dump(obj, default_flow_style=True)
        clean.write_text(text)
        return None, "benign", True
    new, path, op = mutate_tree(data, obj)
    if fmt == "json":
        clean.write_text(dumps(new))
    else:
        import yaml

        from .conftest import Pairs

        if any(isinstance(v, Pairs) for v in _walk(new)):  # YAML: a duplicate key in flow style
            clean.write_text(dumps(new))
        else:
            clean.write_text(yaml.safe_dump(new))
    return path, op, False


def _walk(obj):
    yield obj
    items = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, list) else ()
    for v in items:
        yield from _walk(v)


def _result(path: Path):
    return json.loads(path.read_text()) if path.exists() else None


def _clean_run(prepare):
    """The CLI's result on clean inputs: ``prepare(d)`` writes them into a fresh folder ``d`` and
    returns the argv and the result file; the run must succeed."""
    with tempfile.TemporaryDirectory() as d:
        argv, out = prepare(Path(d))
        rc, err = run_cli(argv)
        assert rc == 0, err
        return _result(out)


# -- toolkit frames ---------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _clean_eval():
    def prepare(d):
        write_frames(_frames(), d / "f.json")
        return ["eval", "all", d / "f.json", "--quiet", "--out", d / "r.json"], d / "r.json"

    return _clean_run(prepare)


@FUZZ
@given(data=st.data())
def test_toolkit_frames(data):
    command = data.draw(st.sampled_from(("eval", "eval", "show", "export3d")), label="command")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        src = d / "f.json"
        write_frames(_frames(), src)
        path, op, benign = _corrupt(data, src, "json")
        out = d / "out" / {"eval": "r.json", "show": "k.png", "export3d": "k.glb"}[command]
        argv = {"eval": ["eval", "all", src, "--quiet", "--out", out],
                "show": ["data", "show", src, "--frame", "1", "--out", out],
                "export3d": ["export3d", src, "--frame", "1", "--out", out, "--quiet"]}[command]
        rc = check_run(argv, inputs=[src], outputs=[out], corrupted=src, path=path, op=op)
        if benign:
            assert rc == 0
            if command == "eval":
                assert _result(out) == _clean_eval()


# -- MapTR results and ground truth -----------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _clean_maptr():
    from geomap.metrics import write_maptr

    def prepare(d):
        write_maptr(_frames(), d / "p.json", d / "g.json")
        return ["eval", "chamfer", "--pred", d / "p.json", "--gt", d / "g.json", "--quiet", "--out", d / "r.json"], \
            d / "r.json"

    return _clean_run(prepare)


@FUZZ
@given(data=st.data())
def test_maptr_files(data):
    from geomap.metrics import write_maptr

    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        pred, gt = d / "p.json", d / "g.json"
        write_maptr(_frames(), pred, gt)
        target = data.draw(st.sampled_from((pred, gt)), label="file")
        path, op, benign = _corrupt(data, target, "json")
        out = d / "out" / "r.json"
        rc = check_run(["eval", "chamfer", "--pred", pred, "--gt", gt, "--quiet", "--out", out],
                       inputs=[pred, gt], outputs=[out], corrupted=target, path=path, op=op)
        if benign:
            assert rc == 0 and _result(out) == _clean_maptr()


# -- nuScenes map expansion and poses ---------------------------------------------------------
POSES = [{"token": "a", "translation": [50.0, 0.0, 1.5], "rotation": [1.0, 0.0, 0.0, 0.0]},
         {"token": "b", "translation": [80.0, 0.0, 1.5], "rotation": [0.7071, 0.0, 0.0, 0.7071]}]


@functools.lru_cache(maxsize=None)
def _clean_nuscenes():
    def prepare(d):
        (d / "p.json").write_text(json.dumps(POSES))
        return ["data", "nuscenes", NUSCENES, "--poses", d / "p.json", "--quiet", "--out", d / "f.json"], d / "f.json"

    return _clean_run(prepare)


@FUZZ
@given(data=st.data())
def test_nuscenes_files(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        nmap, poses = d / NUSCENES.name, d / "poses.json"
        shutil.copy(NUSCENES, nmap)
        poses.write_text(json.dumps(POSES))
        target = data.draw(st.sampled_from((nmap, poses)), label="file")
        path, op, benign = _corrupt(data, target, "json")
        out = d / "out" / "f.json"
        rc = check_run(["data", "nuscenes", nmap, "--poses", poses, "--quiet", "--out", out],
                       inputs=[nmap, poses], outputs=[out], corrupted=target, path=path, op=op)
        if benign:
            assert rc == 0 and _result(out) == _clean_nuscenes()


# -- Argoverse 2 map archive and poses --------------------------------------------------------
def _av2_copy(d: Path) -> tuple[Path, Path, Path]:
    log = d / AV2.name
    (log / "map").mkdir(parents=True)
    archive = next((AV2 / "map").glob("log_map_archive_*.json"))
    shutil.copy(archive, log / "map" / archive.name)
    shutil.copy(AV2 / "city_SE3_egovehicle.feather", log / "city_SE3_egovehicle.feather")
    return log, log / "map" / archive.name, log / "city_SE3_egovehicle.feather"


def _av2_argv(log, out):
    return ["data", "av2", log, "--rate", "0.1", "--virtual", "1", "--quiet", "--out", out]


@functools.lru_cache(maxsize=None)
def _clean_av2():
    return _clean_run(lambda d: (_av2_argv(_av2_copy(d)[0], d / "f.json"), d / "f.json"))


def _mutate_table(data, path: Path):
    """Column-level corruptions of a feather table: drop, retype, NaN, empty, duplicate rows."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.feather as feather

    t = feather.read_table(str(path))
    name = data.draw(st.sampled_from(t.column_names), label="column")
    op = data.draw(st.sampled_from(("delete", "retype", "number", "empty", "duplicate")), label="op")
    if op == "delete":
        t = t.drop([name])
    elif op == "retype":
        t = t.set_column(t.column_names.index(name), name, pa.array(["x"] * len(t)))
    elif op == "number":
        col = np.asarray(t.column(name).to_numpy(), dtype=np.float64).copy()
        col[data.draw(st.integers(0, len(col) - 1), label="row")] = data.draw(
            st.sampled_from((np.nan, np.inf, 1e300, 0.0)), label="value")
        t = t.set_column(t.column_names.index(name), name, pa.array(col))
    elif op == "empty":
        t = t.slice(0, 0)
    else:
        t = pa.concat_tables([t, t.slice(0, 3)])
    feather.write_feather(t, str(path))
    return ((name,) if op in ("delete", "retype", "number") else None), op


@pytest.mark.skipif(not AV2.is_dir(), reason="Argoverse 2 sample log not available")
@FUZZ
@given(data=st.data())
def test_av2_log(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        log, archive, poses = _av2_copy(d)
        target = data.draw(st.sampled_from((archive, poses)), label="file")
        if target == archive:
            path, op, benign = _corrupt(data, archive, "json")
        elif data.draw(st.booleans(), label="table"):
            (path, op), benign = _mutate_table(data, poses), False
        else:
            (_, op), path, benign = mutate_bytes(data, poses.read_bytes()), None, False
            poses.write_bytes(_)
        out = d / "out" / "f.json"
        rc = check_run(_av2_argv(log, out), inputs=[archive, poses], outputs=[out], corrupted=target,
                       path=path, op=op)
        if benign:
            assert rc == 0 and _result(out) == _clean_av2()


# -- configs ----------------------------------------------------------------------------------
CONFIG = ROOT / "configs" / "quick_cpu.yaml"


@pytest.mark.slow
@FUZZ
@given(data=st.data())
def test_configs(data, monkeypatch):
    """Up to the training loop (``train`` is replaced by a recorder): load, validate, out_dir."""
    import importlib

    seen = {}

    def fake_train(cfg, **kw):
        seen["cfg"] = cfg.to_dict()
        return {"step": 0, "checkpoint": "", "step_time_s": None, "last_val": None}

    tr = importlib.import_module("geomap.engine.train")
    monkeypatch.setattr(tr, "train", fake_train)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        cfg = d / "c.yaml"
        shutil.copy(CONFIG, cfg)
        path, op, benign = _corrupt(data, cfg, "yaml")
        out = d / "run"
        seen.clear()
        rc = check_run(["train", "--config", cfg, "--out-dir", out, "--quiet"], inputs=[cfg],
                       outputs=[out / "config.yaml"], corrupted=cfg, path=path, op=op)
        if benign:
            from geomap.engine.config import load_config

            assert rc == 0 and seen["cfg"] == load_config(CONFIG, [f"out_dir={out}"]).to_dict()


# -- checkpoints ------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _checkpoint() -> Path:
    """A 1-step tiny checkpoint (kept for the session) and its clean predictions."""
    import atexit

    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    d = Path(tempfile.mkdtemp())
    atexit.register(shutil.rmtree, d, True)
    over = ["out_dir=" + str(d / "run"), "device=cpu", "recipe.name=maptr", "train.steps=1", "train.batch_size=1",
            "train.warmup_steps=0", "data.train_frames=2", "data.val_frames=1", "data.input_size=[32, 16]",
            "model.embed_dims=16", "model.ffn_dims=32", "model.num_queries=4", "model.num_points=4",
            "model.bev_size=[8, 4]", "model.bev_stem_channels=8", "model.bev_encoder_blocks=1"]
    tr = Trainer(TrainConfig.from_dict({}, over), progress=False)
    tr.fit(validate=False, curves=False)
    tr.close()
    return d / "run" / "last.pt"


def _predict_argv(ckpt, out):
    return ["predict", "--checkpoint", ckpt, "--data", "synthetic", "--frames", "1", "--quiet", "--out", out]


@functools.lru_cache(maxsize=None)
def _clean_predictions():
    return _clean_run(lambda d: (_predict_argv(_checkpoint(), d / "p.json"), d / "p.json"))


def _resave(state, path):
    """Write ``state`` as a checkpoint with a valid digest (content corruptions the digest cannot see)."""
    import hashlib
    import io

    import torch

    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    torch.save({"format": "geomap-checkpoint-2", "sha256": hashlib.sha256(payload).hexdigest(), "payload": payload},
               path)


@pytest.mark.slow
@FUZZ
@given(data=st.data())
def test_checkpoints(data):
    from geomap.engine.checkpoint import read_checkpoint

    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        ckpt = d / "last.pt"
        shutil.copy(_checkpoint(), ckpt)
        kind = data.draw(st.sampled_from(("bytes", "fields", "benign")), label="kind")
        path = op = None
        if kind == "bytes":
            new, op = mutate_bytes(data, ckpt.read_bytes())
            ckpt.write_bytes(new)
        else:
            state = read_checkpoint(ckpt)
            if kind == "fields":
                small = {k: state[k] for k in ("step", "config", "model_config", "format")}
                small, path, op = mutate_tree(data, small)
                if isinstance(small, dict):
                    state.update(small)
                    for k in {"step", "config", "model_config", "format"} - set(small):
                        del state[k]
                else:
                    state = small
            _resave(state, ckpt)
        out = d / "out" / "p.json"
        rc = check_run(_predict_argv(ckpt, out), inputs=[ckpt], outputs=[out], corrupted=ckpt, path=None, op=op)
        if kind == "benign":
            assert rc == 0 and _result(out) == _clean_predictions()


# -- training logs (geomap viz --log) ---------------------------------------------------------
LOG = [{"kind": "train", "step": s, "loss": 2.0 / s, "lr": 1e-3} for s in range(1, 6)] + \
      [{"kind": "val", "step": 5, "ap_raster": {"divider": 10.0, "mean": 10.0}, "ap_chamfer": {"mean": 5.0}}]


@pytest.mark.slow
@FUZZ
@given(data=st.data())
def test_training_logs(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        log = d / "log.jsonl"
        records = [dict(r) for r in LOG]
        kind = data.draw(st.sampled_from(("bytes", "tree", "benign")), label="kind")
        path = op = None
        if kind == "tree":
            k = data.draw(st.integers(0, len(records) - 1), label="record")
            new, path, op = mutate_tree(data, records[k])
            records[k] = new
        log.write_text("".join((dumps(r) if kind != "benign" else json.dumps(r, indent=None, separators=(" , ", " : ")))
                               + "\n" for r in records))
        if kind == "bytes":
            new_bytes, op = mutate_bytes(data, log.read_bytes())
            log.write_bytes(new_bytes)
        out = d / "out" / "c.png"
        rc = check_run(["viz", "--log", log, "--out", out], inputs=[log], outputs=[out], corrupted=log, path=path,
                       op=op)
        if kind == "benign":
            assert rc == 0 and out.read_bytes()[:4] == b"\x89PNG"
