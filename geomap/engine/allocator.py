"""CPU training: let the C library keep freed memory for reuse instead of returning it.

PyTorch's CPU tensors come from the C library's ``malloc``. glibc serves large blocks with
``mmap`` and gives them back on ``free`` (and trims the top of its heap), so a training step
that allocates and frees hundreds of MB of temporaries touches fresh pages every step, and the
kernel zero-fills each one: on CPU training that kernel time can be a large share of a step
(the measured figures are in ``docs/training.md``, "CPU memory allocator").
:func:`retain_freed_memory` sets ``M_MMAP_MAX = 0`` (no ``mmap`` blocks: large blocks come from
the heap too) and ``M_TRIM_THRESHOLD`` to its maximum (freed memory stays in the process),
through ``mallopt``: after the first steps a step allocates without page faults.
The process keeps its peak memory (as PyTorch's CUDA caching allocator does on a GPU).

It changes the whole process, so only :class:`~geomap.engine.train.Trainer` calls it (CPU
training, ``train.cpu_allocator: retain``, the default); importing geomap changes nothing.
Other C libraries (macOS, musl) are left alone. Preloading jemalloc or tcmalloc, as PyTorch's
CPU performance guide suggests, is an alternative (then set ``train.cpu_allocator: system``).

>>> isinstance(glibc_mallopt_available(), bool)
True
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["retain_freed_memory", "glibc_mallopt_available"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_INT_MAX = 2 ** 31 - 1


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
        libc.gnu_get_libc_version.restype = ctypes.c_char_p  # glibc only
        libc.gnu_get_libc_version()
    except (OSError, AttributeError):
        return None
    return libc


def glibc_mallopt_available() -> bool:
    """Whether this process runs on glibc with ``mallopt`` (Linux with the GNU C library).

    Example:
        >>> glibc_mallopt_available() in (True, False)
        True
    """
    return _libc() is not None


def retain_freed_memory() -> bool:
    """Set glibc's allocator to keep freed memory for reuse (process-wide; see the module doc).

    Returns:
        ``True`` when applied, ``False`` when the C library is not glibc (nothing changed).

    Example:
        >>> import subprocess, sys
        >>> code = "from geomap.engine.allocator import retain_freed_memory as r; print(r() in (True, False))"
        >>> subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip()
        'True'
    """
    libc = _libc()
    if libc is None:
        return False
    ok = libc.mallopt(_M_MMAP_MAX, 0) == 1
    ok = libc.mallopt(_M_TRIM_THRESHOLD, _INT_MAX) == 1 and ok
    return ok
