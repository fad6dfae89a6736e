"""Checkpoints: model, optimizer, scheduler, AMP scaler, RNG states and step, written atomically.

A checkpoint is one ``torch.save`` dict written to ``<path>.tmp`` and moved over ``path`` with
``os.replace`` (atomic on POSIX): a crash never leaves a half-written file behind. It also
stores the run's config (``config``) and the model config (``model_config``) so that
``geomap predict --checkpoint C`` rebuilds the network without the YAML file.
"""
from __future__ import annotations

import os
import random
from pathlib import Path

import numpy as np
import torch

__all__ = ["save_checkpoint", "load_checkpoint", "rng_state", "set_rng_state"]


def rng_state() -> dict:
    """The RNG states of Python, NumPy, torch (CPU) and every CUDA device.

    Example:
        >>> s = rng_state(); a = torch.rand(1); set_rng_state(s); bool(torch.rand(1) == a)
        True
    """
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned.

    Args:
        state: the dict of :func:`rng_state`.

    Returns:
        None.

    Example:
        >>> s = rng_state(); a = random.random(); set_rng_state(s); random.random() == a
        True
    """
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path, *, model, optimizer=None, scheduler=None, scaler=None, step: int = 0,
                    config: dict | None = None, model_config: dict | None = None, extra: dict | None = None) -> Path:
    """Save a training state atomically.

    Args:
        path: destination file (parents are created).
        model: the network (a ``DistributedDataParallel`` wrapper is unwrapped).
        optimizer, scheduler, scaler: their ``state_dict()`` is saved when given.
        step: the number of optimisation steps done.
        config: the run config as a plain dict (``TrainConfig.to_dict()``).
        model_config: ``ModelConfig.to_dict()``.
        extra: any other picklable data (e.g. the best metric so far).

    Returns:
        The path written.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "c.pt")
        >>> m = torch.nn.Linear(2, 1)
        >>> _ = save_checkpoint(p, model=m, step=3)
        >>> load_checkpoint(p, model=torch.nn.Linear(2, 1))["step"]
        3
    """
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"step: expected an integer >= 0, got {step!r}")
    net = getattr(model, "module", model)
    state = {
        "format": "geomap-checkpoint-1",
        "step": step,
        "model": net.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "scaler": scaler.state_dict() if scaler is not None else None,
        "rng": rng_state(),
        "config": config,
        "model_config": model_config,
        "extra": extra or {},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path, *, model=None, optimizer=None, scheduler=None, scaler=None, restore_rng: bool = False,
                    map_location="cpu") -> dict:
    """Load a checkpoint and restore the given objects from it.

    Args:
        path: a file written by :func:`save_checkpoint`.
        model, optimizer, scheduler, scaler: restored in place when given.
        restore_rng: also restore the Python/NumPy/torch RNG states (exact resume).
        map_location: passed to ``torch.load``.

    Returns:
        The checkpoint dict (``step``, ``config``, ``model_config``, ``extra``, ...).

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "c.pt")
        >>> m = torch.nn.Linear(2, 1); _ = save_checkpoint(p, model=m, step=1)
        >>> m2 = torch.nn.Linear(2, 1); _ = load_checkpoint(p, model=m2)
        >>> bool(torch.equal(m.weight, m2.weight))
        True
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: no such file {str(path)!r}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # corrupt or foreign file
        raise ValueError(f"checkpoint {str(path)!r}: cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != "geomap-checkpoint-1":
        raise ValueError(f"checkpoint {str(path)!r}: not a geomap checkpoint (missing format tag)")
    if model is not None:
        getattr(model, "module", model).load_state_dict(state["model"])
    for obj, key in ((optimizer, "optimizer"), (scheduler, "scheduler"), (scaler, "scaler")):
        if obj is not None:
            if state.get(key) is None:
                raise ValueError(f"checkpoint {str(path)!r}: has no {key} state to restore")
            obj.load_state_dict(state[key])
    if restore_rng:
        set_rng_state(state["rng"])
    return state
