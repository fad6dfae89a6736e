"""The training loop: MapTR's optimisation recipe around :mod:`geomap.model`.

AdamW (backbone learning rate x ``backbone_lr_mult``, weight decay), gradient clipping,
linear warm-up then cosine decay, AMP on CUDA (``torch.autocast`` + ``GradScaler``; the losses
run in float32), DistributedDataParallel under ``torchrun``, periodic validation with
AP_raster and AP_Chamfer, atomic checkpoints with every state needed for an exact resume,
a JSON-lines log (one record per step, one per validation) and learning-curve PNGs.

A non-finite loss stops the run with :class:`NonFiniteError` naming the step and the loss
terms that are not finite; a non-finite gradient names the step and the first parameter
(under AMP the scaler skips such steps; ``max_bad_steps`` in a row stop the run).

Example:
    >>> from geomap.engine.config import TrainConfig
    >>> cfg = TrainConfig.from_dict({"train": {"steps": 1, "warmup_steps": 0}})
    >>> lr_factor(0, cfg.train), round(lr_factor(1, cfg.train), 6)
    (1.0, 0.001)
"""
from __future__ import annotations

import json
import math
import os
import random
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from geomap._io import read_frames

from .allocator import retain_freed_memory
from .checkpoint import load_checkpoint, save_checkpoint
from .config import TrainConfig, TrainSection
from .distributed import DistInfo, all_reduce_mean, barrier, cleanup, init_distributed, wrap_model
from .inputs import InputBuilder, to_device
from .stream import StepBatchSampler, TrainSamples, collate_train

__all__ = ["Trainer", "NonFiniteError", "lr_factor", "build_frames", "seed_everything", "train",
           "evaluate_frames", "read_frames_json", "prepare_out_dir", "config_differences", "with_config_defaults", "truncate_log",
           "remove_stale_temporaries", "check_out_dir", "set_aside_run", "restore_run", "recover_replaced_run",
           "RUN_FILES", "data_paths"]

VAL_SEED_OFFSET = 1_000_003  # validation input noise is seeded apart from training samples


class NonFiniteError(RuntimeError):
    """Training produced a NaN/inf loss or gradient; the message names the step and the term."""


