"""The input-dependence probe: hand-made cases, a slow reference, the network and the training log."""
import numpy as np
import pytest
import torch

from geomap.engine.probe import input_dependence, probe_network


def _reference(x) -> float:
    """Loops over elements: between-sample variance against the common pattern's variance."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    s, d = x.shape
    between = sum(np.sum((x[:, e] - x[:, e].mean()) ** 2) / (s - 1) for e in range(d)) / d
    means = [x[:, e].mean() for e in range(d)]
    common = max(0.0, sum((m - sum(means) / d) ** 2 for m in means) / d - between / s)
    return 0.0 if between == 0 else between / (between + common)


def test_identical_samples_give_zero():
    pattern = torch.randn(1, 3, 8, 8)
    assert input_dependence(pattern.expand(4, -1, -1, -1).clone()) == 0.0
    assert input_dependence(torch.full((4, 10), 2.5)) == 0.0  # constant


def test_samples_without_a_common_part_give_one():
    g = torch.Generator().manual_seed(0)
    assert input_dependence(torch.randn(4, 20000, generator=g)) == pytest.approx(1.0, abs=0.02)
    offsets = torch.tensor([0.0, 1.0, 5.0, -2.0])[:, None].expand(4, 100)  # one value per sample
    assert input_dependence(offsets) == 1.0


def test_common_pattern_plus_noise_gives_the_noise_share():
    g = torch.Generator().manual_seed(1)
    common = 2.0 * torch.randn(1, 40000, generator=g)  # variance 4
    noise = torch.randn(4, 40000, generator=g)  # variance 1 per sample
    assert input_dependence(common + noise) == pytest.approx(1.0 / 5.0, abs=0.01)
    assert input_dependence(common + 1e-3 * noise) < 1e-5  # a collapsed output: nearly nothing differs


@pytest.mark.parametrize("shape", [(2, 5), (4, 3, 7), (6, 1)])
def test_matches_the_slow_reference(shape):
    x = torch.randn(shape, generator=torch.Generator().manual_seed(sum(shape))) + torch.linspace(0, 3, shape[-1])
    assert input_dependence(x) == pytest.approx(_reference(x.numpy()), rel=1e-9, abs=1e-12)
    assert input_dependence(x.double()) == pytest.approx(input_dependence(x), rel=1e-6)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="S >= 2"):
        input_dependence(torch.zeros(1, 4))
    with pytest.raises(ValueError, match="S >= 2"):
        input_dependence(torch.zeros(4))
    with pytest.raises(TypeError, match="floating-point"):
        input_dependence(torch.zeros(4, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="finite"):
        input_dependence(torch.tensor([[0.0, float("nan")], [1.0, 2.0]]))
    with pytest.raises(TypeError, match="torch.Tensor"):
        input_dependence([[0.0], [1.0]])


def test_probe_sees_a_collapsed_network():
    from geomap.model import MapVRNet, ModelConfig

    net = MapVRNet(ModelConfig.tiny()).train()
    x = {"bev": torch.rand(4, 3, 128, 64, generator=torch.Generator().manual_seed(0))}
    live = probe_network(net, x)
    # an untrained decoder's points start at its reference points (the same for every sample)
    assert net.training and live["bev"] > 0.1 and live["logits"] > 0.0 and live["points"] >= 0.0
    with torch.no_grad():
        bev = MapVRNet.bev_features(net, x)
    net.bev_features = lambda inputs: bev[:1].expand_as(bev).clone()  # the same features for every sample
    dead = probe_network(net, x)
    assert dead == {"bev": 0.0, "logits": 0.0, "points": 0.0}


def test_validation_logs_and_draws_the_probe(tmp_path):
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer
    from geomap.engine.viz import plot_learning_curves

    cfg = TrainConfig.from_dict({"data": {"input": "camera", "image_size": [16, 28], "input_size": [32, 16],
                                          "train_frames": 2, "val_frames": 3},
                                 "train": {"steps": 1, "warmup_steps": 0}, "eval": {"metrics": ["raster"]},
                                 "out_dir": str(tmp_path / "run")})
    t = Trainer(cfg, progress=False)
    rec = t.validate()
    probe = rec["input_dependence"]
    assert sorted(probe) == ["bev", "logits", "points"] and all(0.0 <= v <= 1.0 for v in probe.values())
    assert t._probe_inputs["images"].shape[0] == 3  # the val frames there are (fewer than 4)
    assert t.probe() == probe  # fixed samples, same weights: the same figures
    import matplotlib.pyplot as plt

    recs = [{"kind": "train", "step": 1, "loss": 1.0}, rec]
    before = set(plt.get_fignums())
    out = plot_learning_curves(recs, tmp_path / "c.png")
    assert out.stat().st_size > 0 and set(plt.get_fignums()) == before
    raster = TrainConfig.from_dict({"data": {"input": "raster", "input_size": [32, 16], "val_frames": 2},
                                    "eval": {"metrics": ["raster"]}, "out_dir": str(tmp_path / "r")})
    seen = Trainer(raster, progress=False).validate()["input_dependence"]
    assert seen["bev"] > 0.01  # the painted raster's samples differ, and so do its BEV features
    blind = TrainConfig.from_dict({"data": {"input": "raster", "input_size": [32, 16], "val_frames": 2},
                                   "model": {"blind": True}, "eval": {"metrics": ["raster"]},
                                   "out_dir": str(tmp_path / "b")})
    probe = Trainer(blind, progress=False).validate()["input_dependence"]
    assert probe == {"bev": 0.0, "logits": 0.0, "points": 0.0}  # input-blind: nothing differs
