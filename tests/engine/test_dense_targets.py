"""Dense camera targets (PV segmentation, depth): aligned with the cropped images, pooled to the
feature grid, the same on the fly and from a rendered folder."""
import math

import numpy as np
import pytest
import torch

from geomap.bev import CameraRig, resize_crop_nearest
from geomap.data import MapElement, MapFrame
from geomap.engine.inputs import InputBuilder, sample_seed
from geomap.engine.stream import collate_train, dense_truth
from geomap.model.dense import cell_min_depth, depth_bin_index, num_depth_bins, pv_seg_targets
from geomap.render import Canvas

YS = np.linspace(-30.0, 30.0, 2401)
DIVIDER = np.stack([np.full_like(YS, -1.75), YS], 1)
FRAME = MapFrame(gt=[MapElement(0, DIVIDER), MapElement(2, [[6.0, -30.0], [6.0, 30.0]])])


def _builder(scale=(0.75, 1.3)):
    return InputBuilder("camera", Canvas().resized(120, 60), image_size=(64, 112), image_scale=scale)


def _seed_with_big_crop(b):
    for k in range(50):
        s = sample_seed(0, k)
        scale, (x0, y0) = b.augmentation(s)[1]
        if abs(scale - 1) > 0.15 and abs(x0) > 4:
            return s
    raise AssertionError("no seed with a large crop")


def test_resize_crop_nearest_matches_a_slow_reference():
    g = torch.Generator().manual_seed(0)
    maps = torch.rand(2, 3, 11, 17, generator=g)
    for scale, off, size in [(1.37, (3, -2), (11, 17)), (0.6, (-4, 1), (9, 20)), (2.0, (5, 5), (7, 7))]:
        out = resize_crop_nearest(maps, scale, off, size, fill=-1.0)
        h, w = maps.shape[-2:]
        hs, ws = round(h * scale), round(w * scale)
        for v in range(size[0]):
            for u in range(size[1]):
                ur, vr = u + off[0], v + off[1]  # pixel of the resized image
                if not (0 <= ur < ws and 0 <= vr < hs):
                    assert (out[:, :, v, u] == -1).all()
                    continue
                # the source pixel whose centre is nearest to the content position (pixel centres at integers)
                cu, cv = (ur + 0.5) * w / ws - 0.5, (vr + 0.5) * h / hs - 0.5
                iu, iv = min(int(math.floor(cu + 0.5)), w - 1), min(int(math.floor(cv + 0.5)), h - 1)
                assert torch.equal(out[:, :, v, u], maps[:, :, iv, iu]), (scale, u, v)
    m = torch.ones(1, 1, 3, 3, dtype=torch.bool)
    assert resize_crop_nearest(m, 1.0, (1, 1), (3, 3)).sum() == 4 and resize_crop_nearest(m, 1.0, (1, 1), (3, 3)).dtype == torch.bool


def test_cropped_targets_align_with_the_projection_through_the_cropped_intrinsics():
    b = _builder()
    seed = _seed_with_big_crop(b)
    inputs, t = dense_truth(b, FRAME, seed, 1)  # stride 1: the image-resolution targets
    rig = CameraRig(b.rig.names, inputs["intrinsics"].double(), inputs["cam_to_ego"].double(), (64, 112))
    pts = torch.tensor(np.concatenate([DIVIDER, np.zeros((len(YS), 1))], 1), dtype=torch.float64)
    uv, ok = rig.project(pts)
    cam_depth = (pts @ rig.ego_to_cam[:, 2, :3].T + rig.ego_to_cam[:, 2, 3]).T  # (C, N)
    views: dict = {}
    b.sample(FRAME, seed, views=views)
    from geomap.data.rendered import view_truth

    raw_truth = view_truth(b, FRAME, views)
    raw = raw_truth["pv_mask"][:, 0]  # un-cropped: misaligned with the cropped images
    hits = aligned = raw_hits = 0
    errors, raw_errors = [], []
    for c in range(6):
        px = torch.round(uv[c, ok[c]]).long()
        d = cam_depth[c, ok[c]]
        on = t["pv_seg"][c, 0, px[:, 1], px[:, 0]]
        hits, aligned = hits + len(px), aligned + int(on.sum())
        raw_hits += int(raw[c, px[:, 1].numpy(), px[:, 0].numpy()].sum())
        # the depth at the pixel is the point's camera depth (up to the pixel's footprint)
        errors.append((t["depth"][c, px[:, 1], px[:, 0]][on].double() - d[on]).abs() / d[on])
        raw_d = torch.as_tensor(raw_truth["depth"][c, 0])[px[:, 1], px[:, 0]][on].double()
        raw_errors.append((raw_d - d[on]).abs() / d[on])
    errors, raw_errors = torch.cat(errors), torch.cat(raw_errors)
    assert hits > 100 and aligned / hits > 0.9 and raw_hits / hits < 0.7 * aligned / hits
    # far away a pixel spans metres of depth (about d^2 / (f h)): a few per cent at the median
    assert errors.median() < 0.06 and (errors < 0.15).float().mean() > 0.9
    assert raw_errors.median() > 4 * errors.median()


