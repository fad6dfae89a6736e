import pytest
import torch

from geomap._checks import check_lengths, check_points, check_positive, check_same_device, check_size


@pytest.mark.parametrize("x, exc, msg", [
    ([[0.0, 1.0]], TypeError, "expected a torch.Tensor"),
    (torch.zeros(3, 2, dtype=torch.long), TypeError, "dtype torch.int64"),
    (torch.zeros(3, 2, dtype=torch.complex64), TypeError, "complex64"),
    (torch.zeros(3), ValueError, r"got shape \(3,\)"),
    (torch.zeros(4, 3), ValueError, r"expected shape \(\.\.\., P, 2\), got shape \(4, 3\)"),
    (torch.tensor([[0.0, float("nan")]]), ValueError, "non-finite value at index \\[0, 1\\]"),
    (torch.tensor([[0.0, float("inf")]]), ValueError, "finite"),
])
def test_check_points_errors(x, exc, msg):
    with pytest.raises(exc, match=msg):
        check_points(x)


def test_check_points_ok_and_empty():
    assert check_points(torch.zeros(0, 5, 2)).shape == (0, 5, 2)
    with pytest.raises(ValueError, match="at least 2"):
        check_points(torch.zeros(3, 1, 2), min_points=2)


def test_check_size():
    assert check_size(torch.Size([4, 5])) == (4, 5)
    for bad in [(4,), (0, 3), (2.0, 3), "ab", (True, 2)]:
        with pytest.raises((ValueError, TypeError), match="size"):
            check_size(bad)


def test_check_positive():
    assert check_positive(3, "tau") == 3.0
    for bad in [0, -1.0, float("nan"), float("inf")]:
        with pytest.raises(ValueError, match="tau"):
            check_positive(bad, "tau")
    with pytest.raises(TypeError, match="tau"):
        check_positive("2", "tau")


def test_check_lengths():
    cpu = torch.device("cpu")
    assert check_lengths(None, (2,), 3, cpu) is None
    with pytest.raises(ValueError, match=r"expected shape \(2,\).*got shape \(3,\)"):
        check_lengths(torch.tensor([1, 2, 3]), (2,), 3, cpu)
    with pytest.raises(ValueError, match=r"values in \[0, 3\], got values in \[1, 4\]"):
        check_lengths(torch.tensor([1, 4]), (2,), 3, cpu)
    with pytest.raises(TypeError, match="integer"):
        check_lengths(torch.tensor([1.0, 2.0]), (2,), 3, cpu)


def test_check_same_device():
    assert check_same_device(a=torch.zeros(1), b=None) == torch.device("cpu")
