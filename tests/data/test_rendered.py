"""Rendered sensor datasets: resume after a kill, refusal of a mismatch, bit-exact read-back, PV truth."""
import json
import shutil

import numpy as np
import pytest
import torch

from geomap.classes import DEFAULT_CLASSES
from geomap.data import MapElement, MapFrame, SyntheticWorld
from geomap.data import rendered as rd
from geomap.data.rendered import RenderedDataset, config_fingerprint, pv_ground_truth
from geomap.engine.config import TrainConfig
from geomap.engine.inputs import InputBuilder, sample_seed


def _cfg(**data):
    d = {"input": "camera", "image_size": [16, 28], "input_size": [32, 16], "train_frames": 5, "val_frames": 2}
    d.update(data)
    return TrainConfig.from_dict({"data": d, "train": {"steps": 1, "warmup_steps": 0}})


def _render(cfg, out, frames=5, **kw):
    from geomap.cli.render_cmd import render_config

    return render_config(cfg, out, frames, shard_size=2, progress=False, **kw)


def _checksums(folder):
    return {s["name"]: s["files"] for s in json.loads((folder / "manifest.json").read_text())["shards"]}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "r"
    _render(_cfg(), out)
    return out


def test_read_back_equals_a_fresh_build_bit_for_bit(clean):
    cfg = _cfg()
    ds, b = RenderedDataset(clean), InputBuilder.from_config(cfg)
    world = SyntheticWorld("train", cfg.seed, canvas=cfg.canvas(), classes=cfg.class_table(), length=5)
    assert len(ds) == 5 and ds.verify() == []
    for i in range(5):
        fresh, got = b.sample(world[i], sample_seed(cfg.seed, i)), ds[i]
        assert sorted(got) == sorted(fresh) == ["cam_to_ego", "images", "intrinsics"]
        for k in fresh:
            assert got[k].dtype == fresh[k].dtype and torch.equal(got[k], fresh[k]), (i, k)
        full = ds.get(i)
        assert full["depth"].shape == (6, 1, 16, 28) and full["pv_mask"].shape == (6, 3, 16, 28)
        assert ds.token(i) == world[i].sample_token


def test_fusion_points_read_back_bit_for_bit(tmp_path):
    cfg = _cfg(input="fusion", lidar={"beams": 4, "azimuth_step_deg": 6.0})
    _render(cfg, tmp_path / "f", frames=3)
    ds, b = RenderedDataset(tmp_path / "f"), InputBuilder.from_config(cfg)
    world = SyntheticWorld("train", cfg.seed, canvas=cfg.canvas(), classes=cfg.class_table(), length=3)
    for i in range(3):
        fresh, got = b.sample(world[i], sample_seed(cfg.seed, i)), ds[i]
        assert sorted(got) == sorted(fresh)
        assert len(fresh["points"]) > 0 and torch.equal(got["points"], fresh["points"])
        assert torch.equal(got["images"], fresh["images"])
    assert ds.fingerprint["lidar"]["beams"] == 4


def test_killed_render_resumes_to_the_same_shards(clean, tmp_path, monkeypatch):
    out = tmp_path / "r"
    calls = []
    real = rd.render_sample

    def dying(*a, **k):  # the kill: the third sample never finishes
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(rd, "render_sample", dying)
    with pytest.raises(KeyboardInterrupt):
        _render(_cfg(), out)
    monkeypatch.setattr(rd, "render_sample", real)
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "shard-00000"]  # whole shards only
    with pytest.raises(ValueError, match="incomplete"):
        RenderedDataset(out)
    (out / ".shard-00001.tmpdead").mkdir()  # what a SIGKILL during a shard write leaves
    (out / ".shard-00001.tmpdead" / "images.npy").write_bytes(b"partial")
    _render(_cfg(), out)
    assert _checksums(out) == _checksums(clean)
    assert not list(out.glob(".shard-*"))
    # a shard damaged afterwards is found and rendered again; the sound ones are kept
    kept = (out / "shard-00000" / "images.npy").stat().st_mtime_ns
    with open(out / "shard-00002" / "depth.npy", "r+b") as f:
        f.seek(-4, 2)
        f.write(b"\0\0\0\0")
    assert RenderedDataset(out).verify() == ["shard-00002"]
    _render(_cfg(), out)
    assert _checksums(out) == _checksums(clean) and RenderedDataset(out).verify() == []
    assert (out / "shard-00000" / "images.npy").stat().st_mtime_ns == kept
    for name in _checksums(clean):
        for f in _checksums(clean)[name]:
            assert (out / name / f).read_bytes() == (clean / name / f).read_bytes()


