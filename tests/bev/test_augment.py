"""resize_crop: the intrinsics follow the image, checked by projecting a known point."""
from __future__ import annotations

import pytest
import torch

from geomap.bev import CameraRig, resize_crop


def _blob_image(rig, point, sigma=1.5):
    """Images with a Gaussian blob centred on the (sub-pixel) projection of ``point``."""
    uv, ok = rig.project(point)
    h, w = rig.image_size
    vv, uu = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    imgs = torch.zeros(len(rig), 1, h, w, dtype=torch.float64)
    for c in range(len(rig)):
        if ok[c, 0]:
            imgs[c, 0] = torch.exp(-((uu - uv[c, 0, 0]) ** 2 + (vv - uv[c, 0, 1]) ** 2) / (2 * sigma ** 2))
    return imgs, ok[:, 0]


def _centroid(img, radius=6):
    """Intensity-weighted centroid (u, v) in a window around the peak."""
    h, w = img.shape
    i = int(img.argmax())
    r0, c0 = divmod(i, w)
    rs, cs = slice(max(0, r0 - radius), r0 + radius + 1), slice(max(0, c0 - radius), c0 + radius + 1)
    win = img[rs, cs]
    vv, uu = torch.meshgrid(torch.arange(h, dtype=img.dtype)[rs], torch.arange(w, dtype=img.dtype)[cs], indexing="ij")
    return float((win * uu).sum() / win.sum()), float((win * vv).sum() / win.sum())


@pytest.mark.parametrize("scale, offset", [(1.37, (13, -5)), (0.6, (-20, 4)), (1.0, (7, 3)), (2.0, (80, 40))])
def test_known_point_projects_onto_its_image_content(scale, offset):
    rig = CameraRig.nuscenes((96, 160), dtype=torch.float64)
    point = torch.tensor([[1.3, 12.7, 0.4]], dtype=torch.float64)  # seen by CAM_FRONT only
    imgs, seen = _blob_image(rig, point, sigma=2.5 if scale < 1 else 1.5)
    out, k = resize_crop(imgs, rig.intrinsics, scale, offset, (96, 160))
    new = CameraRig(rig.names, k, rig.cam_to_ego, (96, 160))
    uv, ok = new.project(point)
    c = rig.names.index("CAM_FRONT")
    assert seen[c] and ok[c, 0]
    u, v = _centroid(out[c, 0])
    assert abs(u - float(uv[c, 0, 0])) < 0.15 and abs(v - float(uv[c, 0, 1])) < 0.15
    # the old intrinsics would be off by the transform
    old = rig.project(point)[0][c, 0]
    assert abs(u - float(old[0])) + abs(v - float(old[1])) > 1.0 or (scale, offset) == (1.0, (0, 0))


def test_padding_and_exact_pixels():
    imgs = torch.arange(2 * 1 * 4 * 6, dtype=torch.float32).view(2, 1, 4, 6)
    k = torch.eye(3).expand(2, 3, 3).clone()
    out, k2 = resize_crop(imgs, k, 1.0, (2, -1), (4, 6))  # identity resize: a pure shift
    assert torch.equal(out[:, :, 1:, :4], imgs[:, :, :3, 2:]) and (out[:, :, 0] == 0).all()
    assert (out[:, :, :, 4:] == 0).all()
    assert k2[0, 0, 2] == -2 and k2[0, 1, 2] == 1
    out, _ = resize_crop(imgs, k, 1.0, (100, 100), (4, 6))
    assert (out == 0).all()  # window outside the image


def test_bad_inputs():
    imgs, k = torch.zeros(2, 3, 8, 8), torch.eye(3).expand(2, 3, 3)
    with pytest.raises(ValueError, match="scale"):
        resize_crop(imgs, k, 0.0, (0, 0), (8, 8))
    with pytest.raises(ValueError, match="intrinsics"):
        resize_crop(imgs, k[:1], 1.0, (0, 0), (8, 8))
    with pytest.raises(ValueError, match="offset"):
        resize_crop(imgs, k, 1.0, (0.5, 0), (8, 8))
    with pytest.raises(ValueError, match="images"):
        resize_crop(torch.zeros(3, 8, 8), k, 1.0, (0, 0), (8, 8))
