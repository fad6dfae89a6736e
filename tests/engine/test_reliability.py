"""No data loss and no silent resume: out_dir, log, temporaries, checkpoint digests, settings."""
import json

import pytest
import torch

from geomap.cli import main
from geomap.engine.checkpoint import load_checkpoint, save_checkpoint

from .conftest import tiny_overrides


def _train_argv(tmp_path, name="r", steps=2, extra=()):
    over = tiny_overrides(tmp_path, name=name, steps=steps) + ["train.ckpt_every=1"] + list(extra)
    argv = ["train", "--config", str(tmp_path / "none.yaml"), "--quiet"]
    for o in over:
        argv += ["--set", o]
    return argv


@pytest.fixture
def config_file(tmp_path):
    (tmp_path / "none.yaml").write_text("{}\n")


def _steps(log):
    return [(r["kind"], r["step"]) for r in map(json.loads, log.read_text().splitlines())]


@pytest.mark.slow
def test_existing_out_dir_resume_and_log(tmp_path, config_file, capsys):
    """Training into an earlier run's out_dir is refused (names --resume and --force); a resume
    after a crash cuts the log back to the checkpoint's step and removes stale temporaries."""
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    run = tmp_path / "r"
    over = tiny_overrides(tmp_path, name="r", steps=4) + ["train.ckpt_every=1"]
    part = Trainer(TrainConfig.from_dict({}, over), progress=False)
    part.fit(until=2, validate=False, curves=False)  # a 4-step run stopped at step 2
    part.close()
    ckpt = run / "last.pt"
    before = ckpt.read_bytes()
    capsys.readouterr()
    assert main(_train_argv(tmp_path, steps=4)) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--force" in err and err.count("\n") == 1
    assert ckpt.read_bytes() == before
    # a crash after the step-2 checkpoint: steps 3 and 4 logged, a 0-byte temporary left
    log = run / "log.jsonl"
    with open(log, "a") as fh:
        for s in (3, 4):
            fh.write(json.dumps({"kind": "train", "step": s, "loss": 1.0}) + "\n")
        fh.write('{"kind": "tr')  # a line cut by kill -9
    (run / "last.pt.tmp").write_bytes(b"")
    (run / ".last.pt.abc.tmp.pt").write_bytes(b"")
    assert main(_train_argv(tmp_path, steps=4) + ["--resume", str(ckpt)]) == 0
    train_steps = [s for k, s in _steps(log) if k == "train"]
    assert train_steps == [1, 2, 3, 4]  # not 1, 2, 3, 4, 3, 4
    assert not list(run.glob("*.tmp")) and not list(run.glob(".*.tmp*"))
    # --force starts over
    assert main(_train_argv(tmp_path, steps=1) + ["--force"]) == 0
    assert [s for k, s in _steps(log) if k == "train"] == [1]


@pytest.mark.slow
def test_resume_refuses_other_settings(tmp_path, config_file, capsys):
    run = tmp_path / "r"
    assert main(_train_argv(tmp_path, steps=2) + ["--set", "eval.metrics=[raster]"]) == 0
    ckpt = str(run / "last.pt")
    capsys.readouterr()
    for extra, needle in [(["seed=5"], "seed: checkpoint 0, this run 5"),
                          (["recipe.name=mapvr"], "recipe.name"),
                          (["data.train_frames=3"], "data.train_frames"),
                          (["train.steps=1"], "train.steps: 1 is below the step of checkpoint")]:
        assert main(_train_argv(tmp_path, steps=2, extra=extra) + ["--resume", ckpt]) == 2, extra
        err = capsys.readouterr().err
        assert needle in err and err.startswith("geomap: error:"), (needle, err)
    # settings that do not change the weights may differ; an explicit override accepts the rest
    assert main(_train_argv(tmp_path, steps=2, extra=["eval.metrics=[raster]", "train.val_every=7"])
                + ["--resume", ckpt]) == 0
    assert main(_train_argv(tmp_path, steps=3, extra=["seed=5", "eval.metrics=[raster]"])
                + ["--resume", ckpt, "--allow-changes"]) == 0