def test_mismatched_config_is_refused(clean, tmp_path):
    ds = RenderedDataset(clean)
    with pytest.raises(ValueError) as e:
        ds.check(config_fingerprint(_cfg(image_size=[32, 56], relief=0.5)))
    msg = str(e.value)
    assert str(clean) in msg and "image_size: rendered [16, 28], config [32, 56]" in msg
    assert "relief: rendered 0.0, config 0.5" in msg
    ds.check(config_fingerprint(_cfg()), frames=5)  # the same settings pass
    with pytest.raises(ValueError, match="holds 5 frames, the config asks for 6"):
        ds.check(config_fingerprint(_cfg()), frames=6)
    with pytest.raises(ValueError, match="appearance"):  # the trainer refuses it too
        from geomap.engine.train import Trainer
        Trainer(_cfg(rendered=str(clean), appearance={"fog": 0.02}), progress=False)
    with pytest.raises(ValueError, match="holds another render"):  # and a render into it with other settings
        _render(_cfg(rig_jitter=[1.0, 0.0]), clean)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    with pytest.raises(ValueError, match="holds no rendered dataset"):
        _render(_cfg(), tmp_path / "other")
    with pytest.raises(ValueError, match="data.rendered"):
        _cfg(rendered=str(clean), input="raster")


def test_trainer_reads_the_rendered_inputs(clean):
    from geomap.engine.train import Trainer

    cfg = _cfg(rendered=str(clean))
    t = Trainer(cfg, progress=False)
    ds = RenderedDataset(clean)
    for key in ((7, 3), (0, 4)):  # any counter k: the input of frame i is the rendered one
        item = t.train_set[key]
        assert all(torch.equal(item["input"][k], ds[key[1]][k]) for k in ds[key[1]])
    from geomap.engine.stream import collate_train

    loader = torch.utils.data.DataLoader(t.train_set, batch_sampler=[[(0, 1), (1, 2)]], collate_fn=collate_train,
                                         num_workers=1)  # a worker maps the shards itself
    inputs, _ = next(iter(loader))
    assert torch.equal(inputs["images"], torch.stack([ds[1]["images"], ds[2]["images"]]))


def test_pv_mask_holds_the_projected_divider():
    from geomap.bev import CameraRig
    from geomap.render import Canvas
    from geomap.sim import make_scene, render_views

    canvas = Canvas().resized(120, 60)
    ys = np.linspace(-30.0, 30.0, 2401)
    divider = np.stack([np.full_like(ys, -1.75), ys], 1)
    frame = MapFrame(gt=[MapElement(0, divider), MapElement(2, [[6.0, -30.0], [6.0, 30.0]]),
                         MapElement(1, [[-4.0, 8.0], [4.0, 8.0], [4.0, 12.0], [-4.0, 12.0]])])
    rig = CameraRig.nuscenes((64, 112))
    views = render_views(make_scene(frame, canvas=canvas, seed=0, num_occluders=0), rig)
    lookup = pv_ground_truth(frame, views["ground_xy"], views["ground_mask"], canvas, DEFAULT_CLASSES)
    pv = pv_ground_truth(frame, views["ground_xy"], views["ground_mask"], canvas, DEFAULT_CLASSES, rig=rig,
                         surface=views["relief"])
    assert (pv >= lookup).all() and (pv[:, 1] == lookup[:, 1]).all()  # the projection adds line pixels only
    assert pv.shape == (6, 3, 64, 112) and pv.dtype == bool
    pts = torch.tensor(np.concatenate([divider, np.zeros((len(ys), 1))], 1), dtype=rig.dtype)
    uv, ok = rig.project(pts)
    vis = views["ground_mask"][:, 0]
    hits = 0
    for c in range(6):
        px = torch.round(uv[c, ok[c]]).long()
        px = px[vis[c, px[:, 1], px[:, 0]]]
        hits += len(px)
        assert pv[c, 0, px[:, 1].numpy(), px[:, 0].numpy()].all(), c
        # the ped crossing's and boundary's channels hold none of the divider's pixels
        assert not pv[c, 2, px[:, 1].numpy(), px[:, 0].numpy()].any()
    assert hits > 100
    # a slow reference: each visible pixel's ground hit within the line's half width of x = -1.75
    xy = views["ground_xy"].numpy()
    near = vis.numpy() & (np.abs(xy[..., 0] + 1.75) < 0.4 / 2 - 0.05) & (np.abs(xy[..., 1]) < 29.9)
    far = vis.numpy() & (np.abs(xy[..., 0] + 1.75) > 0.4 / 2 + 0.05)
    assert near.sum() > 50 and lookup[:, 0][near].all() and not lookup[:, 0][far].any()
    inside = vis.numpy() & (np.abs(xy[..., 0]) < 3.9) & (xy[..., 1] > 8.1) & (xy[..., 1] < 11.9)
    assert inside.sum() > 20 and pv[:, 1][inside].all() and not pv[:, 1][vis.numpy() & (xy[..., 1] < 7.9)].any()
    assert not pv[~vis.numpy()[:, None].repeat(3, 1)].any()  # nothing where the ground is not seen


