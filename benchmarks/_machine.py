"""Machine description shared by the benchmark scripts (imported as ``_machine``: the scripts run
as ``python benchmarks/<name>.py``, which puts this folder on ``sys.path``)."""
from __future__ import annotations

import platform


def cpu_name() -> str:
    """The CPU's model name from ``/proc/cpuinfo``, else ``platform.processor()`` or the machine type.

    >>> isinstance(cpu_name(), str) and len(cpu_name()) > 0
    True
    """
    cpu = platform.processor() or platform.machine() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return cpu