def lr_factor(step: int, t: TrainSection) -> float:
    """Learning-rate multiplier at ``step``: linear warm-up from ``warmup_ratio`` to 1 over
    ``warmup_steps``, then cosine decay to ``min_lr_ratio`` at ``decay_frac * steps`` (MapTR's
    schedule with the default ``decay_frac`` 1), held there for the remaining steps.

    Args:
        step: optimisation steps done.
        t: the ``train`` section of the config.

    Returns:
        The multiplier of the base learning rate.
    """
    if step < t.warmup_steps:
        return t.warmup_ratio + (1.0 - t.warmup_ratio) * step / t.warmup_steps
    span = max(1.0, t.decay_frac * t.steps - t.warmup_steps)
    progress = min(1.0, (step - t.warmup_steps) / span)
    return t.min_lr_ratio + (1.0 - t.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (all devices).

    Args:
        seed: the seed.

    Returns:
        None.

    Example:
        >>> seed_everything(1); a = torch.rand(1); seed_everything(1); bool(torch.rand(1) == a)
        True
    """
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def build_frames(cfg: TrainConfig, split: str):
    """The frames of a split (``"train"`` or ``"val"``) as the config describes them.

    Synthetic frames come from :class:`geomap.data.SyntheticWorld` (train and val seeds are
    disjoint); Argoverse 2 frames from :func:`geomap.data.av2_frames` with virtual poses (when
    both splits read the log, val takes the first ``val_frames`` frames and train the rest);
    ``json`` frames from a toolkit frames file.

    Args:
        cfg: the run config (``data`` section).
        split: ``"train"`` or ``"val"``.

    Returns:
        A sequence of :class:`geomap.data.MapFrame`.

    Example:
        >>> cfg = TrainConfig.from_dict({"data": {"val_frames": 2}})
        >>> len(build_frames(cfg, "val"))
        2
    """
    canvas = cfg.canvas()
    classes = cfg.class_table()
    source = cfg.data.source if split == "train" else cfg.data.val_source
    n = cfg.data.train_frames if split == "train" else cfg.data.val_frames
    if source == "synthetic":
        from geomap.data import SyntheticWorld

        return SyntheticWorld(split=split, seed=cfg.seed, canvas=canvas, classes=classes, length=n)
    if source in ("nuscenes", "av2_sensor"):
        from .inputs import sensor_frames

        return sensor_frames(cfg, split)
    if source == "json":
        frames = read_frames(cfg.data.train_json if split == "train" else cfg.data.val_json)
        if not frames:
            raise ValueError(f"data: the {split} frames file has no frames")
        return frames[:n]
    from geomap.data import av2_frames

    log = Path(cfg.data.av2_log)
    if not log.exists():
        raise FileNotFoundError(f"data.av2_log: no such directory {str(log)!r}")
    both = cfg.data.source == cfg.data.val_source == "av2"
    virtual = max(cfg.data.av2_virtual, n + (cfg.data.val_frames if both and split == "train" else 0))
    frames = list(av2_frames(log, virtual=virtual, seed=cfg.seed, canvas=canvas, classes=classes))
    if both:
        frames = frames[:cfg.data.val_frames] if split == "val" else frames[cfg.data.val_frames:]
    if not frames:
        raise ValueError(f"data: the Argoverse 2 log {str(log)!r} gave no {split} frames")
    return frames[:n]


read_frames_json = read_frames  # the one frames reader (geomap._io.read_frames), under its older name


def evaluate_frames(frames, metrics=("raster", "chamfer"), *, canvas=None, classes=None, workers: int = 1) -> dict:
    """AP_raster and AP_Chamfer of predicted frames, per class and mean, in points (0-100).

    The published settings of :mod:`geomap.metrics`, with the run's range and class table;
    AP_Chamfer skips ground truths of fewer than 2 points (``skip_short_gt``) instead of
    stopping the run. Classes without ground truth (``-1`` in the metrics) are left out.

    Args:
        frames: :class:`geomap.data.MapFrame` list with ``gt`` and ``dt``.
        metrics: which of ``"raster"``, ``"chamfer"``.
        canvas: the BEV range (default: the metrics' default range).
        classes: the class table (default: ``DEFAULT_CLASSES``).
        workers: processes for the metrics.

    Returns:
        ``{"ap_raster": {"divider", "ped_crossing", "boundary", "mean"}, "ap_chamfer": {...,
        "mean"}}`` (keys of the metrics asked for).

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> line = [[0.0, -20.0], [0.0, 20.0]]
        >>> f = MapFrame(gt=[MapElement(0, line)], dt=[MapElement(0, line, 0.9)])
        >>> r = evaluate_frames([f])
        >>> r["ap_raster"]["divider"], r["ap_chamfer"]["divider"]
        (100.0, 100.0)
    """
    from geomap.classes import DEFAULT_CLASSES

    classes = DEFAULT_CLASSES if classes is None else classes
    frames = list(frames)
    out = {}
    if "raster" in metrics:
        from geomap.metrics import RasterConfig, ap_raster, raster_summary

        rc = RasterConfig(classes=classes) if canvas is None else \
            RasterConfig(classes=classes, x_range=tuple(canvas.x_range), y_range=tuple(canvas.y_range))
        summary = raster_summary(ap_raster(frames, rc, progress=False, workers=workers))
        out["ap_raster"] = {k: 100.0 * float(v) for k, v in summary.items() if float(v) >= 0}
    if "chamfer" in metrics:
        from geomap.metrics import ChamferConfig, ap_chamfer

        res = ap_chamfer(frames, ChamferConfig(classes=classes, skip_short_gt=True), progress=False, workers=workers)
        d = {k: 100.0 * float(v) for k, v in res.items() if k != "mAP" and "@" not in k and float(v) >= 0}
        d["mean"] = 100.0 * float(res["mAP"])
        out["ap_chamfer"] = d
    return out


class Trainer:
    """One training run (build, train, validate, checkpoint, resume).

    Args:
        cfg: the :class:`~geomap.engine.config.TrainConfig`.
        progress: show the tqdm bar (rank 0 only).
        dist_info: a :class:`~geomap.engine.distributed.DistInfo`; default: from the
            environment (``torchrun``) via :func:`init_distributed`.

    Example:
        >>> # Trainer(cfg).fit() trains cfg.train.steps steps; see docs/training.md.
    """

    def __init__(self, cfg: TrainConfig, *, progress: bool = True, dist_info: DistInfo | None = None):
        from geomap.data import MapDataset
        from geomap.model import MapVRNet, SetCriterion

        if not isinstance(cfg, TrainConfig):
            raise TypeError(f"cfg: expected a TrainConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        device = cfg.resolved_device()
        self.dist = dist_info if dist_info is not None else init_distributed(device)
        self.device = self.dist.device if self.dist.enabled else device
        if self.device.type == "cpu" and cfg.train.cpu_allocator == "retain":
            retain_freed_memory()  # no page faults on the step's temporaries (see geomap.engine.allocator)
        self.progress = progress and self.dist.is_main
        seed_everything(cfg.seed)
        self.classes = cfg.class_table()
        self.canvas = cfg.canvas()
        self.model_cfg = cfg.model_config()
        self.net = MapVRNet(self.model_cfg).to(self.device)
        self.model = wrap_model(self.net, self.dist)
        self.recipe = cfg.make_recipe()  # recipe.name with the recipe fields set in the config
        # with DDP, the loss normalizer (number of ground truths) is the mean over ranks, as MapTR
        reducer = (lambda n: all_reduce_mean(n, self.dist)) if self.dist.enabled else None
        self.criterion = SetCriterion(self.recipe, classes=self.classes, canvas=self.canvas, num_gts_reducer=reducer,
                                      one2many=self.model_cfg.one2many,  # MapTRv2's one-to-many group, if enabled
                                      depth_bins=self.model_cfg.depth_bins)
        if hasattr(self.criterion, "to"):
            self.criterion.to(self.device)
        t = cfg.train
        ids = {id(p) for p in self.net.backbone_parameters()}
        backbone = [p for p in self.net.parameters() if p.requires_grad and id(p) in ids]
        others = [p for p in self.net.parameters() if p.requires_grad and id(p) not in ids]
        groups = [{"params": others, "lr": t.lr}]
        if backbone:
            groups.append({"params": backbone, "lr": t.lr * t.backbone_lr_mult})
        self.optimizer = torch.optim.AdamW(groups, lr=t.lr, weight_decay=t.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: lr_factor(s, t))
        self.use_amp = bool(t.amp and self.device.type == "cuda")
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp) if self.use_amp else None
        self.builder = InputBuilder.from_config(cfg)
        self.train_frames = self._checked(build_frames(cfg, "train"), "train")
        self._val_frames = None
        self.train_set = TrainSamples(MapDataset(self.train_frames, canvas=self.canvas, classes=self.classes,
                                                 num_points=self.model_cfg.num_points,
                                                 perm_pattern=cfg.data.perm_pattern, seed=cfg.seed),
                                      self.builder, seed=cfg.seed, inputs=_rendered_inputs(cfg, self.train_frames),
                                      truth_stride=_truth_stride(self.recipe, self.model_cfg))
        self._probe_inputs = None  # the fixed samples of the input-dependence probe (built on first use)
        self.step = 0
        self.bad_steps = 0
        self.out_dir = Path(cfg.out_dir)
        self.log_path = self.out_dir / "log.jsonl"
        self.history: list[dict] = []
        self.on_first_save = None  # called once, after the first checkpoint is written (see train)

    # -- state ---------------------------------------------------------------------------
    @property
    def val_frames(self):
        """The validation frames (built on first use)."""
        if self._val_frames is None:
            self._val_frames = self._checked(build_frames(self.cfg, "val"), "val")
        return self._val_frames

    def _checked(self, frames, split: str):
        """``frames`` after :func:`geomap.data.dataset.check_frames` (its warnings go to stderr)."""
        import sys

        from geomap.data.dataset import check_frames

        d = self.cfg.data
        source = d.source if split == "train" else d.val_source
        cams = self.model_cfg.num_cameras if d.input in ("camera", "fusion", "lift") and \
            source in ("nuscenes", "av2_sensor", "json") else None
        warnings = check_frames(frames, classes=self.classes, where=f"data ({split}, source {source})",
                                wanted=d.train_frames if split == "train" else d.val_frames, num_cameras=cams)
        if self.dist.is_main:
            for w in warnings:
                print(f"geomap: warning: {w}", file=sys.stderr)
        return frames

    def save(self, path=None) -> Path:
        """Write the full training state (atomically) to ``path`` (default ``out_dir/last.pt``)."""
        path = Path(path) if path is not None else self.out_dir / "last.pt"
        out = save_checkpoint(path, model=self.net, optimizer=self.optimizer, scheduler=self.scheduler,
                              scaler=self.scaler, step=self.step, config=self.cfg.to_dict(),
                              model_config=self.model_cfg.to_dict(), extra={"bad_steps": self.bad_steps})
        hook, self.on_first_save = self.on_first_save, None
        if hook is not None:
            hook()
        return out

    def resume(self, path, *, allow_changes: bool = False, tidy: bool = True) -> int:
        """Restore a state written by :meth:`save` (RNG included); returns the step reached.

        The run must be the checkpoint's: the same model config (always), and the same seed,
        recipe, data and schedule (unless ``allow_changes``; settings that do not change the
        trained weights, such as ``out_dir`` or ``eval``, may differ). ``train.steps`` below the
        checkpoint's step is refused. The log is cut back to the checkpoint's step (steps redone
        after a crash are not logged twice) and stale temporary files are removed (``tidy``;
        :func:`train` does it itself once every check has passed). Nothing is written before
        every check has passed.
        """
        from .checkpoint import set_rng_state

        state = load_checkpoint(path, map_location=self.device)
        saved_model = with_model_defaults(state.get("model_config"))
        if saved_model and saved_model != self.model_cfg.to_dict():
            diff = sorted(k for k, v in self.model_cfg.to_dict().items() if saved_model.get(k) != v)
            raise ValueError(f"checkpoint {str(path)!r}: its model config differs from this run's in {diff}")
        step = state.get("step")
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"checkpoint {str(path)!r}: field 'step': expected an integer >= 0, got {step!r}")
        if self.cfg.train.steps < step:
            raise ValueError(f"train.steps: {self.cfg.train.steps} is below the step of checkpoint "
                             f"{str(path)!r} ({step})")
        diff = config_differences(with_config_defaults(state.get("config") or {}), self.cfg.to_dict())
        if diff and not allow_changes:
            raise ValueError(f"checkpoint {str(path)!r}: this run differs from the checkpoint's in "
                             f"{'; '.join(diff)} (an exact resume needs the same settings; pass --allow-changes "
                             f"to continue anyway)")
        try:
            self.net.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            if self.scaler is not None and state.get("scaler") is not None:
                self.scaler.load_state_dict(state["scaler"])
            set_rng_state(state["rng"])
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, ArithmeticError) as e:  # content
            raise ValueError(f"checkpoint {str(path)!r}: cannot restore the training state "
                             f"({type(e).__name__}: {' '.join(str(e).split())[:300]})") from None
        self.step = step
        self.bad_steps = int(state.get("extra", {}).get("bad_steps", 0))
        if self.dist.is_main and tidy:
            truncate_log(self.log_path, step)
            remove_stale_temporaries(self.out_dir)
        return self.step

    # -- one step ------------------------------------------------------------------------
    def _targets_to_device(self, targets: dict) -> dict:
        out = {}
        for k, v in targets.items():
            if isinstance(v, list) and v and isinstance(v[0], torch.Tensor):
                out[k] = [x.to(self.device, non_blocking=True) for x in v]
            elif isinstance(v, torch.Tensor):  # the stacked dense camera targets
                out[k] = v.to(self.device, non_blocking=True)
            else:
                out[k] = v
        return out

    def train_step(self, inputs: dict, targets: dict) -> dict:
        """One optimisation step on a collated batch; returns the logged record."""
        t0 = time.perf_counter()
        self.model.train()
        inputs = to_device(inputs, self.device)
        targets = self._targets_to_device(targets)
        amp = torch.autocast("cuda", dtype=torch.float16) if self.use_amp else nullcontext()
        with amp:
            out = self.model(inputs)
        out = _float_outputs(out)
        # the dense warm-up: the first train.dense_warmup_steps steps train the dense terms alone
        warm = {"dense_only": True} if self.step < self.cfg.train.dense_warmup_steps else {}
        loss, terms = self.criterion(out, targets, **warm)
        terms = {k: float(v) for k, v in terms.items()}
        finite = torch.isfinite(loss.detach()).to(torch.float32)
        if self.dist.enabled:  # every rank stops together (one rank alone would leave the others waiting)
            finite = all_reduce_mean(finite, self.dist)
        if not bool(finite >= 1.0):
            bad = [k for k, v in terms.items() if not math.isfinite(v)]
            if math.isfinite(float(loss.detach())):
                raise NonFiniteError(f"step {self.step}: the loss is not finite on another rank; stopping")
            raise NonFiniteError(f"step {self.step}: the loss is {float(loss.detach())} (non-finite terms: "
                                 f"{', '.join(bad) if bad else 'none reported, the total'}); "
                                 f"stopping instead of training on garbage")
        self.optimizer.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            loss.backward()
        params = [p for p in self.net.parameters() if p.grad is not None]
        grad_norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.train.grad_clip)
        if not bool(torch.isfinite(grad_norm)):
            name = next((n for n, p in self.net.named_parameters()
                         if p.grad is not None and not bool(torch.isfinite(p.grad).all())), "?")
            if self.scaler is None:
                raise NonFiniteError(f"step {self.step}: non-finite gradient (first in parameter {name!r}; "
                                     f"loss terms {terms}); stopping instead of training on garbage")
            self.bad_steps += 1
            if self.bad_steps >= self.cfg.train.max_bad_steps:
                raise NonFiniteError(f"step {self.step}: {self.bad_steps} AMP steps in a row with non-finite "
                                     f"gradients (last in parameter {name!r}); stopping")
        else:
            self.bad_steps = 0
        if self.scaler is not None:
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        loss_value = float(all_reduce_mean(loss.detach(), self.dist))
        return {"kind": "train", "step": self.step, "loss": loss_value, **terms,
                "grad_norm": float(grad_norm), "lr": self.optimizer.param_groups[0]["lr"],
                "step_time_s": time.perf_counter() - t0}

    # -- validation ----------------------------------------------------------------------
    def predict(self, frames=None, *, progress: bool = False, inputs=None):
        """Predicted copies of ``frames`` (default: the validation frames); ``inputs``: optional
        prebuilt inputs, one per frame (:func:`~geomap.engine.predict.predict_frames`)."""
        from .predict import predict_frames

        frames = self.val_frames if frames is None else frames
        return predict_frames(self.net, frames, self.builder.without_augmentation(), self.canvas, batch_size=self.cfg.train.batch_size,
                              max_det=self.cfg.eval.max_det, score_threshold=self.cfg.eval.score_threshold,
                              device=self.device, seed=self.cfg.seed + VAL_SEED_OFFSET, progress=progress, inputs=inputs)

    def validate(self, frames=None, *, inputs=None) -> dict:
        """AP_raster and AP_Chamfer (points 0-100) and the polyline quality (jaggedness, spacing
        CV of predictions scoring >= 0.3 and of the ground truth) on ``frames`` (default:
        validation frames), their inputs built fresh or given (``inputs``, one per frame)."""
        t0 = time.perf_counter()
        preds = self.predict(frames, inputs=inputs)
        res = evaluate_frames(preds, self.cfg.eval.metrics, canvas=self.canvas, classes=self.classes,
                              workers=self.cfg.eval.workers)
        from geomap.metrics.quality import polyline_quality

        quality = polyline_quality(preds, classes=self.classes)  # jaggedness of predictions scoring >= 0.3
        probe = self.probe()  # every input: the painted raster's is the reference a sensor run is read against
        return {"kind": "val", "step": self.step, **res, "quality": quality,
                **({"input_dependence": probe} if probe else {}),
                "val_time_s": time.perf_counter() - t0, "frames": len(preds)}

    PROBE_SAMPLES = 4  # the fixed validation samples of the input-dependence probe

    def probe(self) -> dict | None:
        """The input-dependence probe (:func:`geomap.engine.probe.probe_network`) on the first
        :attr:`PROBE_SAMPLES` validation samples (the inputs validation gives them); None with
        fewer than 2 validation frames."""
        from .inputs import sample_seed
        from .probe import probe_network

        if self._probe_inputs is None:
            frames = [self.val_frames[i] for i in range(min(self.PROBE_SAMPLES, len(self.val_frames)))]
            if len(frames) < 2:
                return None
            b = self.builder.without_augmentation()
            seed = self.cfg.seed + VAL_SEED_OFFSET
            self._probe_inputs = b.collate([b.sample(f, sample_seed(seed, i)) for i, f in enumerate(frames)])
        return probe_network(self.net, to_device(self._probe_inputs, self.device))

    # -- the loop ------------------------------------------------------------------------
    def _log(self, record: dict) -> None:
        self.history.append(record)
        if not self.dist.is_main:
            return
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "a") as f:
            f.write(json.dumps(record) + "\n")

    def fit(self, until: int | None = None, *, validate: bool = True, curves: bool = True) -> dict:
        """Train from the current step to ``until`` (default ``train.steps``).

        Validation every ``val_every`` steps and at the end (rank 0), a checkpoint every
        ``ckpt_every`` steps and at the end, learning curves when done.

        Args:
            until: stop after this many steps in total (a run may be stopped early and
                resumed; the schedule always follows ``train.steps``).
            validate: run the periodic validation.
            curves: write ``out_dir/curves.png`` at the end.

        Returns:
            ``{"step", "last_train", "last_val", "step_time_s"}`` (median step time).
        """
        from tqdm import tqdm

        t = self.cfg.train
        end = t.steps if until is None else min(int(until), t.steps)
        sampler = StepBatchSampler(len(self.train_set), t.batch_size, end, seed=self.cfg.seed,
                                   start_step=self.step, rank=self.dist.rank, world=self.dist.world)
        loader = torch.utils.data.DataLoader(self.train_set, batch_sampler=sampler, collate_fn=collate_train,
                                             num_workers=self.cfg.data.workers,
                                             persistent_workers=False)
        bar = tqdm(total=end, initial=self.step, desc=f"train {self.cfg.name}", disable=not self.progress,
                   unit="step", dynamic_ncols=True)
        last_val = None
        times = []
        try:
            t_data = time.perf_counter()
            for inputs, targets in loader:
                data_s = time.perf_counter() - t_data  # waiting for the batch (input building / workers)
                rec = self.train_step(inputs, targets)
                rec["data_time_s"] = data_s
                times.append(rec["step_time_s"])
                self._log(rec)
                bar.update(1)
                bar.set_postfix(loss=f"{rec['loss']:.3f}", it_s=f"{1.0 / max(rec['step_time_s'], 1e-9):.2f}")
                do_val = validate and self.step % t.val_every == 0 and self.step < end
                do_ckpt = self.step % t.ckpt_every == 0
                if self.dist.is_main and do_ckpt:  # saved before validating: a failing validation loses no step
                    self.save()
                if self.dist.is_main and do_val:
                    last_val = self.validate()
                    self._log(last_val)
                    if self.progress:
                        bar.write(_val_line(last_val))
                if do_val or do_ckpt:  # the other ranks wait for rank 0 only at these steps
                    barrier(self.dist)
                t_data = time.perf_counter()
        finally:
            bar.close()
        if self.dist.is_main:
            self.save()  # before the last validation (the checkpoint holds no metrics)
            if validate and (last_val is None or last_val["step"] != self.step):
                last_val = self.validate()
                self._log(last_val)
                if self.progress:
                    print(_val_line(last_val))
            if curves and (self.history or (self.log_path.exists() and self.log_path.stat().st_size)):
                from .viz import plot_learning_curves

                plot_learning_curves(self.log_path if self.log_path.exists() else self.history,
                                     self.out_dir / "curves.png", title=self.cfg.name)
        barrier(self.dist)
        train_recs = [r for r in self.history if r["kind"] == "train"]
        return {"step": self.step, "last_train": train_recs[-1] if train_recs else None, "last_val": last_val,
                "step_time_s": float(np.median(times)) if times else None}

    def close(self) -> None:
        """Leave the process group, if any."""
        cleanup(self.dist)


def _truth_stride(recipe, model_cfg) -> int | None:
    """The feature stride of the dense camera targets, when the recipe trains a dense camera term."""
    if recipe.pv_seg_weight > 0 or recipe.depth_weight > 0:
        return model_cfg.backbone.neck_stride
    return None


def _rendered_inputs(cfg: TrainConfig, frames):
    """The training inputs read from ``data.rendered`` (checked against the config), or None."""
    if cfg.data.rendered is None:
        return None
    from geomap.data.rendered import RenderedDataset, config_fingerprint

    rendered = RenderedDataset(cfg.data.rendered)
    rendered.check(config_fingerprint(cfg, "train"), frames=len(frames))
    for i in sorted({0, len(frames) - 1}):  # the same world: the tokens of the first and last frames
        token = rendered.token(i)
        if token and token != str(getattr(frames[i], "sample_token", "")):
            raise ValueError(f"data.rendered {cfg.data.rendered!r}: frame {i} is {token!r} there, "
                             f"{getattr(frames[i], 'sample_token', None)!r} in this config's world")
    return rendered


def _float_outputs(out):
    """The network's outputs in float32 (after AMP): tensors, lists of them, nested dicts (the
    one-to-many group)."""
    if isinstance(out, torch.Tensor):
        return out.float()
    if isinstance(out, dict):
        return {k: _float_outputs(v) for k, v in out.items()}
    return [_float_outputs(x) for x in out]


def _val_line(rec: dict) -> str:
    from geomap.metrics.quality import quality_value

    parts = [f"val @ step {rec['step']}:"]
    for key in ("ap_raster", "ap_chamfer"):
        if key in rec:
            parts.append(f"{key} (points) " + " ".join(f"{k}={v:.1f}" for k, v in rec[key].items()))
    if "quality" in rec:
        q = rec["quality"]
        pred, gt = q["pred"], q["gt"]
        parts.append(f"jaggedness {quality_value(pred['jaggedness'], pred['elements'])} "
                     f"(gt {quality_value(gt['jaggedness'], gt['elements'], 'no ground truth')}) "
                     f"spacing_cv {quality_value(pred['spacing_cv'], pred['elements'])} "
                     f"(gt {quality_value(gt['spacing_cv'], gt['elements'], 'no ground truth')})")
    if "input_dependence" in rec:
        parts.append("input dependence " + " ".join(f"{k}={v:.3f}" for k, v in rec["input_dependence"].items()))
    return "  ".join(parts)


# settings that an exact resume may change: where things go and how often they are evaluated
RESUME_FREE = ("name", "out_dir", "eval", "device", "train.val_every", "train.ckpt_every", "data.workers",
               "train.cpu_allocator")


def _flatten(d, prefix=""):
    out = {}
    for k, v in (d.items() if isinstance(d, dict) else ()):
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def with_model_defaults(saved: dict | None) -> dict | None:
    """A checkpoint's model config with the fields added since it was saved at their defaults
    (e.g. ``one2many``, off), so that an older checkpoint of the same model still resumes.
    Fields it has are kept as saved; ``None`` or a config that no longer parses is returned
    unchanged (and the comparison then names what differs).

    Example:
        >>> from geomap.model import ModelConfig
        >>> old = {k: v for k, v in ModelConfig().to_dict().items() if k != "one2many"}
        >>> with_model_defaults(old) == ModelConfig().to_dict()
        True
    """
    if not isinstance(saved, dict) or not saved:
        return saved
    from geomap.model import ModelConfig

    try:
        return {**ModelConfig(**saved).to_dict(), **saved}
    except (TypeError, ValueError):
        return saved


def with_config_defaults(saved: dict) -> dict:
    """A checkpoint's run config with the settings added since it was saved at their defaults
    (e.g. ``train.dense_warmup_steps``, 0), so that an older checkpoint still resumes exactly;
    settings it has are kept as saved.

    Example:
        >>> old = {"train": {"steps": 10}}
        >>> with_config_defaults(old)["train"]["dense_warmup_steps"], with_config_defaults(old)["train"]["steps"]
        (0, 10)
    """
    def fill(d, defaults):
        out = dict(d)
        for k, v in defaults.items():
            if k not in out:
                out[k] = v
            elif isinstance(v, dict) and isinstance(out[k], dict):
                out[k] = fill(out[k], v)
        return out

    return fill(saved, TrainConfig().to_dict()) if isinstance(saved, dict) else saved


def config_differences(saved: dict, current: dict) -> list[str]:
    """``"key: checkpoint A, this run B"`` for each setting of a resumed run that differs.

    Keys under :data:`RESUME_FREE` are ignored.

    Example:
        >>> config_differences({"seed": 0, "out_dir": "a"}, {"seed": 1, "out_dir": "b"})
        ['seed: checkpoint 0, this run 1']
    """
    a, b = _flatten(saved), _flatten(current)
    free = tuple(RESUME_FREE)
    out = []
    for k in sorted(set(a) | set(b)):
        if k in free or k.startswith(tuple(f + "." for f in free)):
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, tuple) or isinstance(vb, tuple):
            va, vb = (list(v) if isinstance(v, tuple) else v for v in (va, vb))
        if va != vb:
            out.append(f"{k}: checkpoint {va!r}, this run {vb!r}")
    return out


def truncate_log(path, step: int) -> None:
    """Keep the records of a ``log.jsonl`` up to ``step`` (atomically); a missing log is fine.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "log.jsonl")
        >>> _ = open(p, "w").write("".join(json.dumps({"kind": "train", "step": s}) + "\\n" for s in (1, 2, 3)))
        >>> truncate_log(p, 2); [json.loads(x)["step"] for x in open(p)]
        [1, 2]
    """
    from geomap._io import write_bytes

    path = Path(path)
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a line cut by a crash
            continue
        if isinstance(rec, dict) and isinstance(rec.get("step"), int) and rec["step"] <= step:
            keep.append(line + "\n")
    write_bytes("".join(keep).encode(), path)


def remove_stale_temporaries(out_dir) -> list[Path]:
    """Remove the temporary files an interrupted atomic write left in ``out_dir``; returns them."""
    from geomap._io import TMP_GLOB

    out = Path(out_dir)
    stale = sorted(set(out.glob(TMP_GLOB)) | set(out.glob("*.pt.tmp"))) if out.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


RUN_FILES = ("last.pt", "log.jsonl", "config.yaml", "curves.png")
"""The files of a run in its ``out_dir`` (what ``--force`` replaces)."""
REPLACED = ".replaced_run"
"""The folder inside ``out_dir`` that holds a run replaced by ``--force`` until the new run's
first checkpoint is written."""


def _earlier(out: Path) -> list[str]:
    return [n for n in ("last.pt", "log.jsonl") if (out / n).exists()]


def recover_replaced_run(out_dir) -> str | None:
    """Finish or undo a ``--force`` replacement that a crash (``kill -9``) interrupted.

    When ``out_dir/.replaced_run`` holds the earlier run and the new run never wrote its first
    checkpoint, the new run's files are removed and the earlier run is moved back; when the new
    run has its checkpoint, the earlier run is removed (as the replacement intended).

    Returns:
        ``"restored"``, ``"removed"`` or ``None`` (nothing to do).

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); os.makedirs(os.path.join(d, REPLACED))
        >>> _ = open(os.path.join(d, REPLACED, "last.pt"), "w")
        >>> recover_replaced_run(d), sorted(os.listdir(d))
        ('restored', ['last.pt'])
    """
    import shutil

    out = Path(out_dir)
    aside = out / REPLACED
    if not aside.is_dir():
        return None
    if (out / "last.pt").exists():
        shutil.rmtree(aside)
        return "removed"
    restore_run(out)
    return "restored"


def check_out_dir(out_dir, *, resume=None, force: bool = False, inputs=(), folders=()) -> Path:
    """Every check on ``out_dir`` before anything is written (nothing is written here).

    Refused: an ``out_dir`` that is a file, lies inside a data folder or is a data file the run
    reads (``inputs``, ``folders``), or holds an earlier run, unless that run is the one
    resumed (``resume`` is its ``last.pt``) or ``force`` (the earlier run is then replaced,
    see :func:`set_aside_run`).

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); _ = open(os.path.join(d, "last.pt"), "w")
        >>> check_out_dir(d)
        Traceback (most recent call last):
        ...
        ValueError: out_dir ...: holds an earlier run (last.pt); ...
    """
    from geomap._io import check_not_input

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"out_dir {out}: exists and is not a folder")
    check_not_input(out, inputs, "out_dir", folders=folders)
    if resume is not None:
        check_not_input(out / "log.jsonl", [resume], "out_dir")
    earlier = _earlier(out)
    own = resume is not None and Path(resume).resolve().parent == out.resolve()
    if earlier and not own and not force:
        if resume is None:
            raise ValueError(f"out_dir {out}: holds an earlier run ({', '.join(earlier)}); continue it with "
                             f"--resume {out / 'last.pt'}, replace it with --force, or choose another --out-dir")
        raise ValueError(f"out_dir {out}: holds another run ({', '.join(earlier)}) than the checkpoint resumed "
                         f"({resume}); resume into the checkpoint's own folder ({Path(resume).parent}) or an empty "
                         f"--out-dir, or replace that run with --force")
    if (out / REPLACED).exists():
        raise ValueError(f"out_dir {out}: {REPLACED} is left from an interrupted --force; run again to restore it")
    return out


def set_aside_run(out_dir) -> Path | None:
    """Move the run files of ``out_dir`` (:data:`RUN_FILES`) into ``out_dir/.replaced_run``.

    They are removed when the new run writes its first checkpoint (:meth:`Trainer.save`), put
    back if it fails before (:func:`restore_run`), and put back by
    :func:`recover_replaced_run` at the next start after a ``kill -9``.

    Returns:
        The folder holding them, or ``None`` when there was nothing to move.

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); _ = open(os.path.join(d, "log.jsonl"), "w")
        >>> set_aside_run(d).name, sorted(os.listdir(d)), restore_run(d), sorted(os.listdir(d))
        ('.replaced_run', ['.replaced_run'], True, ['log.jsonl'])
    """
    out = Path(out_dir)
    present = [n for n in RUN_FILES if (out / n).exists()]
    if not present:
        return None
    aside = out / REPLACED
    aside.mkdir()
    for n in present:
        os.replace(out / n, aside / n)
    return aside


def restore_run(out_dir) -> bool:
    """Put back the run :func:`set_aside_run` moved, removing the new run's files; ``True`` if one was.

    Example:
        >>> import tempfile
        >>> restore_run(tempfile.mkdtemp())
        False
    """
    out = Path(out_dir)
    aside = out / REPLACED
    if not aside.is_dir():
        return False
    for n in RUN_FILES:
        (out / n).unlink(missing_ok=True)
    for p in aside.iterdir():
        os.replace(p, out / p.name)
    aside.rmdir()
    return True


def prepare_out_dir(out_dir, *, resume=None, force: bool = False) -> Path:
    """:func:`check_out_dir`, then (with ``force``, an earlier run and no resume of it) that run
    moved aside (:func:`set_aside_run`) and stale temporaries removed.

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); _ = open(os.path.join(d, "last.pt"), "w")
        >>> prepare_out_dir(d)
        Traceback (most recent call last):
        ...
        ValueError: out_dir ...: holds an earlier run (last.pt); ...
    """
    out = check_out_dir(out_dir, resume=resume, force=force)
    own = resume is not None and Path(resume).resolve().parent == out.resolve()
    if force and not own and _earlier(out):
        set_aside_run(out)
    remove_stale_temporaries(out)
    return out


def data_paths(cfg: TrainConfig) -> tuple[list, list]:
    """``(files, folders)`` the run reads its data from (``None`` where a source reads none):
    nothing the run writes may land on or inside them.

    Example:
        >>> data_paths(TrainConfig.from_dict({"data": {"source": "av2", "av2_log": "logs/a"}}))
        ([None, None], ['logs/a', None])
    """
    d = cfg.data
    files = [d.train_json if d.source == "json" else None, d.val_json if d.val_source == "json" else None]
    folders = [d.av2_log if "av2" in (d.source, d.val_source) else None,
               d.dataroot if {"nuscenes", "av2_sensor"} & {d.source, d.val_source} else None]
    return files, folders


def train(cfg: TrainConfig, *, resume=None, progress: bool = True, force: bool = False,
          allow_changes: bool = False, write_config: bool = False) -> dict:
    """Train a config to the end (resuming from a checkpoint when given).

    Every check runs before the first write: the ``out_dir`` (:func:`check_out_dir`), the data
    (built and checked by :class:`Trainer`) and the resumed checkpoint. With ``force`` an
    earlier run in ``out_dir`` is moved aside and removed only once this run has written its
    first checkpoint; if this run fails before, the earlier run is put back.

    Args:
        cfg: the run config.
        resume: a checkpoint to continue from (exact: same data stream, RNG and schedule).
        progress: show the progress bar.
        force: train into an ``out_dir`` that holds an earlier run (it is replaced).
        allow_changes: resume although seed, recipe, data or schedule differ (not exact).
        write_config: write ``out_dir/config.yaml`` (the resolved config) before training.

    Returns:
        What :meth:`Trainer.fit` returns, plus ``"checkpoint"`` (the last checkpoint path).

    Example:
        >>> # train(load_config("configs/quick_cpu.yaml")) trains for minutes; see docs/training.md.
    """
    import sys

    first_rank = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 touches the files
    recovered = recover_replaced_run(cfg.out_dir) if first_rank else None
    if recovered == "restored":
        print(f"geomap: {cfg.out_dir}: an interrupted --force had set the earlier run aside; it is restored",
              file=sys.stderr)
    files, folders = data_paths(cfg)
    out = check_out_dir(cfg.out_dir, resume=resume, force=force, inputs=files, folders=folders)
    trainer = Trainer(cfg, progress=progress)
    try:
        _ = trainer.val_frames  # built (and checked) now, not at the first validation
        if resume is not None:
            trainer.resume(resume, allow_changes=allow_changes, tidy=False)
        own = resume is not None and Path(resume).resolve().parent == out.resolve()
        main = trainer.dist.is_main
        aside = set_aside_run(out) if main and force and not own and _earlier(out) else None
        try:
            if main and resume is not None:
                truncate_log(trainer.log_path, trainer.step)
            if main:
                remove_stale_temporaries(out)
            if main and write_config:
                import yaml

                from geomap._io import write_bytes

                write_bytes(yaml.safe_dump(cfg.to_dict(), sort_keys=False).encode(), out / "config.yaml")
            if aside is not None:
                trainer.on_first_save = lambda: recover_replaced_run(out)
            result = trainer.fit()
        except BaseException:
            if aside is not None and aside.exists():  # no checkpoint of this run yet: the earlier run comes back
                restore_run(out)
            raise
        result["checkpoint"] = str(trainer.out_dir / "last.pt")
        return result
    finally:
        trainer.close()
