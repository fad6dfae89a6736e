import json

import numpy as np
import pytest

from geomap.data import MapElement, MapFrame


def test_toolkit_round_trip():
    f = MapFrame(gt=[MapElement(1, [[0, 0], [1, 0], [1, 1], [0, 0]])],
                 dt=[MapElement(0, [[2, 3], [4, 5.5]], score=0.75)],
                 sample_token="log_1", ego_pose=np.eye(4))
    d = json.loads(json.dumps(f.to_toolkit()))
    g = MapFrame.from_toolkit(d)
    assert g.sample_token == "log_1" and g.dt[0].score == 0.75
    np.testing.assert_array_equal(g.gt[0].points, f.gt[0].points)
    np.testing.assert_array_equal(g.ego_pose, np.eye(4))
    assert d["dt"][0] == {"class": 0, "pts": [[2.0, 3.0], [4.0, 5.5]], "score": 0.75}


@pytest.mark.parametrize("frame, exc, msg", [
    ({"gt": [{"pts": [[0, 0]]}]}, ValueError, r"frame 3, gt\[0\]: missing field 'class'"),
    ({"gt": [], "dt": [{"class": 0, "pts": [[0, 0]]}]}, ValueError, r"dt\[0\]: missing field 'score'"),
    ({"gt": [{"class": 0, "pts": [[0, float("nan")]]}]}, ValueError, "finite"),
    ({"gt": [{"class": "a", "pts": [[0, 0]]}]}, TypeError, r"gt\[0\]: field 'class'"),
    ({"gt": [{"class": 0, "pts": [["0", "1"]]}]}, TypeError, r"gt\[0\]: field 'pts': expected real numbers, got strings"),
    ({"gt": [{"class": 0, "pts": [[0, 1], [2]]}]}, ValueError, r"gt\[0\]: field 'pts': .*ragged"),
    ({"gt": [{"class": 0, "pts": [[0, None]]}]}, TypeError, r"field 'pts': expected real numbers, got values of"),
    ({"gt": [{"class": 0, "pts": [[True, False]]}]}, TypeError, r"field 'pts': .*booleans"),
    ({"gt": [], "dt": [{"class": 0, "pts": [[0, 0]], "score": "0.9"}]}, TypeError, r"dt\[0\]: field 'score'"),
    ({"gt": [], "dt": [{"class": 0, "pts": [[0, 0]], "score": "high"}]}, TypeError, r"dt\[0\]: field 'score'"),
    ({"gt": [], "dt": [{"class": 0, "pts": [[0, 0]], "score": True}]}, TypeError, r"dt\[0\]: field 'score'"),
    ({"gt": [], "sample_token": 7}, TypeError, r"frame 3 \(7\), field sample_token"),
    ({"gt": [], "ego_pose": [[1, 0], [0, 1]]}, ValueError, r"field ego_pose: expected a finite 4 x 4"),
    ({"gt": [], "meta": [1]}, TypeError, r"field meta: expected a dict"),
    ({"gt": [{"class": 0, "pts": [[0, 0, 1]]}]}, ValueError, r"shape \(P, 2\)"),
    ({"gt": {}}, TypeError, "'gt' must be a list"),
    ([], TypeError, "frame 3"),
])
def test_exception_names_frame_and_field(frame, exc, msg):
    with pytest.raises(exc, match=msg):
        MapFrame.from_toolkit(frame, index=3)


def test_token_in_error():
    with pytest.raises(ValueError, match=r"frame 0 \(tok\), gt\[0\]"):
        MapFrame.from_toolkit({"sample_token": "tok", "gt": [{"class": 0}]}, index=0)


def test_empty_points_allowed():
    assert MapElement(0, []).points.shape == (0, 2)


def test_public_constructors_check_types():
    import torch

    with pytest.raises(TypeError, match="complex"):
        MapElement(0, np.array([[1 + 2j, 0], [1, 1]]))
    with pytest.raises(TypeError, match="points: .*got str"):
        MapElement(0, "0,1")
    with pytest.raises(ValueError, match="meta"):
        MapElement(0, torch.zeros(2, 2, device="meta"))
    with pytest.raises(TypeError, match="gt: expected a list of MapElement, got int 5"):
        MapFrame(gt=5)
    with pytest.raises(TypeError, match=r"dt\[1\]: expected a MapElement, got dict"):
        MapFrame(dt=[MapElement(0, [[0, 0]], 0.5), {"class": 0}])
    with pytest.raises(TypeError, match="score"):
        MapElement(0, [[0, 0]], "0.5")
    e = MapElement(np.int64(1), torch.tensor([[1.0, 2.0]]), np.float32(0.25))  # numpy/torch numbers are fine
    assert e.class_id == 1 and e.score == 0.25 and e.points.tolist() == [[1.0, 2.0]]
