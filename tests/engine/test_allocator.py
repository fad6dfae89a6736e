"""geomap.engine.allocator: glibc keeps freed memory, so repeated large temporaries stop faulting."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from geomap.engine.allocator import glibc_mallopt_available

_PROBE = r"""
import json, resource, sys, torch
from geomap.engine.allocator import retain_freed_memory
applied = retain_freed_memory() if sys.argv[1] == "retain" else None
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):  # warm up: the heap grows to the working size once
    torch.empty(64 * 2 ** 20, dtype=torch.uint8).fill_(1)
windows = []
for _ in range(3):  # the quietest of three windows: an unrelated allocation can move the block once
    f0 = faults()
    for _ in range(10):
        torch.empty(64 * 2 ** 20, dtype=torch.uint8).fill_(1)  # 64 MiB = 16384 pages, freed at once
    windows.append(faults() - f0)
print(json.dumps({"applied": applied, "faults": min(windows)}))
"""


def _probe(mode):
    res = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not glibc_mallopt_available(), reason="needs glibc (Linux)")
def test_retained_memory_is_reused_without_page_faults():
    system = _probe("system")
    retain = _probe("retain")
    assert retain["applied"] is True
    # the default allocator gives the 64 MiB block back each time: every reuse faults its pages in
    assert system["faults"] > 10 * 16384 * 0.9
    # retained: the same block is reused, (almost) no fault
    assert retain["faults"] < 16384


def test_trainer_setting_is_validated():
    from geomap.engine.config import TrainConfig

    assert TrainConfig.from_dict({}, []).train.cpu_allocator == "retain"
    assert TrainConfig.from_dict({}, ["train.cpu_allocator=system"]).train.cpu_allocator == "system"
    with pytest.raises(ValueError, match="train.cpu_allocator"):
        TrainConfig.from_dict({}, ["train.cpu_allocator=jemalloc"])
