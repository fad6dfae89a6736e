"""Multi-GPU training through ``torchrun``: process group, DDP wrapping, rank helpers.

``torchrun --nproc_per_node 8 -m geomap train --config configs/maptr_tiny_gpu.yaml`` sets
``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``; :func:`init_distributed` then joins the process
group (NCCL on CUDA, gloo on CPU), pins the local GPU, and the trainer wraps the network in
``DistributedDataParallel``. Each rank reads its own shard of one global shuffle (see
:mod:`geomap.engine.stream`, the same split as ``DistributedSampler``); rank 0 validates,
logs and writes checkpoints. Without ``WORLD_SIZE`` (or with 1) nothing of this is used.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["DistInfo", "init_distributed", "wrap_model", "barrier", "cleanup", "all_reduce_mean"]


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands: ``rank``, ``world`` size, ``local_rank`` and ``device``."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        """Rank 0 (logs, validates, writes checkpoints)."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        """A process group is in use (``world > 1`` or an explicitly initialised group)."""
        return dist.is_available() and dist.is_initialized()


def init_distributed(device: torch.device, *, backend: str | None = None, force: bool = False) -> DistInfo:
    """Join the ``torchrun`` process group when ``WORLD_SIZE > 1`` (or ``force``).

    Args:
        device: the device the config asked for; on CUDA the local GPU ``LOCAL_RANK`` is used.
        backend: ``"nccl"`` / ``"gloo"``; default NCCL for CUDA, gloo otherwise.
        force: initialise a group even for one process (tests: a 1-process gloo group needs
            ``MASTER_ADDR``/``MASTER_PORT`` in the environment).

    Returns:
        A :class:`DistInfo`.

    Example:
        >>> init_distributed(torch.device("cpu")).world  # no torchrun: single process
        1
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 and not force:
        return DistInfo(device=device)
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device.type == "cuda":
        torch.cuda.set_device(local_rank)
        device = torch.device("cuda", local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend or ("nccl" if device.type == "cuda" else "gloo"),
                                rank=rank, world_size=world)
    return DistInfo(rank=rank, world=world, local_rank=local_rank, device=device)


def wrap_model(model: torch.nn.Module, info: DistInfo) -> torch.nn.Module:
    """``DistributedDataParallel`` around ``model`` when a process group is active, else ``model``.

    ``find_unused_parameters`` is on (parts of a network may be idle for some inputs).

    Args:
        model: the network (already on ``info.device``).
        info: the :class:`DistInfo` of this process.

    Returns:
        The wrapped (or the same) module.

    Example:
        >>> m = torch.nn.Linear(2, 2)
        >>> wrap_model(m, DistInfo()) is m  # no process group: unchanged
        True
    """
    if not info.enabled:
        return model
    ids = [info.device.index] if info.device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=True)


def barrier(info: DistInfo) -> None:
    """Wait until every rank has reached this call (no-op in a single process).

    The trainer calls it after the steps at which rank 0 validates or writes a checkpoint, so
    that the other ranks do not run ahead of it.

    Args:
        info: the :class:`DistInfo` of this process.

    Example:
        >>> barrier(DistInfo())  # one process: returns at once
    """
    if info.enabled:
        dist.barrier()


def all_reduce_mean(value: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``value`` over ranks (for logging, loss normalizers); the value itself alone.

    Args:
        value: a tensor (any shape) on this rank's device.
        info: the :class:`DistInfo` of this process.

    Returns:
        A tensor of the same shape.

    Example:
        >>> all_reduce_mean(torch.tensor([3.0]), DistInfo()).tolist()
        [3.0]
    """
    if not info.enabled:
        return value
    v = value.detach().clone()
    dist.all_reduce(v, op=dist.ReduceOp.SUM)
    return v / info.world


def cleanup(info: DistInfo) -> None:
    """Leave the process group, if any (the trainer's ``close``).

    Afterwards ``info.enabled`` is ``False``: the helpers of this module act as in a single
    process again.

    Args:
        info: the :class:`DistInfo` of this process.

    Example:
        >>> info = DistInfo()
        >>> cleanup(info)
        >>> info.enabled
        False
    """
    if info.enabled:
        dist.destroy_process_group()
