"""Shared fixtures: every test taking ``device`` runs on the CPU and, where one is present, on
CUDA; ``dtype`` runs it in float32 and float64 (as kornia's test suite does)."""
import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
DTYPES = {"float32": torch.float32, "float64": torch.float64}


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    """A torch device: ``cpu``, and ``cuda`` when available."""
    return torch.device(request.param)


@pytest.fixture(params=list(DTYPES))
def dtype(request) -> torch.dtype:
    """A floating dtype: float32 and float64."""
    return DTYPES[request.param]


@pytest.fixture
def count_placements(monkeypatch):
    """``count_placements(*names)`` wraps those functions of ``geomap.sim.scene`` (placement,
    painting) so that each call is counted; returns the ``{name: calls}`` dict it fills."""
    import geomap.sim.scene as scene_mod

    def install(*names) -> dict:
        calls = {}

        def counting(fn):
            def wrapper(*a, **k):
                calls[fn.__name__] = calls.get(fn.__name__, 0) + 1
                return fn(*a, **k)
            return wrapper

        for name in names:
            monkeypatch.setattr(scene_mod, name, counting(getattr(scene_mod, name)))
        return calls

    return install