def test_projected_line_on_the_image_edge_marks_the_edge_pixel():
    """CameraRig.project accepts u = w - 0.5 and v = h - 0.5 (the far pixel edges); torch.round
    takes those half-way values to w and h, which once indexed past the mask (seed 1 of the camera
    ladder's rich world: 'index 112 is out of bounds for axis 3 with size 112')."""
    from geomap.render import Canvas

    class EdgeRig:  # every point projects onto the far corner's edges, in camera 0 only
        dtype, device = torch.float64, torch.device("cpu")

        def project(self, pts):
            n = len(pts)
            uv = torch.tensor([[[111.5, 63.5]], [[-0.5, -0.5]]], dtype=torch.float64).expand(2, n, 2)
            return uv, torch.tensor([[True], [False]]).expand(2, n)

    frame = MapFrame(gt=[MapElement(0, [[0.0, 0.0], [0.0, 1.0]])])
    out = rd._project_lines(frame, DEFAULT_CLASSES, Canvas(), EdgeRig(), None, 0.5, (2, 64, 112))
    assert out.shape == (2, 3, 64, 112)
    k = DEFAULT_CLASSES.ids.index(0)
    assert out[0, k, 63, 111] and int(out.sum()) == 1  # the last pixel, nothing in camera 1


def test_bad_input_is_refused(clean):
    with pytest.raises(ValueError, match="ground_xy, ground_mask"):
        pv_ground_truth(MapFrame(), torch.zeros(1, 2, 2), torch.ones(1, 2, 2, dtype=torch.bool), _cfg().canvas(),
                        DEFAULT_CLASSES)
    with pytest.raises(FileNotFoundError, match="no manifest.json"):
        RenderedDataset(clean / "shard-00000")
    with pytest.raises(IndexError, match="index"):
        RenderedDataset(clean)[5]
    with pytest.raises(ValueError, match="renders synthetic sensor inputs"):
        _render(_cfg(input="raster"), clean.parent / "x")


def test_cli_render_and_resume(tmp_path, capsys):
    from geomap.cli import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("data: {input: camera, image_size: [16, 28], input_size: [32, 16]}\n")
    args = ["data", "render", "--config", str(cfg), "--frames", "3", "--shard-size", "2", "--quiet",
            "--out", str(tmp_path / "r")]
    assert main(args) == 0 and "rendered 3 train frames" in capsys.readouterr().out
    before = _checksums(tmp_path / "r")
    shutil.rmtree(tmp_path / "r" / "shard-00001")
    assert main(args) == 0 and _checksums(tmp_path / "r") == before
    assert main(args[:-1] + [str(tmp_path / "r"), "--set", "data.image_size=[32,56]"]) == 2
    assert "image_size: rendered [16, 28], config [32, 56]" in capsys.readouterr().err


def test_worker_processes_write_the_same_shards(clean, tmp_path):
    _render(_cfg(), tmp_path / "w", workers=2)
    assert _checksums(tmp_path / "w") == _checksums(clean)
