"""The training loop: overfit, exact resume, NaN guard, 1-process DDP (gloo), schedule."""
import json
import math
import socket

import pytest
import torch

from geomap.engine.config import NoiseConfig, TrainConfig  # noqa: E402
from geomap.engine.train import NonFiniteError, Trainer, lr_factor  # noqa: E402


def _params(trainer):
    return [p.detach().clone() for p in trainer.net.parameters()]


class TestSchedule:
    def test_warmup_then_cosine(self):
        t = TrainConfig.from_dict({}, ["train.steps=110", "train.warmup_steps=10", "train.warmup_ratio=0.25",
                                       "train.min_lr_ratio=0.0"]).train
        assert lr_factor(0, t) == pytest.approx(0.25)
        assert lr_factor(5, t) == pytest.approx(0.25 + 0.75 * 0.5)
        assert lr_factor(10, t) == pytest.approx(1.0)
        assert lr_factor(60, t) == pytest.approx(0.5)           # half-way through the cosine
        assert lr_factor(110, t) == pytest.approx(0.0, abs=1e-12)

    def test_decay_frac_holds_the_floor(self):
        t = TrainConfig.from_dict({}, ["train.steps=100", "train.warmup_steps=10", "train.warmup_ratio=0.25",
                                       "train.min_lr_ratio=0.01", "train.decay_frac=0.5"]).train
        assert lr_factor(10, t) == pytest.approx(1.0)
        assert lr_factor(30, t) == pytest.approx(0.01 + 0.99 * 0.5)   # half-way from 10 to 50
        assert lr_factor(50, t) == pytest.approx(0.01)                # the cosine ends at 0.5 x 100
        for step in (51, 80, 100):
            assert lr_factor(step, t) == pytest.approx(0.01)

    def test_decay_frac_must_end_after_warmup(self):
        with pytest.raises(ValueError, match="train.decay_frac"):
            TrainConfig.from_dict({}, ["train.steps=100", "train.warmup_steps=40", "train.decay_frac=0.3"])

    def test_optimizer_follows_schedule(self, tiny_cfg):
        tr = Trainer(tiny_cfg(steps=4), progress=False)
        assert tr.optimizer.param_groups[0]["lr"] == pytest.approx(2e-3 * tr.cfg.train.warmup_ratio)
        assert tr.optimizer.param_groups[0]["weight_decay"] == 0.01


class TestResume:
    @pytest.mark.slow
    def test_k_plus_m_equals_k_then_resume_m(self, tiny_cfg, tmp_path):
        full = Trainer(tiny_cfg(name="full", steps=6), progress=False)
        full.fit(validate=False, curves=False)

        part = Trainer(tiny_cfg(name="part", steps=6), progress=False)
        part.fit(until=3, validate=False, curves=False)
        ckpt = part.out_dir / "last.pt"
        assert ckpt.exists() and part.step == 3
        torch.manual_seed(123)  # whatever the process RNG did since, resume restores it
        resumed = Trainer(tiny_cfg(name="part", steps=6), progress=False)
        assert resumed.resume(ckpt) == 3
        resumed.fit(validate=False, curves=False)
        assert resumed.step == full.step == 6
        for a, b in zip(_params(full), _params(resumed)):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
        # and the optimiser moved the weights at all (the check above is not vacuous)
        fresh = Trainer(tiny_cfg(name="fresh", steps=6), progress=False)
        assert any((a - b).abs().max() > 1e-4 for a, b in zip(_params(fresh), _params(full)))
        # the per-step log of the resumed run continues the step count
        steps = [json.loads(line)["step"] for line in (part.out_dir / "log.jsonl").read_text().splitlines()]
        assert steps == [1, 2, 3, 4, 5, 6]

    def test_checkpoint_from_before_one2many_resumes(self, tiny_cfg, tmp_path):
        """A checkpoint saved before ``model.one2many`` existed (no such key in its model config)
        resumes: the missing field is the default (off), the run the same."""
        a = Trainer(tiny_cfg(name="a", steps=2), progress=False)
        a.fit(until=1, validate=False, curves=False)
        import hashlib
        import io

        from geomap.engine.checkpoint import FORMAT, read_checkpoint

        state = read_checkpoint(a.out_dir / "last.pt")
        del state["model_config"]["one2many"]
        state["config"]["model"].pop("one2many", None)  # the run config holds only what was set
        buf = io.BytesIO()
        torch.save(state, buf)
        old = tmp_path / "old.pt"
        torch.save({"format": FORMAT, "sha256": hashlib.sha256(buf.getvalue()).hexdigest(),
                    "payload": buf.getvalue()}, old)
        b = Trainer(tiny_cfg(name="a", steps=2), progress=False)
        assert b.resume(old) == 1
        c = Trainer(tiny_cfg(name="c", steps=2, **{"model.one2many.enabled": True}), progress=False)
        with pytest.raises(ValueError, match=r"its model config differs from this run's in \['one2many'\]"):
            c.resume(old)

    def test_resume_rejects_other_model(self, tiny_cfg, tmp_path):
        a = Trainer(tiny_cfg(name="a", steps=1), progress=False)
        p = a.save()
        b = Trainer(tiny_cfg(name="b", steps=1, **{"model.embed_dims": 16, "model.ffn_dims": 32}), progress=False)
        with pytest.raises(ValueError, match=r"its model config differs from this run's in \['embed_dims', 'ffn_dims'\]"):
            b.resume(p)


