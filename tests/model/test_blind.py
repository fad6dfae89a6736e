"""The input-blind control (``ModelConfig.blind``): nothing of the frame reaches the network."""
import pytest
import torch

from geomap.model import ModelConfig
from geomap.model.network import MapVRNet, blind_inputs


def _camera_inputs(seed):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[40.0, 0, 28], [0, 40.0, 16], [0, 0, 1]]).expand(1, 2, 3, 3).clone()
    T = torch.eye(4).expand(1, 2, 4, 4).clone()
    T[..., :3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]).T  # camera looking forward
    T[..., 2, 3] = 1.5
    return {"images": torch.rand(1, 2, 3, 32, 56, generator=g), "intrinsics": K, "cam_to_ego": T}


@pytest.mark.parametrize("inp", ["bev", "camera", "lidar"])
def test_blind_network_ignores_its_input(inp):
    torch.manual_seed(0)
    cfg = ModelConfig.tiny(input=inp, blind=True, bev_size=(16, 8), num_queries=4, num_points=4,
                           **({"backbone": {"widths": [8, 8, 16, 16], "neck_stride": 16}} if inp == "camera" else {}))
    net = MapVRNet(cfg).eval()
    if inp == "bev":
        a, b = ({"bev": torch.rand(1, 3, 32, 16, generator=torch.Generator().manual_seed(s))} for s in (1, 2))
    elif inp == "camera":
        a, b = _camera_inputs(1), _camera_inputs(2)
    else:
        a, b = ({"points": torch.randn(1, 50, 5, generator=torch.Generator().manual_seed(s)) * 5,
                 "num_points": torch.tensor([50])} for s in (1, 2))
    with torch.no_grad():
        oa, ob = net(a), net(b)
    assert torch.equal(oa["points"][-1], ob["points"][-1]) and torch.equal(oa["logits"][-1], ob["logits"][-1])
    # the same weights with the input seen: the outputs differ
    seeing = MapVRNet(ModelConfig.from_dict({**cfg.to_dict(), "blind": False})).eval()
    seeing.load_state_dict(net.state_dict())
    with torch.no_grad():
        sa, sb = seeing(a), seeing(b)
    assert not torch.equal(sa["logits"][-1], sb["logits"][-1])
    # and the blind network's output is the seeing one's on zeroed inputs
    with torch.no_grad():
        z = seeing(blind_inputs(a))
    assert torch.equal(z["logits"][-1], oa["logits"][-1])


def test_blind_inputs_keeps_calibration_and_counts():
    x = _camera_inputs(3)
    out = blind_inputs(x)
    assert float(out["images"].abs().sum()) == 0.0
    assert torch.equal(out["intrinsics"], x["intrinsics"]) and torch.equal(out["cam_to_ego"], x["cam_to_ego"])
    assert float(x["images"].sum()) > 0  # the caller's tensors are untouched


def test_blind_must_be_bool():
    with pytest.raises(TypeError, match="blind: expected a bool"):
        ModelConfig.tiny(blind=1)
