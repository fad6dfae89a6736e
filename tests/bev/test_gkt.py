"""Learned lifting (GKT and SCA): against a naive loop, IPM in the degenerate case, geometry, gradients."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from geomap.bev import CameraRig, FeatureLifter, GKTLifter, SCALifter, camera_attention, kernel_offsets
from geomap.render.canvas import Canvas


def naive_attention(values, grid, valid, offsets, logits):
    """Per query, head, camera, height and sample: the formula of camera_attention, one point at a time."""
    b, c, d, hf, wf = values.shape
    z, q = grid.shape[2], grid.shape[3]
    m, k = logits.shape[2], logits.shape[4]
    dh = d // m
    offsets = offsets.expand(b, q, m, z, k, 2)
    out = torch.zeros(b, q, d, dtype=values.dtype)
    for bi in range(b):
        for qi in range(q):
            for mi in range(m):
                terms, weights = [], []
                for ci in range(c):
                    for zi in range(z):
                        if not valid[bi, ci, zi, qi]:
                            continue
                        for ki in range(k):
                            x = grid[bi, ci, zi, qi, 0] + 2.0 * offsets[bi, qi, mi, zi, ki, 0] / wf
                            y = grid[bi, ci, zi, qi, 1] + 2.0 * offsets[bi, qi, mi, zi, ki, 1] / hf
                            v = values[bi, ci, mi * dh:(mi + 1) * dh][None]
                            s = F.grid_sample(v, torch.stack([x, y]).view(1, 1, 1, 2), mode="bilinear",
                                              padding_mode="border", align_corners=False)
                            terms.append(s.view(dh))
                            weights.append(logits[bi, qi, mi, zi, ki])
                if terms:
                    w = torch.softmax(torch.stack(weights), 0)
                    out[bi, qi, mi * dh:(mi + 1) * dh] = (w[:, None] * torch.stack(terms)).sum(0)
    return out


def random_case(b=2, c=3, z=2, q=7, m=2, k=3, d=4, hf=5, wf=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    values = torch.randn(b, c, d, hf, wf, generator=g, dtype=torch.float64)
    grid = torch.rand(b, c, z, q, 2, generator=g, dtype=torch.float64) * 1.8 - 0.9
    valid = torch.rand(b, c, z, q, generator=g) < 0.5
    valid[0, :, :, 0] = False  # a query no camera sees
    offsets = torch.randn(b, q, m, z, k, 2, generator=g, dtype=torch.float64)
    logits = torch.randn(b, q, m, z, k, generator=g, dtype=torch.float64)
    return values, grid, valid, offsets, logits


class TestCameraAttention:
    def test_matches_naive_loop(self):
        values, grid, valid, offsets, logits = random_case()
        out, count = camera_attention(values, grid, valid, offsets, logits)
        torch.testing.assert_close(out, naive_attention(values, grid, valid, offsets, logits))
        torch.testing.assert_close(count, valid.double().sum((1, 2)))
        assert (out[0, 0] == 0).all()  # unseen query

    def test_shared_kernel_offsets_broadcast(self):
        values, grid, valid, _, logits = random_case(k=15)
        ker = kernel_offsets((3, 5)).double()[None, None, None, None]
        out, _ = camera_attention(values, grid, valid, ker, logits)
        torch.testing.assert_close(out, naive_attention(values, grid, valid, ker, logits))

    def test_gradcheck(self):
        values, grid, valid, offsets, logits = random_case(b=1, c=2, z=2, q=3, m=2, k=2, d=2, hf=3, wf=4)
        valid[:, :, :, 1] = True
        args = (values.requires_grad_(), offsets.requires_grad_(), logits.requires_grad_())
        assert torch.autograd.gradcheck(lambda v, o, l: camera_attention(v, grid, valid, o, l)[0], args)

    def test_extreme_logits_stay_finite(self):
        values, grid, valid, offsets, logits = random_case()
        logits[..., 0] = -1e4  # an unseen height with the largest logit must not underflow the rest
        logits[:, :, :, 1, :] = 80.0
        out, _ = camera_attention(values, grid, valid, offsets, logits)
        assert torch.isfinite(out).all()
        torch.testing.assert_close(out, naive_attention(values, grid, valid, offsets, logits))


def _rigs(h=48, w=80):
    a = CameraRig.nuscenes((h, w), dtype=torch.float64)
    t = a.cam_to_ego.clone()  # a second rig: 0.3 m higher, pitched 3 degrees down
    pitch = math.radians(3.0)
    rx = torch.tensor([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)], [0, math.sin(pitch), math.cos(pitch)]],
                      dtype=torch.float64)
    t[:, :3, :3] = t[:, :3, :3] @ rx
    t[:, 2, 3] += 0.3
    return a, CameraRig(a.names, a.intrinsics.clone(), t, a.image_size)


class TestAgainstIPM:
    def test_degenerate_gkt_is_ipm_masked_mean(self):
        """1 x 1 kernel, one height, uniform attention: the attention is FeatureLifter's masked mean."""
        canvas = Canvas(height=24, width=12)
        ra, rb = _rigs()
        K = torch.stack([ra.intrinsics, rb.intrinsics])
        T = torch.stack([ra.cam_to_ego, rb.cam_to_ego])
        feats = torch.rand(2, 6, 5, 6, 10, dtype=torch.float64)
        ipm, cov = FeatureLifter(canvas, (0.0,))(feats, K, T, ra.image_size)
        gkt = GKTLifter(canvas, 5, embed_dims=8, heights=(0.0,), kernel=(1, 1), num_heads=1).double()
        grid, valid = gkt.geometry.sampling_grid(K, T, ra.image_size)
        logits = torch.zeros(2, 24 * 12, 1, 1, 1, dtype=torch.float64)
        out, count = camera_attention(feats, grid.flatten(3, 4), valid.flatten(3, 4),
                                      gkt.offsets.double()[None, None, None, None], logits)
        torch.testing.assert_close(out.transpose(1, 2).reshape(2, 5, 24, 12), ipm)
        torch.testing.assert_close((count > 0).double().view(2, 1, 24, 12), cov)
        _, cov_gkt = gkt(feats, K, T, ra.image_size)  # the module's coverage is the IPM one
        torch.testing.assert_close(cov_gkt, cov)

    @pytest.mark.parametrize("kernel", [(1, 1), (3, 5)])
    def test_ground_point_lands_in_its_cell(self, kernel):
        """A feature blob at the (sub-pixel) projection of a road point, per sample with its own rig,
        lifts to the BEV cell that contains the point."""
        canvas = Canvas(height=60, width=30)  # 1 m cells, centres at half metres
        ra, rb = _rigs(90, 160)
        point = torch.tensor([[3.4, 14.35, 0.0]], dtype=torch.float64)
        hf, wf = 45, 80  # stride 2
        feats = torch.zeros(2, 6, 1, hf, wf, dtype=torch.float64)
        vv, uu = torch.meshgrid(torch.arange(hf, dtype=torch.float64), torch.arange(wf, dtype=torch.float64),
                                indexing="ij")
        for bi, rig in enumerate((ra, rb)):
            uv, ok = rig.project(point)
            assert ok[0, 0]  # CAM_FRONT sees it
            fu = (uv[0, 0, 0] + 0.5) * wf / 160 - 0.5
            fv = (uv[0, 0, 1] + 0.5) * hf / 90 - 0.5
            feats[bi, 0, 0] = torch.exp(-((uu - fu) ** 2 + (vv - fv) ** 2) / 2.0)
        K = torch.stack([ra.intrinsics, rb.intrinsics])
        T = torch.stack([ra.cam_to_ego, rb.cam_to_ego])
        gkt = GKTLifter(canvas, 1, embed_dims=4, heights=(0.0,), kernel=kernel, num_heads=1).double()
        grid, valid = gkt.geometry.sampling_grid(K, T, ra.image_size)
        n = 60 * 30
        logits = torch.zeros(2, n, 1, 1, gkt.num_samples, dtype=torch.float64)
        out, _ = camera_attention(feats, grid.flatten(3, 4), valid.flatten(3, 4),
                                  gkt.offsets.double()[None, None, None, None], logits)
        col, row = (int(v) for v in canvas.to_pixels(point[:, :2].numpy())[0])
        for bi in range(2):
            best = int(out[bi, :, 0].argmax())
            assert divmod(best, 30) == (row, col)


