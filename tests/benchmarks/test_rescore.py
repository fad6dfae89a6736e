"""benchmarks/rescore.py: a run rescored on more validation frames gives what the trainer's own
validation gives on that many frames, and a checkpoint that is not the record's run is refused."""
from __future__ import annotations

import json

import pytest

from benchmarks.rescore import main, rescore


def _record(ckpt, seed=0):
    rows = [json.loads(line) for line in (ckpt.parent / "log.jsonl").read_text().splitlines() if '"val"' in line]
    last = rows[-1]
    return {"rung": "tiny", "ap_chamfer": last["ap_chamfer"], "ap_raster": last["ap_raster"],
            "jaggedness": last["quality"]["pred"]["jaggedness"],
            "budget": {"steps": 2, "seed": seed, "val_frames": last["frames"], "set": [], "recipe": "maptr"}}


def test_rescored_as_the_trainers_validation_on_as_many_frames(tiny_camera_run, tmp_path):
    from geomap.engine.config import TrainConfig
    from geomap.engine.predict import load_model
    from geomap.engine.train import Trainer

    ckpt, over = tiny_camera_run
    out = rescore(_record(ckpt), ckpt, 5)
    assert out["budget"]["val_frames"] == 5 and out["rescored"]["own_frames"] == 2
    # the reference: a trainer of the same config with 5 validation frames, holding the weights
    net, _ = load_model(ckpt)
    tr = Trainer(TrainConfig.from_dict({}, [o for o in over if not o.startswith("data.val_frames")]
                                       + ["data.val_frames=5", f"out_dir={tmp_path / 'ref'}"]), progress=False)
    tr.net.load_state_dict(net.state_dict())
    v = tr.validate()
    assert v["frames"] == 5
    for metric in ("ap_chamfer", "ap_raster"):
        assert out[metric] == pytest.approx(v[metric], abs=1e-9)
    assert out["jaggedness"] == pytest.approx(v["quality"]["pred"]["jaggedness"], nan_ok=True)

    bad = _record(ckpt)
    bad["ap_chamfer"] = dict(bad["ap_chamfer"], mean=bad["ap_chamfer"]["mean"] + 0.5)
    with pytest.raises(ValueError, match="not the record's run"):
        rescore(bad, ckpt, 5)
    with pytest.raises(ValueError, match="seed 0, the record's is 3"):
        rescore(_record(ckpt, seed=3), ckpt, 5)

    rec = tmp_path / "tiny_seed0.json"
    rec.write_text(json.dumps(_record(ckpt)))
    assert main(["--run", f"{rec}={ckpt}", "--frames", "5", "--out", str(tmp_path / "o")]) == 0
    written = json.loads((tmp_path / "o" / "tiny_seed0_val5.json").read_text())
    assert written["ap_chamfer"] == pytest.approx(out["ap_chamfer"]) and "command" in written["rescored"]
    with pytest.raises(SystemExit):
        main(["--run", f"{rec}", "--out", str(tmp_path / "o")])
