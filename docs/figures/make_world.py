"""Draw docs/figures/world.png: the synthetic camera world of one frame, plain and with an Appearance.

Rows: the CAM_FRONT, CAM_FRONT_RIGHT and CAM_FRONT_LEFT views of synthetic frame 3 (non-flat ground, ``relief=1``) as the plain
views, with ``Appearance.rich()`` (poles, facades behind raised paved sidewalks, trees and bushes,
per-sample light with cast shadows, light fog, texture variation) and with ``Appearance.rich()``
plus dense fog and a wet road.

    python docs/figures/make_world.py        # about 20 s on one CPU core
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from geomap.bev import CameraRig
from geomap.sim import Appearance, render_views
from geomap.data import synthetic_frame
from geomap.render.canvas import Canvas

ROWS = [("plain", None), ("Appearance.rich()", Appearance.rich()),
        ("rich, fog=0.03, wet=0.8", replace(Appearance.rich(), fog=0.03, wet=0.8))]


def main(out=Path(__file__).with_name("world.png"), size=(144, 256)):
    frame, rig, canvas = synthetic_frame(3), CameraRig.nuscenes(size), Canvas(height=300, width=150)
    rows = []
    for label, app in ROWS:
        with torch.no_grad():
            img = render_views(frame, rig, canvas, seed=3, relief=1.0, appearance=app)["images"]
        cams = [(img[i].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8) for i in range(3)]
        row = np.concatenate([np.pad(c, ((0, 0), (2, 2), (0, 0)), constant_values=255) for c in cams], 1)
        bar = np.full((18, row.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        rows += [bar, row]
    save(out, np.concatenate(rows, 0))
    print(f"wrote {out}")


def save(path, rgb):
    """A 256-colour PNG (the sensor grain makes a full-colour one several times larger)."""
    from PIL import Image

    Image.fromarray(rgb).quantize(256, dither=Image.Dither.NONE).save(path, optimize=True)


if __name__ == "__main__":
    main()