def test_attention_concentrates_where_the_kernel_covers_the_feature():
    """One query, one camera: a feature peak 2 px right and 1 px below the projection is inside the
    3 x 5 kernel; maximizing the output moves the attention onto that kernel sample."""
    values = torch.zeros(1, 1, 1, 9, 9)
    values[0, 0, 0, 5, 6] = 1.0  # feature pixel (u, v) = (6, 5); projection at (4, 4)
    grid = torch.tensor([[(2 * 4 + 1) / 9 - 1, (2 * 4 + 1) / 9 - 1]]).view(1, 1, 1, 1, 2)
    valid = torch.ones(1, 1, 1, 1, dtype=torch.bool)
    ker = kernel_offsets((3, 5))
    target = int(((ker[:, 0] == 2) & (ker[:, 1] == 1)).nonzero())
    logits = torch.zeros(1, 1, 1, 1, 15, requires_grad=True)
    opt = torch.optim.Adam([logits], lr=0.3)
    for _ in range(60):
        opt.zero_grad()
        out, _ = camera_attention(values, grid, valid, ker[None, None, None, None], logits)
        (-out[0, 0, 0]).backward()
        opt.step()
    w = torch.softmax(logits.detach().flatten(), 0)
    assert int(w.argmax()) == target and float(w[target]) > 0.9


