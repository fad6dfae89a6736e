"""Dense pretraining of the camera branch: backbone + neck + PV segmentation and depth heads.

:func:`pretrain` trains the image backbone and the neck of a camera (or fusion) config with the
dense camera terms alone (:mod:`geomap.model.dense`: MapTRv2's perspective-view segmentation and
the depth bins), on the config's rendered folder (``data.rendered``) or on synthetic samples
built on the fly, and writes ``backbone.pt`` and ``neck.pt`` (plain state dicts) into its output
folder. Any camera config of the same backbone shape then starts from them:
``--set model.backbone.weights=DIR/backbone.pt`` (and, with the same ``embed_dims`` and
``neck_stride``, ``--set model.backbone.neck_weights=DIR/neck.pt``).

Example:
    >>> # pretrain(load_config("configs/camera_cpu.yaml"), steps=500, out="runs/pre"); see docs/training.md
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import torch

from .config import TrainConfig

__all__ = ["pretrain", "pretrain_setup", "PRETRAIN_FILES", "MAPTRV2_PV_SEG_WEIGHT", "MAPTRV2_DEPTH_WEIGHT"]

PRETRAIN_FILES = ("backbone.pt", "neck.pt", "pretrain.json", "log.jsonl")
MAPTRV2_PV_SEG_WEIGHT = 2.0  # loss_pv_seg loss_weight of MapTRv2's configs
MAPTRV2_DEPTH_WEIGHT = 3.0  # loss_depth_weight of its LSSTransform


def pretrain_setup(cfg: TrainConfig):
    """``(net, criterion, samples)`` of a pretraining run of ``cfg``.

    The network is the config's :class:`~geomap.model.MapVRNet` with both dense heads
    (``aux_pv``, ``aux_depth``; only the backbone, the neck and the heads are used); the
    criterion has the recipe's ``pv_seg_weight`` and ``depth_weight`` (MapTRv2's 2 and 3 where
    the config leaves them at 0) and no BEV term; the samples carry the dense targets at the
    neck's stride (:class:`~geomap.engine.stream.TrainSamples`).

    Example:
        >>> cfg = TrainConfig.from_dict({"data": {"input": "camera", "image_size": [32, 56], "train_frames": 2}})
        >>> net, crit, samples = pretrain_setup(cfg)
        >>> crit.recipe.pv_seg_weight, crit.recipe.depth_weight, crit.recipe.seg_weight, len(samples)
        (2.0, 3.0, 0.0, 2)
    """
    from geomap.data import MapDataset
    from geomap.model import MapVRNet, SetCriterion

    from .inputs import InputBuilder
    from .stream import TrainSamples
    from .train import _rendered_inputs, build_frames

    if cfg.data.input not in ("camera", "fusion"):
        raise ValueError(f"data.input: pretraining trains the camera branch, so needs 'camera' or 'fusion', got "
                         f"{cfg.data.input!r}")
    if cfg.data.source != "synthetic":
        raise ValueError(f"data.source: pretraining needs the rendered truth of synthetic views, got "
                         f"{cfg.data.source!r}")
    model_cfg = cfg.model_config().replace(aux_pv=True, aux_depth=True)
    r = cfg.make_recipe()
    recipe = r.replace(seg_weight=0.0, pv_seg_weight=r.pv_seg_weight or MAPTRV2_PV_SEG_WEIGHT,
                       depth_weight=r.depth_weight or MAPTRV2_DEPTH_WEIGHT)
    net = MapVRNet(model_cfg)
    criterion = SetCriterion(recipe, classes=cfg.class_table(), canvas=cfg.canvas(), depth_bins=model_cfg.depth_bins)
    frames = build_frames(cfg, "train")
    maps = MapDataset(frames, canvas=cfg.canvas(), classes=cfg.class_table(), num_points=model_cfg.num_points,
                      perm_pattern=cfg.data.perm_pattern, seed=cfg.seed)
    samples = TrainSamples(maps, InputBuilder.from_config(cfg), seed=cfg.seed, inputs=_rendered_inputs(cfg, frames),
                           truth_stride=model_cfg.backbone.neck_stride)
    return net, criterion, samples


def _dense_parameters(net) -> list:
    return [p for m in (net.backbone, net.neck, net.pv_head, net.depth_head) for p in m.parameters() if p.requires_grad]


def pretrain(cfg: TrainConfig, *, steps: int, out, progress: bool = True) -> dict:
    """Pretrain the backbone and neck of ``cfg`` for ``steps`` steps; write them into ``out``.

    AdamW at ``train.lr`` (the backbone too: it is what is trained here), ``train.weight_decay``,
    ``train.grad_clip``, linear warm-up (``train.warmup_steps``, at most a tenth of ``steps``)
    and cosine decay over ``steps``; ``train.batch_size`` samples a step, drawn as the training
    stream draws them (:class:`~geomap.engine.stream.StepBatchSampler`), ``data.workers``
    loader workers; float32. One JSON line per step in ``out/log.jsonl``.

    Args:
        cfg: a camera or fusion config with a synthetic source (``data.rendered`` is read when set).
        steps: optimisation steps (>= 1).
        out: output folder (created; ``backbone.pt``, ``neck.pt``, ``pretrain.json``, ``log.jsonl``).
        progress: a tqdm bar.

    Returns:
        ``{"steps", "first_loss", "last_loss", "backbone", "neck", "step_time_s", "net"}`` (the
        trained network, for tests).
    """
    from tqdm import tqdm

    from geomap._io import atomic_path, write_json

    from .stream import StepBatchSampler, collate_train
    from .train import lr_factor, seed_everything

    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out: {out} exists and is not a folder")
    seed_everything(cfg.seed)
    device = cfg.resolved_device()
    net, criterion, samples = pretrain_setup(cfg)
    net.to(device).train()
    t = dataclasses.replace(cfg.train, steps=steps, warmup_steps=min(cfg.train.warmup_steps, steps // 10))
    params = _dense_parameters(net)
    opt = torch.optim.AdamW(params, lr=t.lr, weight_decay=t.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, t))
    loader = torch.utils.data.DataLoader(samples, batch_sampler=StepBatchSampler(len(samples), t.batch_size, steps,
                                                                                 seed=cfg.seed),
                                         collate_fn=collate_train, num_workers=cfg.data.workers)
    out.mkdir(parents=True, exist_ok=True)
    (out / "log.jsonl").write_text("")
    losses, times = [], []
    with tqdm(total=steps, desc=f"pretrain {cfg.name}", disable=not progress, unit="step", dynamic_ncols=True) as bar:
        for step, (inputs, targets) in enumerate(loader):
            t0 = time.perf_counter()
            feats = net.image_features(inputs["images"].to(device))
            dense = net.dense_outputs(feats)
            targets = {k: targets[k].to(device) for k in ("pv_seg", "depth", "dense_valid")}
            loss, terms = criterion(dense, targets, dense_only=True)
            if not math.isfinite(float(loss.detach())):
                raise FloatingPointError(f"step {step}: the pretraining loss is not finite (terms {terms})")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, t.grad_clip)
            opt.step()
            sched.step()
            times.append(time.perf_counter() - t0)
            losses.append(float(loss.detach()))
            with open(out / "log.jsonl", "a") as f:
                f.write(json.dumps({"kind": "pretrain", "step": step + 1, "loss": losses[-1], **terms,
                                    "step_time_s": times[-1]}) + "\n")
            bar.update(1)
            bar.set_postfix(loss=f"{losses[-1]:.3f}")
    paths = {}
    for name, module in (("backbone", net.backbone), ("neck", net.neck)):
        with atomic_path(out / f"{name}.pt") as tmp:
            torch.save({k: v.detach().cpu() for k, v in module.state_dict().items()}, tmp)
        paths[name] = str(out / f"{name}.pt")
    mc = net.cfg
    write_json({"steps": steps, "config": cfg.to_dict(), "backbone": mc.backbone.to_dict(),
                "embed_dims": mc.embed_dims, "depth_bins": list(mc.depth_bins), "first_loss": losses[0],
                "last_loss": losses[-1]}, out / "pretrain.json")
    return {"steps": steps, "first_loss": losses[0], "last_loss": losses[-1], **paths,
            "step_time_s": sorted(times)[len(times) // 2], "net": net}