def test_pool_targets_match_slow_loops():
    g = torch.Generator().manual_seed(1)
    mask = torch.rand(2, 3, 37, 50, generator=g) > 0.97
    depth = torch.rand(2, 37, 50, generator=g) * 40
    depth[torch.rand(2, 37, 50, generator=g) > 0.8] = float("inf")
    depth[0, :16, :16] = float("inf")  # a cell without a hit
    depth[1, 0, 0] = 0.0  # BEVDepth's "no hit"
    for s in (8, 16):
        pm, dm = pv_seg_targets(mask, s), cell_min_depth(depth, s)
        assert pm.shape == (2, 3, math.ceil(37 / s), math.ceil(50 / s)) and dm.shape == (2, math.ceil(37 / s), math.ceil(50 / s))
        for i in range(pm.shape[-2]):
            for j in range(pm.shape[-1]):
                cell = mask[..., i * s:(i + 1) * s, j * s:(j + 1) * s]
                assert torch.equal(pm[..., i, j], cell.flatten(-2).any(-1))
                for n in range(2):
                    vals = [float(v) for v in depth[n, i * s:(i + 1) * s, j * s:(j + 1) * s].flatten()
                            if math.isfinite(float(v)) and float(v) > 0]
                    assert float(dm[n, i, j]) == (min(vals) if vals else math.inf)
    assert dm[0, 0, 0] == math.inf


def test_depth_bins_by_hand():
    bins = (1.0, 35.0, 0.5)
    assert num_depth_bins(bins) == 68 and num_depth_bins((1.0, 60.0, 1.0)) == 59
    d = torch.tensor([0.99, 1.0, 1.25, 1.5, 10.26, 34.5, 34.999, 35.0, 60.0, math.inf], dtype=torch.float64)
    want = [-1 if not 1.0 <= x < 35.0 else int((x - 1.0) // 0.5) for x in d.tolist()]
    assert depth_bin_index(d, bins).tolist() == want == [-1, 0, 0, 1, 18, 67, 67, -1, -1, -1]


def test_rendered_folder_gives_the_targets_of_the_fresh_build(tmp_path):
    # render_shards renders on one thread (and restores the count); the fresh build must too, or
    # the images' last bits follow the thread count (the test failed when run alone on 2 threads)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _compare_rendered_and_fresh(tmp_path)
    finally:
        torch.set_num_threads(threads)


def _compare_rendered_and_fresh(tmp_path):
    from geomap.data.rendered import RenderedDataset, render_shards

    b = _builder()
    seeds = [sample_seed(0, i) for i in range(3)]
    render_shards(tmp_path / "r", [FRAME] * 3, b, seeds, {"k": 1}, shard_size=2, progress=False)
    ds = RenderedDataset(tmp_path / "r")
    for i in range(3):
        assert ds.seed(i) == seeds[i]
        x1, t1 = dense_truth(b, FRAME, seeds[i], 16)
        x2, t2 = dense_truth(b, FRAME, 12345, 16, rendered=(ds, i))  # the render's seed counts
        assert all(torch.equal(x1[k], x2[k]) for k in x1) and all(torch.equal(t1[k], t2[k]) for k in t1)
        assert t1["pv_seg"].shape == (6, 3, 4, 7) and bool(t1["pv_seg"].any())


def test_trainer_batches_carry_the_dense_targets_and_real_samples_are_masked(tmp_path, monkeypatch):
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    cfg = TrainConfig.from_dict({"data": {"input": "camera", "image_size": [32, 56], "input_size": [32, 16],
                                          "train_frames": 3, "val_frames": 2},
                                 "model": {"aux_pv": True, "aux_depth": True},
                                 "recipe": {"pv_seg_weight": 2.0, "depth_weight": 3.0},
                                 "train": {"steps": 1, "warmup_steps": 0}, "out_dir": str(tmp_path / "o")})
    tr = Trainer(cfg, progress=False)
    _, targets = collate_train([tr.train_set[(0, 0)], tr.train_set[(1, 1)]])
    assert targets["pv_seg"].shape == (2, 6, 3, 2, 4) and targets["depth"].shape == (2, 6, 2, 4)
    assert targets["dense_valid"].tolist() == [True, True]
    # a sample that gives no views at all (neither rendered nor a real rig) gets empty targets, masked out
    monkeypatch.setattr(InputBuilder, "sample", lambda self, frame, seed, views=None: {
        "images": torch.zeros(6, 3, 32, 56), "intrinsics": torch.eye(3).expand(6, 3, 3),
        "cam_to_ego": torch.eye(4).expand(6, 4, 4)})
    _, t = dense_truth(tr.builder, FRAME, 0, 16)
    assert not bool(t["dense_valid"]) and not t["pv_seg"].any() and t["pv_seg"].shape == (6, 3, 2, 4)


def test_dense_truth_refuses_a_builder_without_images():
    with pytest.raises(ValueError, match="camera images"):
        dense_truth(InputBuilder("lidar", Canvas().resized(32, 16)), FRAME, 0, 16)


def test_a_default_config_builds_no_dense_targets(tmp_path):
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    cfg = TrainConfig.from_dict({"data": {"input": "camera", "image_size": [32, 56], "input_size": [32, 16],
                                          "train_frames": 2, "val_frames": 2},
                                 "train": {"steps": 1, "warmup_steps": 0}, "out_dir": str(tmp_path / "o")})
    tr = Trainer(cfg, progress=False)
    item = tr.train_set[(0, 0)]
    assert tr.train_set.truth_stride is None and not {"pv_seg", "depth", "dense_valid"} & set(item)
    b = InputBuilder.from_config(cfg)
    assert all(torch.equal(item["input"][k], v) for k, v in b.sample(item["frame"], sample_seed(0, 0)).items())