class TestNaNGuard:
    def test_nan_loss_names_step_and_term(self, tiny_cfg):
        tr = Trainer(tiny_cfg(steps=3), progress=False)
        real = tr.criterion

        def poisoned(out, targets):
            loss, terms = real(out, targets)
            if tr.step == 1:
                terms = dict(terms, l1=float("nan"))
                loss = loss + float("nan")
            return loss, terms

        tr.criterion = poisoned
        before = _params(tr)
        with pytest.raises(NonFiniteError, match=r"step 1: the loss is nan \(non-finite terms: l1\)"):
            tr.fit(validate=False, curves=False)
        assert tr.step == 1  # stopped before the optimiser saw the bad step
        assert all(torch.isfinite(p).all() for p in tr.net.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, _params(tr)))

    def test_nan_gradient_names_parameter(self, tiny_cfg):
        tr = Trainer(tiny_cfg(steps=2), progress=False)
        name, param = next((n, p) for n, p in tr.net.named_parameters() if p.requires_grad)
        param.register_hook(lambda g: torch.full_like(g, float("inf")))
        with pytest.raises(NonFiniteError, match=rf"step 0: non-finite gradient \(first in parameter '{name}'"):
            tr.fit(validate=False, curves=False)
        assert all(torch.isfinite(p).all() for p in tr.net.parameters())


class TestOverfit:
    @pytest.mark.slow
    def test_one_batch_loss_falls_and_ap_rises(self, tiny_cfg):
        from geomap import metrics
        clean = {f"data.noise.{k}": 0 for k in NoiseConfig().__dict__}
        cfg = tiny_cfg(name="overfit", steps=150, **{"data.train_frames": 2, "train.lr": 3e-3,
                                                      "train.warmup_steps": 5, **clean})
        tr = Trainer(cfg, progress=False)
        frames = [tr.train_frames[i] for i in range(2)]
        before = tr.validate(frames)
        tr.fit(validate=False, curves=False)
        after = tr.validate(frames)
        losses = [r["loss"] for r in tr.history if r["kind"] == "train"]
        assert sum(losses[-10:]) / 10 < 0.5 * sum(losses[:10]) / 10
        assert after["ap_chamfer"]["mean"] > before["ap_chamfer"]["mean"] + 40  # measured: 0 -> 67
        assert after["ap_raster"]["mean"] > before["ap_raster"]["mean"] + 25  # measured: 0 -> 43
        assert all(math.isfinite(v) for v in after["ap_raster"].values())


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TestDistributed:
    @pytest.mark.slow
    def test_one_process_gloo_ddp_equals_plain(self, tiny_cfg, monkeypatch):
        import torch.distributed as dist

        from geomap.engine.distributed import cleanup, init_distributed

        plain = Trainer(tiny_cfg(name="plain", steps=3), progress=False)
        plain.fit(validate=False, curves=False)
        monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
        monkeypatch.setenv("MASTER_PORT", str(_free_port()))
        monkeypatch.setenv("WORLD_SIZE", "1")
        monkeypatch.setenv("RANK", "0")
        info = init_distributed(torch.device("cpu"), force=True)
        try:
            assert info.enabled and info.world == 1 and info.is_main
            ddp = Trainer(tiny_cfg(name="ddp", steps=3), progress=False, dist_info=info)
            assert isinstance(ddp.model, torch.nn.parallel.DistributedDataParallel)
            ddp.fit(validate=False, curves=False)
        finally:
            cleanup(info)
        assert not dist.is_initialized()
        for a, b in zip(_params(plain), _params(ddp)):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


class TestCameraInputs:
    @pytest.mark.parametrize("option", ["camera", "lift"])
    def test_two_steps_finite(self, tiny_cfg, option):
        from geomap import bev
        tr = Trainer(tiny_cfg(name=option, steps=2, **{"data.input": option, "data.image_size": "[48, 80]"}),
                     progress=False)
        assert tr.model_cfg.input == ("camera" if option == "camera" else "bev")
        before = _params(tr)
        tr.fit(validate=False, curves=False)
        assert tr.step == 2 and all(math.isfinite(r["loss"]) for r in tr.history)
        assert any(not torch.equal(a, b) for a, b in zip(before, _params(tr)))
        if option == "camera":  # the image backbone is trained, with its reduced learning rate
            lrs = sorted(g["lr"] for g in tr.optimizer.param_groups)
            assert len(lrs) == 2 and lrs[0] == pytest.approx(0.1 * lrs[1])


def test_frames_from_a_toolkit_json(tiny_cfg, tmp_path):
    from geomap.data import SyntheticWorld
    from geomap.engine.predict import write_predictions

    frames = [SyntheticWorld(split="train", seed=3, length=3)[i] for i in range(3)]
    path = write_predictions(frames, tmp_path / "frames.json")
    tr = Trainer(tiny_cfg(name="json", steps=2, **{"data.source": "json", "data.train_json": str(path)}),
                 progress=False)
    assert len(tr.train_frames) == 3
    assert [len(f.gt) for f in tr.train_frames] == [len(f.gt) for f in frames]
    assert tr.train_frames[1].gt[0].points.tolist() == frames[1].gt[0].points.tolist()
    tr.fit(validate=False, curves=False)
    assert tr.step == 2


def test_val_line_says_no_predictions_instead_of_nan():
    """A validation without predictions above the score prints '- (no predictions)', not nan."""
    from geomap.engine.train import _val_line

    nan = float("nan")
    rec = {"step": 5, "ap_chamfer": {"divider": 0.0, "mean": 0.0},
           "quality": {"pred": {"jaggedness": nan, "spacing_cv": nan, "elements": 0},
                       "gt": {"jaggedness": 0.0125, "spacing_cv": 0.5, "elements": 4}}}
    line = _val_line(rec)
    assert "nan" not in line
    assert "jaggedness - (no predictions) (gt 0.013) spacing_cv - (no predictions) (gt 0.500)" in line
    assert "ap_chamfer (points) divider=0.0 mean=0.0" in line