class TestModules:
    def setup_method(self):
        self.rig = CameraRig.nuscenes((48, 80))
        self.K = self.rig.intrinsics.expand(2, -1, -1, -1)
        self.T = self.rig.cam_to_ego.expand(2, -1, -1, -1)
        self.canvas = Canvas(height=16, width=8)

    @pytest.mark.parametrize("cls", [GKTLifter, SCALifter])
    def test_shapes_and_gradients(self, cls):
        torch.manual_seed(0)
        lifter = cls(self.canvas, 6, embed_dims=16, heights=(-0.5, 0.5, 1.5), num_heads=4, ffn_dims=32)
        torch.nn.init.normal_(lifter.attention.weight, std=0.1)  # zero at init: positions then get no gradient
        feats = torch.randn(2, 6, 6, 3, 5, requires_grad=True)
        bev, cov = lifter(feats, self.K, self.T, self.rig.image_size)
        assert bev.shape == (2, 16, 16, 8) and cov.shape == (2, 1, 16, 8)
        ipm_cov = FeatureLifter(self.canvas, (-0.5, 0.5, 1.5))(feats.detach(), self.K, self.T, self.rig.image_size)[1]
        torch.testing.assert_close(cov, ipm_cov)
        (bev * torch.randn_like(bev)).sum().backward()
        assert feats.grad.abs().sum() > 0
        for name in ("value_proj.weight", "attention.weight", "bev_embed.weight", "row_embed.weight"):
            assert dict(lifter.named_parameters())[name].grad.abs().sum() > 0, name
        if cls is SCALifter:
            assert lifter.sampling_offsets.weight.grad.abs().sum() > 0

    def test_sca_with_zero_offsets_is_a_one_point_gkt(self):
        torch.manual_seed(0)
        sca = SCALifter(self.canvas, 6, embed_dims=8, num_points=1, num_heads=2, ffn_dims=8)
        gkt = GKTLifter(self.canvas, 6, embed_dims=8, kernel=(1, 1), num_heads=2, ffn_dims=8)
        torch.nn.init.zeros_(sca.sampling_offsets.bias)
        gkt.load_state_dict({k: v for k, v in sca.state_dict().items() if not k.startswith("sampling_offsets")})
        feats = torch.randn(2, 6, 6, 3, 5)
        torch.testing.assert_close(sca(feats, self.K, self.T, self.rig.image_size)[0],
                                   gkt(feats, self.K, self.T, self.rig.image_size)[0])

    def test_maptr_tiny_size(self):
        gkt = GKTLifter(Canvas(height=200, width=100), 256, embed_dims=256, heights=(-1.0, 0.0, 1.0, 2.0))
        assert gkt.bev_embed.weight.shape == (20000, 256) and gkt.num_samples == 15
        assert gkt.attention.out_features == 4 * 4 * 15

    def test_bad_inputs(self):
        lifter = GKTLifter(self.canvas, 6, embed_dims=8, num_heads=2, ffn_dims=8)
        with pytest.raises(ValueError, match="intrinsics"):
            lifter(torch.zeros(2, 6, 6, 3, 5), self.K[:1], self.T, (48, 80))
        with pytest.raises(ValueError, match="features"):
            lifter(torch.zeros(6, 6, 3, 5), self.K, self.T, (48, 80))
        with pytest.raises(ValueError, match="embed_dims"):
            GKTLifter(self.canvas, 6, embed_dims=6, num_heads=4)
        with pytest.raises(ValueError, match="kernel"):
            GKTLifter(self.canvas, 6, embed_dims=8, kernel=(0, 3), num_heads=2)
        with pytest.raises(ValueError, match="num_points"):
            SCALifter(self.canvas, 6, embed_dims=8, num_points=0, num_heads=2)
