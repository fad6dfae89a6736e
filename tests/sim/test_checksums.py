"""The simulator's outputs bit for bit: the same seeds give the same images, depth, masks,
textures, LiDAR meshes and sweeps and model inputs as the checksums stored before the
simulator became its own package (``_make_checksums.py`` wrote them on that code)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import _make_checksums as mc  # noqa: E402

STORED = json.loads(mc.OUT.read_text())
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
