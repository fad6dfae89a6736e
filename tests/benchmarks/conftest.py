"""Fixtures shared by the benchmark scripts' tests."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_camera_run(tmp_path_factory):
    """A 2-step tiny camera run (32 x 56 views, 4 training and 2 validation frames): ``(checkpoint
    path, the overrides of its config)``; its ``log.jsonl`` ends with the validation of the checkpoint."""
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    from tests.engine.conftest import tiny_overrides

    root = tmp_path_factory.mktemp("camrun")
    over = tiny_overrides(root, name="cam", steps=2) + ["data.input=camera", "data.image_size=[32, 56]"]
    tr = Trainer(TrainConfig.from_dict({}, over), progress=False)
    tr.fit(curves=False)
    ckpt = root / "cam" / "last.pt"
    tr.save(ckpt)
    return ckpt, over
