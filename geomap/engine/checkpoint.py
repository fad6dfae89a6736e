"""Checkpoints: model, optimizer, scheduler, AMP scaler, RNG states and step, written atomically.

A checkpoint is a ``torch.save`` file ``{"format": "geomap-checkpoint-2", "sha256": hex,
"payload": bytes}`` whose payload is the ``torch.save`` bytes of the training state; loading
checks the digest, so a file with flipped bytes is refused (naming the file) instead of
restoring silently wrong weights or optimizer moments. It is written with
:func:`geomap._io.atomic_path` (temporary file + ``os.replace``): a crash never leaves a
half-written file behind. The state also stores the run's config (``config``) and the model
config (``model_config``) so that ``geomap predict --checkpoint C`` rebuilds the network
without the YAML file. Files of the earlier format ``geomap-checkpoint-1`` (no digest) still load.
"""
from __future__ import annotations

import hashlib
import io
import random
from pathlib import Path

import numpy as np
import torch

from geomap._io import atomic_path

FORMAT = "geomap-checkpoint-2"
__all__ = ["save_checkpoint", "load_checkpoint", "read_checkpoint", "rng_state", "set_rng_state"]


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
        "format": FORMAT,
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
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, "sha256": hashlib.sha256(payload).hexdigest(), "payload": payload}, tmp)
    return path


def read_checkpoint(path, map_location="cpu") -> dict:
    """The verified training state of a checkpoint file (nothing restored).

    Args:
        path: a file written by :func:`save_checkpoint`.
        map_location: passed to ``torch.load``.

    Returns:
        The state dict (``step``, ``model``, ``config``, ...).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a geomap checkpoint, unreadable, or its digest does not match (corrupted).

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "c.pt")
        >>> _ = save_checkpoint(p, model=torch.nn.Linear(2, 1), step=5)
        >>> data = bytearray(open(p, "rb").read()); data[len(data) // 2] ^= 0xFF; _ = open(p, "wb").write(data)
        >>> read_checkpoint(p)
        Traceback (most recent call last):
        ...
        ValueError: checkpoint '...c.pt': ...
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: no such file {str(path)!r}")
    name = str(path)
    try:
        outer = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # corrupt or foreign file
        msg = " ".join(str(e).split())[:200]
        raise ValueError(f"checkpoint {name!r}: cannot be read ({type(e).__name__}: {msg})") from None
    if isinstance(outer, dict) and outer.get("format") == FORMAT:
        payload = outer.get("payload")
        if not isinstance(payload, bytes) or hashlib.sha256(payload).hexdigest() != outer.get("sha256"):
            raise ValueError(f"checkpoint {name!r}: corrupted (its content does not match the stored sha256 digest)")
        try:
            outer = torch.load(io.BytesIO(payload), map_location=map_location, weights_only=False)
        except Exception as e:  # written by a foreign tool with a matching digest
            raise ValueError(f"checkpoint {name!r}: cannot be read ({type(e).__name__})") from None
    if not isinstance(outer, dict) or outer.get("format") not in (FORMAT, "geomap-checkpoint-1"):
        raise ValueError(f"checkpoint {name!r}: not a geomap checkpoint (missing format tag)")
    return outer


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
    state = read_checkpoint(path, map_location)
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
