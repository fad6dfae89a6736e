"""MapTR post-processing against a brute-force reference; prediction files."""
import json

import numpy as np
import pytest
import torch

from geomap.data.elements import MapElement, MapFrame
from geomap.engine.predict import postprocess, write_predictions
from geomap.render import Canvas


def _reference(logits, points, canvas, max_det):
    """Every (query, class) pair scored, sorted by score (stable), top max_det, metres by hand."""
    out = []
    for b in range(logits.shape[0]):
        pairs = []
        for q in range(logits.shape[1]):
            for c in range(logits.shape[2]):
                pairs.append((1.0 / (1.0 + np.exp(-float(logits[b, q, c]))), q, c))
        pairs.sort(key=lambda t: -t[0])
        rows = []
        for s, q, c in pairs[:max_det]:
            p = points[b, q].double().numpy()
            x = canvas.x_range[0] + p[:, 0] * (canvas.x_range[1] - canvas.x_range[0])
            y = canvas.y_range[0] + p[:, 1] * (canvas.y_range[1] - canvas.y_range[0])
            rows.append((c, np.stack([x, y], 1), s))
        out.append(rows)
    return out


@pytest.mark.parametrize("max_det", [1, 7, 50, 1000])
def test_matches_reference(max_det):
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 12, 3, generator=g, dtype=torch.float64) * 3
    points = torch.rand(2, 12, 5, 2, generator=g, dtype=torch.float64)
    canvas = Canvas(x_range=(-10, 20), y_range=(-30, 30))
    got = postprocess(logits, points, canvas, max_det=max_det)
    ref = _reference(logits, points, canvas, max_det)
    for g_rows, r_rows in zip(got, ref):
        assert len(g_rows) == len(r_rows) == min(max_det, 36)
        for e, (c, p, s) in zip(g_rows, r_rows):
            assert e.class_id == c and e.score == pytest.approx(s, abs=1e-6)
            np.testing.assert_allclose(e.points, p, atol=1e-5)


def test_score_threshold():
    logits = torch.tensor([[[3.0, -3.0]]])
    kept = postprocess(logits, torch.full((1, 1, 2, 2), 0.5), Canvas(), max_det=2, score_threshold=0.5)[0]
    assert [e.class_id for e in kept] == [0]


@pytest.mark.parametrize("args, msg", [
    ((torch.zeros(2, 3), torch.zeros(2, 3, 4, 2)), r"logits: expected a tensor of shape \(B, Q, C\), got \(2, 3\)"),
    ((torch.zeros(1, 3, 2), torch.zeros(1, 4, 5, 2)), r"points: expected shape \(B, Q, N, 2\) with \(B, Q\) = \(1, 3\)"),
])
def test_exception(args, msg):
    with pytest.raises(ValueError, match=msg):
        postprocess(*args, Canvas())
    with pytest.raises(ValueError, match="max_det: expected an integer >= 1"):
        postprocess(torch.zeros(1, 2, 3), torch.zeros(1, 2, 4, 2), Canvas(), max_det=0)


def test_write_toolkit_layout(tmp_path):
    f = MapFrame(gt=[MapElement(1, [[0, 0], [1, 0], [1, 1], [0, 0]])],
                 dt=[MapElement(2, [[0, 0], [2, 2]], 0.25)], sample_token="tok")
    p = write_predictions([f], tmp_path / "p.json")
    data = json.loads(p.read_text())
    assert data == [{"gt": [{"class": 1, "pts": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]]}],
                     "dt": [{"class": 2, "pts": [[0.0, 0.0], [2.0, 2.0]], "score": 0.25}], "sample_token": "tok"}]
    assert MapFrame.from_toolkit(data[0]).dt[0].score == 0.25


def test_prebuilt_inputs_give_the_predictions_of_the_builder(tiny_cfg):
    """``predict_frames(..., inputs=...)`` on the inputs the builder would build gives the same
    detections (the ones a run trained on, read back, are scored as they were seen)."""
    from geomap.engine.inputs import sample_seed
    from geomap.engine.predict import predict_frames
    from geomap.engine.train import Trainer

    tr = Trainer(tiny_cfg(), progress=False)
    frames = tr.train_frames[:3]
    builder = tr.builder.without_augmentation()
    fresh = predict_frames(tr.net, frames, builder, tr.canvas, batch_size=2, seed=5)
    inputs = [builder.sample(f, sample_seed(5, i)) for i, f in enumerate(frames)]
    given = predict_frames(tr.net, frames, builder, tr.canvas, batch_size=2, seed=123, inputs=inputs)
    for a, b in zip(fresh, given):
        assert [e.class_id for e in a.dt] == [e.class_id for e in b.dt] and len(a.dt) > 0
        for ea, eb in zip(a.dt, b.dt):
            assert ea.score == eb.score
            np.testing.assert_array_equal(ea.points, eb.points)
    other = predict_frames(tr.net, frames, builder, tr.canvas, batch_size=2, seed=123)
    assert any(ea.score != eb.score for a, b in zip(fresh, other) for ea, eb in zip(a.dt, b.dt))
    with pytest.raises(ValueError, match=r"inputs: expected one input per frame \(3\), got 2"):
        predict_frames(tr.net, frames, builder, tr.canvas, inputs=inputs[:2])
