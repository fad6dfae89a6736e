"""Draw docs/figures/lifting.png: how the camera -> BEV lifting options sample the cameras.

Left: the BEV canvas (painted synthetic road, forward up) with the six nuScenes-style cameras
and three BEV cells whose pillars are followed. Middle: the front camera image with those
pillars projected at the heights 0, 1, 2, 3 m (what GKT / SCA / IPM sample) and, for the
nearest pillar, GKT's 3 x 5 kernel of stride-16 feature pixels around each projection.
Right: what the parameter-free IPM option sees: the images lifted onto the flat ground plane.

    python docs/figures/make_lifting.py        # about 10 s on one CPU core
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from geomap.bev import CameraRig, kernel_offsets, lift_to_bev  # noqa: E402
from geomap.sim import render_views  # noqa: E402
from geomap.data import synthetic_frame  # noqa: E402
from geomap.render.canvas import Canvas  # noqa: E402

HEIGHTS = (0.0, 1.0, 2.0, 3.0)
CELLS = [(-2.25, 9.25), (1.75, 16.25), (4.75, 26.25)]  # BEV cell centres (x, y), metres
COLOURS = ["tab:red", "tab:orange", "tab:cyan"]
STRIDE = 16


def main(out: Path) -> None:
    canvas = Canvas(height=240, width=120)
    rig = CameraRig.nuscenes((288, 512))
    frame = synthetic_frame(4)
    views = render_views(frame, rig, canvas, seed=4)
    images = torch.as_tensor(views["images"], dtype=torch.float32)
    bev_tex = torch.as_tensor(views["bev_texture"], dtype=torch.float32)
    lifted, _ = lift_to_bev(images, rig, canvas)
    ext = [canvas.x_range[0], canvas.x_range[1], canvas.y_range[0], canvas.y_range[1]]
    fig, ax = plt.subplots(1, 3, figsize=(15, 5.2), gridspec_kw={"width_ratios": [1, 2.3, 1]})

    ax[0].imshow(bev_tex.permute(1, 2, 0).numpy(), origin="lower", extent=ext)
    for c, name in enumerate(rig.names):
        p = rig.centres[c]
        d = rig.cam_to_ego[c, :3, 2]  # optical axis in the ego frame
        ax[0].arrow(float(p[0]), float(p[1]), 4 * float(d[0]), 4 * float(d[1]), width=0.3, color="white")
        ax[0].text(float(p[0] + 5.5 * d[0]), float(p[1] + 5.5 * d[1]), name.replace("CAM_", ""), color="white",
                   fontsize=6, ha="center", va="center")
    for (x, y), col in zip(CELLS, COLOURS):
        ax[0].add_patch(patches.Rectangle((x - 0.25, y - 0.25), 0.5, 0.5, color=col))
        ax[0].add_patch(patches.Circle((x, y), 1.2, fill=False, color=col, lw=1.5))
    ax[0].set(title="BEV: cameras and three pillars' cells", xlabel="x (m)", ylabel="y (m, forward)")

    c = rig.names.index("CAM_FRONT")
    ax[1].imshow(images[c].permute(1, 2, 0).numpy())
    ker = kernel_offsets((3, 5))
    for i, ((x, y), col) in enumerate(zip(CELLS, COLOURS)):
        pts = torch.tensor([[x, y, z] for z in HEIGHTS])
        uv, ok = rig.project(pts)
        uv = uv[c][ok[c]]
        ax[1].plot(uv[:, 0], uv[:, 1], "-o", color=col, ms=4, lw=1.5, label=f"pillar ({x}, {y}) m, z = 0..3 m")
        if i != 0:
            continue
        for u, v in uv.tolist():  # GKT's kernel of feature pixels around each projection
            fu, fv = (u + 0.5) / STRIDE - 0.5, (v + 0.5) / STRIDE - 0.5
            for dx, dy in ker.tolist():
                cu, cv = (fu + dx + 0.5) * STRIDE - 0.5, (fv + dy + 0.5) * STRIDE - 0.5
                ax[1].add_patch(patches.Rectangle((cu - STRIDE / 2, cv - STRIDE / 2), STRIDE, STRIDE, fill=False,
                                                  color=col, lw=0.5, alpha=0.8))
    ax[1].legend(loc="upper right", fontsize=7)
    ax[1].set(title="CAM_FRONT: projected pillars; GKT's 3 x 5 kernel (stride-16 features) on the red one")
    ax[1].axis("off")

    ax[2].imshow(lifted.clamp(0, 1).permute(1, 2, 0).numpy(), origin="lower", extent=ext)
    for (x, y), col in zip(CELLS, COLOURS):
        ax[2].add_patch(patches.Circle((x, y), 1.2, fill=False, color=col, lw=1.5))
    ax[2].set(title="IPM: images lifted to z = 0", xlabel="x (m)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(__file__).with_name("lifting.png"))
