"""The process pool of the metrics (``workers > 1``).

Workers are started by ``forkserver`` (or ``spawn``), never by a plain ``fork`` of the caller:
a process that forks after torch (or OpenMP) has started its thread pool can deadlock in the
child on its first parallel call (seen: ``torch.searchsorted`` in a forked worker under
pytest). Each worker runs single-threaded so ``workers`` processes use ``workers`` cores.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import sys


def _init_worker():
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"  # for thread pools started later in this process
    torch = sys.modules.get("torch")  # the metrics need no torch: set it only where it is loaded
    if torch is not None:
        torch.set_num_threads(1)


def worker_pool(workers: int, preload: tuple[str, ...] = ()):
    """A ``multiprocessing.Pool`` of ``workers`` fresh, single-threaded processes.

    ``preload`` names modules the fork server imports once, before it forks the workers
    (so each worker starts with them loaded)."""
    methods = mp.get_all_start_methods()
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    if preload and "forkserver" in methods:
        ctx.set_forkserver_preload(list(preload))
    return ctx.Pool(workers, initializer=_init_worker)