def test_corrupted_checkpoint_is_refused(tmp_path, capsys):
    """A few flipped bytes used to load (one optimizer moment became -1.9e6)."""
    net = torch.nn.Linear(64, 64)
    opt = torch.optim.AdamW(net.parameters())
    net(torch.randn(2, 64)).sum().backward()
    opt.step()
    p = tmp_path / "c.pt"
    save_checkpoint(p, model=net, optimizer=opt, step=1)
    data = bytearray(p.read_bytes())
    assert load_checkpoint(p, model=torch.nn.Linear(64, 64))["step"] == 1
    for offset in (len(data) // 3, len(data) // 2, 2 * len(data) // 3):
        bad = bytearray(data)
        for k in range(3):
            bad[offset + k] ^= 0x5A
        p.write_bytes(bytes(bad))
        with pytest.raises(ValueError, match=r"checkpoint '.*c\.pt': (corrupted|cannot be read)"):
            load_checkpoint(p, model=torch.nn.Linear(64, 64))
    rc = main(["predict", "--checkpoint", str(p), "--out", str(tmp_path / "o.json"), "--quiet"])
    assert rc == 2 and "c.pt" in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()


@pytest.mark.slow
def test_train_and_predict_output_paths(tmp_path, config_file, capsys):
    """OSError on output paths (a folder, under a file) is one line, exit 2, for train and predict."""
    afile = tmp_path / "a_file"
    afile.write_text("x")
    assert main(_train_argv(tmp_path, steps=1) + ["--out-dir", str(afile / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("geomap: error:") and err.count("\n") == 1 and "a_file" in err
    assert main(_train_argv(tmp_path, steps=1)) == 0
    ckpt = tmp_path / "r" / "last.pt"
    capsys.readouterr()
    for out in (tmp_path, afile / "p.json"):
        rc = main(["predict", "--checkpoint", str(ckpt), "--data", "synthetic", "--frames", "1", "--quiet",
                   "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("geomap: error:") and err.count("\n") == 1, err
    assert main(["predict", "--checkpoint", str(ckpt), "--out", str(ckpt), "--quiet"]) == 2
    assert "also an input file" in capsys.readouterr().err


# -- nothing lost: other runs, refused resumes, --force ------------------------------------------
def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_resume_into_another_run_is_refused(tmp_path, config_file, capsys):
    """--resume A/last.pt --out-dir B, B holding another run: refused, B byte for byte as before."""
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    part = Trainer(TrainConfig.from_dict({}, tiny_overrides(tmp_path, name="a", steps=2) + ["train.ckpt_every=1"]),
                   progress=False)
    part.fit(until=1, validate=False, curves=False)  # a 2-step run stopped at step 1
    part.close()
    assert main(_train_argv(tmp_path, name="b", steps=1, extra=["seed=3"])) == 0
    before = _snapshot(tmp_path / "b")
    capsys.readouterr()
    rc = main(_train_argv(tmp_path, name="b", steps=2) + ["--resume", str(tmp_path / "a" / "last.pt")])
    err = capsys.readouterr().err
    assert rc == 2 and "holds another run" in err and "--force" in err, err
    assert _snapshot(tmp_path / "b") == before
    # an empty out_dir is fine: the run continues there
    assert main(_train_argv(tmp_path, name="c", steps=2) + ["--resume", str(tmp_path / "a" / "last.pt")]) == 0
    assert [s for k, s in _steps(tmp_path / "c" / "log.jsonl") if k == "train"] == [2]


def test_refused_resume_writes_nothing(tmp_path, config_file, capsys):
    """A resume refused for another seed leaves config.yaml, log and checkpoint untouched."""
    assert main(_train_argv(tmp_path, steps=1)) == 0
    run = tmp_path / "r"
    (run / ".last.pt.1.x.tmp.pt").write_bytes(b"stale")  # not even stale temporaries are removed
    before = _snapshot(run)
    rc = main(_train_argv(tmp_path, steps=2, extra=["seed=9"]) + ["--resume", str(run / "last.pt")])
    assert rc == 2 and "seed" in capsys.readouterr().err
    assert _snapshot(run) == before


def test_out_dir_inside_the_data_is_refused(tmp_path, config_file, capsys):
    """An out_dir inside the Argoverse 2 log read as data: refused before any write."""
    import shutil
    from pathlib import Path

    log = tmp_path / "log"
    shutil.copytree(Path(__file__).resolve().parents[3] / "shared" / "data" / "av2" /
                    "7fab2350-7eaf-3b7e-a39d-6937a4c1bede", log)
    before = _snapshot(log)
    extra = ["data.source=av2", "data.val_source=av2", f"data.av2_log={log}", f"out_dir={log / 'map'}"]
    rc = main(_train_argv(tmp_path, steps=1, extra=extra))
    err = capsys.readouterr().err
    assert rc == 2 and "out_dir" in err and "inside the input folder" in err, err
    assert _snapshot(log) == before


def test_set_aside_and_restore(tmp_path):
    from geomap.engine.train import REPLACED, recover_replaced_run, restore_run, set_aside_run

    run = tmp_path / "r"
    run.mkdir()
    for n, b in (("last.pt", b"old ckpt"), ("log.jsonl", b"{}\n"), ("config.yaml", b"a: 1\n"), ("other", b"k")):
        (run / n).write_bytes(b)
    before = _snapshot(run)
    assert set_aside_run(run) == run / REPLACED
    assert sorted(p.name for p in run.iterdir()) == [REPLACED, "other"]
    (run / "log.jsonl").write_bytes(b"new\n")  # the new run started, no checkpoint yet
    assert restore_run(run) and _snapshot(run) == before
    set_aside_run(run)
    (run / "last.pt").write_bytes(b"new ckpt")  # the new run's first checkpoint: the old run goes
    assert recover_replaced_run(run) == "removed"
    assert not (run / REPLACED).exists() and (run / "last.pt").read_bytes() == b"new ckpt"


def test_force_keeps_the_earlier_run_until_the_first_checkpoint(tmp_path, config_file, monkeypatch, capsys):
    """--force whose new run fails at step 1 (before its first checkpoint) puts the earlier run back."""
    from geomap.engine.train import Trainer

    assert main(_train_argv(tmp_path, steps=1)) == 0
    run = tmp_path / "r"
    before = _snapshot(run)

    def boom(self, inputs, targets):
        raise ValueError("injected failure at the first step")

    monkeypatch.setattr(Trainer, "train_step", boom)
    rc = main(_train_argv(tmp_path, steps=3) + ["--force"])
    assert rc == 2 and "injected" in capsys.readouterr().err
    assert _snapshot(run) == before
    monkeypatch.undo()
    assert main(_train_argv(tmp_path, steps=2) + ["--force"]) == 0  # a successful --force replaces it
    assert not (run / ".replaced_run").exists()
    assert [s for k, s in _steps(run / "log.jsonl") if k == "train"] == [1, 2]


def test_force_killed_before_its_first_checkpoint(tmp_path, config_file):
    """kill -9 of a --force run after its first step: the next start puts the earlier run back."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    assert main(_train_argv(tmp_path, steps=1)) == 0
    run = tmp_path / "r"
    before = _snapshot(run)
    argv = _train_argv(tmp_path, steps=100000, extra=["train.ckpt_every=100000"]) + ["--force"]
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-m", "geomap", *argv], cwd=root, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(root)})
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not ((run / ".replaced_run").exists() and (run / "log.jsonl").exists()):
            time.sleep(0.2)
        assert (run / "log.jsonl").exists(), "the new run logged no step in time"
        assert (run / ".replaced_run" / "last.pt").exists() and not (run / "last.pt").exists()
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    rc = main(_train_argv(tmp_path, steps=1))  # no --force: the earlier run is back, so this is refused
    assert rc == 2
    assert _snapshot(run) == before


def test_failing_validation_keeps_the_step_checkpoint(tmp_path, tiny_cfg, monkeypatch):
    """The checkpoint of a validation step is written before validating."""
    from geomap.engine.checkpoint import read_checkpoint
    from geomap.engine.train import Trainer

    cfg = tiny_cfg(name="v", steps=4)
    cfg.train.val_every = 2
    cfg.train.ckpt_every = 2
    t = Trainer(cfg, progress=False)

    def boom(self, frames=None):
        raise ValueError("validation failed")

    monkeypatch.setattr(Trainer, "validate", boom)
    with pytest.raises(ValueError, match="validation failed"):
        t.fit(curves=False)
    assert read_checkpoint(tmp_path / "v" / "last.pt")["step"] == 2
