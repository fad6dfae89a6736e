"""benchmarks/lift_readout.py: the hand-made features of a lifted image and the table."""
from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def lift_readout():
    from tests.benchmarks.test_bev_readout import load_script

    return load_script("lift_readout")


def test_features_are_the_area_means_and_their_neighbours(lift_readout):
    torch.manual_seed(0)
    img = torch.rand(2, 3, 8, 4, dtype=torch.float64)
    f = lift_readout.lift_features(img, (4, 2))
    assert f.shape == (2, 9 * 3 + 36 * 3, 4, 2)
    coarse = img.reshape(2, 3, 4, 2, 2, 2).mean(dim=(3, 5))  # 2 x 2 block means: the grid's cells
    # unfold order: channel-major, then the 3 x 3 offsets; offset (0, 0) is index 4 of each channel
    for c in range(3):
        torch.testing.assert_close(f[:, 9 * c + 4], coarse[:, c])
    torch.testing.assert_close(f[:, 9 * 0 + 5, :, 0], coarse[:, 0, :, 1])  # right neighbour
    assert float(f[:, 9 * 0 + 5, :, 1].abs().max()) == 0.0  # zero padded past the edge
    # the fine part at twice the grid: the image itself here (8 x 4), folded 2 x 2 per cell
    torch.testing.assert_close(f[:, 27 + 4], img[:, 0, 0::2, 0::2])


def test_table_row(lift_readout):
    r = {"readout_ap": {"mean": 30.0, "divider": 40.0, "ped_crossing": 10.0, "boundary": 40.0},
         "prior_ap": {"mean": 15.0, "divider": 20.0, "ped_crossing": 5.0, "boundary": 20.0}}
    lines = lift_readout.table({"flat": r, "raster": r})
    assert lines[2] == "| lift_flat | 30.0 | 15.0 | +15.0 | 40.0 (20.0) | 10.0 (5.0) | 40.0 (20.0) |"
    assert lines[3].startswith("| raster |")


@pytest.mark.slow
def test_quick_run(lift_readout, tmp_path):
    assert lift_readout.main(["--quick", "--worlds", "flat", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "lift_readout_quick.md").is_file()


def test_ground_error_against_hand_values():
    from tests.benchmarks.test_bev_readout import load_script

    ge = load_script("ground_error")
    truth = torch.tensor([[[0.0, 0.0, 2.0, 2.0]] * 4])  # (1, 4, 4): left half 0 m, right half 2 m
    err, flat = ge.ground_mae(torch.tensor([[[0.0, 1.0]] * 2]), truth)  # resampled to (2, 2): 0 | 2
    assert (err, flat) == (0.5, 1.0)


@pytest.mark.slow
def test_the_measured_ground_error_is_below_the_flat_guess():
    from tests.benchmarks.test_bev_readout import load_script

    err, flat = load_script("ground_error").measured_error(0, 2)  # two validation frames of the rich world
    assert 0 < err < flat / 2, (err, flat)
