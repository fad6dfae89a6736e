"""Checkpoint round trip, atomic writes and RNG restore."""
import random

import numpy as np
import pytest
import torch

from geomap.engine.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state


def _setup(seed=0):
    torch.manual_seed(seed)
    m = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0 / (1 + s))
    return m, opt, sched


def _steps(m, opt, sched, n, seed):
    g = torch.Generator().manual_seed(seed)
    for _ in range(n):
        x = torch.randn(8, 3, generator=g)
        loss = (m(x) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()


def test_round_trip_continues_identically(tmp_path):
    m, opt, sched = _setup()
    _steps(m, opt, sched, 3, seed=1)
    p = save_checkpoint(tmp_path / "sub" / "c.pt", model=m, optimizer=opt, scheduler=sched, step=3,
                        config={"a": 1}, model_config={"b": 2})
    assert p.exists() and not (tmp_path / "sub" / "c.pt.tmp").exists()
    _steps(m, opt, sched, 2, seed=2)
    m2, opt2, sched2 = _setup(seed=5)  # different init: everything must come from the file
    state = load_checkpoint(p, model=m2, optimizer=opt2, scheduler=sched2)
    assert state["step"] == 3 and state["config"] == {"a": 1} and state["model_config"] == {"b": 2}
    _steps(m2, opt2, sched2, 2, seed=2)
    for a, b in zip(m.parameters(), m2.parameters()):
        assert torch.equal(a, b)
    assert sched2.last_epoch == sched.last_epoch == 5


def test_rng_restore():
    s = rng_state()
    a = (random.random(), np.random.rand(), torch.rand(2))
    set_rng_state(s)
    b = (random.random(), np.random.rand(), torch.rand(2))
    assert a[0] == b[0] and a[1] == b[1] and torch.equal(a[2], b[2])


def test_exception(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint: no such file"):
        load_checkpoint(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read"):
        load_checkpoint(bad)
    torch.save({"x": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a geomap checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    m, opt, _ = _setup()
    save_checkpoint(tmp_path / "m.pt", model=m)
    with pytest.raises(ValueError, match="has no optimizer state"):
        load_checkpoint(tmp_path / "m.pt", optimizer=opt)
    with pytest.raises(ValueError, match="step: expected an integer >= 0"):
        save_checkpoint(tmp_path / "x.pt", model=m, step=-1)
