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
