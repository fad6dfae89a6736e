"""The simulator's outputs bit for bit: the same seeds give the same images, depth, masks,
textures, LiDAR meshes and sweeps and model inputs as the checksums stored before the
simulator became its own package (``_make_checksums.py`` wrote them on that code).

The last bits of float32 results depend on the CPU's vector unit (numpy's and torch's AVX2 and
AVX-512 kernels differ), so each platform has its own stored file: ``checksums.json`` was made on
the machine of the move; ``checksums_x86_64-AVX2.json`` by the pre-move code (4d58e06) on an
AVX2-only machine (2026-12-24), where the moved code gives the same bytes for 412 of its 413
arrays, the 413th being the deliberate fusion change tested below, and 47 of the 413 differ from
the reference file; the 9 ``ground_xy`` arrays, which the pre-move code did not return, come from
the moved code, as on the reference machine (:func:`_make_checksums.stored_path` picks the file)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import _make_checksums as mc  # noqa: E402

STORED = json.loads(mc.stored_path().read_text())
FUSION_PLAIN = "input/fusion/syn7/s18/r0.0/plain/[]"
FUSION_POLES = "input/fusion/syn7/s18/r0.0/poles20/[]"


@pytest.fixture(scope="module")
def computed():
    return mc.compute()


def test_the_cases_are_the_stored_cases(computed):
    assert sorted(computed) == sorted(STORED)


@pytest.mark.parametrize("case", sorted(k for k in STORED if k != FUSION_PLAIN))
def test_bit_for_bit(computed, case):
    assert computed[case] == STORED[case]


def test_fusion_is_one_world(computed):
    """Fusion without an appearance: the stored sweep (the LiDAR's default poles, every 20 m), and
    now the cameras see those poles too: the images the stored code gave for ``poles=20``."""
    new, old, poles = computed[FUSION_PLAIN], STORED[FUSION_PLAIN], STORED[FUSION_POLES]
    assert new["input.points"] == old["input.points"] == poles["input.points"]
    assert new == poles
    assert new["input.images"] != old["input.images"]  # before: the cameras missed the LiDAR's poles
