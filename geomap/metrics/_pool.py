"""The process pool of the metrics (``workers > 1``).

Workers are started by ``forkserver`` (or ``spawn``), never by a plain ``fork`` of the caller:
a process that forks after torch (or OpenMP) has started its thread pool can deadlock in the
child on its first parallel call (seen: ``torch.searchsorted`` in a forked worker under
pytest). Each worker runs single-threaded so ``workers`` processes use ``workers`` cores.
"""
from __future__ import annotations

import multiprocessing as mp


def _init_worker():
    import torch

    torch.set_num_threads(1)


def worker_pool(workers: int):
    """A ``multiprocessing.Pool`` of ``workers`` fresh, single-threaded processes."""
    methods = mp.get_all_start_methods()
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    return ctx.Pool(workers, initializer=_init_worker)
