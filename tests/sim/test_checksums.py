"""The simulator's outputs bit for bit: the same seeds give the same images, depth, masks,
textures, LiDAR meshes and sweeps and model inputs as the checksums stored before the
simulator became its own package (``_make_checksums.py`` wrote them on that code).

The last bits of float32 results depend on the CPU's vector unit (numpy's and torch's AVX2 and
AVX-512 kernels differ), so each platform has its own stored file: ``checksums.json`` was made on
the machine of the move; ``checksums_x86_64-AVX2.json`` by the pre-move code (4d58e06) on an
AVX2-only machine (2026-12-24), where the moved code gives the same bytes for 412 of its 413
arrays, the 413th being the deliberate fusion change tested below, and 47 of the 413 differ from
the reference file; the 9 ``ground_xy`` arrays, which the pre-move code did not return, come from
the moved code, as on the reference machine (:func:`_make_checksums.stored_path` picks the file).
``checksums_x86_64-AVX512-AuthenticAMD-f26-m2.json`` the same way on an AMD EPYC of family 26
(2026-12-25), which torch also calls ``AVX512`` but whose bytes differ from the reference file in 40
of the 422 arrays: there too the pre-move code and the moved code agree on 412 of 413."""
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


def test_cpu_id_reads_vendor_family_and_model():
    info = ("processor\t: 0\nvendor_id\t: GenuineIntel\ncpu family\t: 6\nmodel\t\t: 85\n"
            "model name\t: Intel(R) Xeon(R)\n\nprocessor\t: 1\nvendor_id\t: OtherVendor\n")
    assert mc.cpu_id(info) == "GenuineIntel-f6-m85"  # the first CPU's, "model name" not taken for "model"
    assert mc.cpu_id("processor\t: 0\nvendor_id\t: ARM\n") is None  # no family / model: no key


def test_stored_path_takes_the_most_specific_file_then_the_reference(tmp_path, monkeypatch):
    monkeypatch.setattr(mc, "OUT", tmp_path / "checksums.json")
    monkeypatch.setattr(mc, "platform_keys", lambda: ["x86_64-AVX512-V-f1-m2", "x86_64-AVX512"])
    assert mc.stored_path() == tmp_path / "checksums.json"  # nothing stored for this platform
    (tmp_path / "checksums_x86_64-AVX512.json").write_text("{}")
    assert mc.stored_path() == tmp_path / "checksums_x86_64-AVX512.json"
    (tmp_path / "checksums_x86_64-AVX512-V-f1-m2.json").write_text("{}")
    assert mc.stored_path() == tmp_path / "checksums_x86_64-AVX512-V-f1-m2.json"
