"""The inputs a run's model saw: its validation samples rebuilt, for pictures of what it was given.

Kept out of :mod:`geomap.engine.viz` (which the trainer imports for its curves) because it reads
the trainer's frames and seeds (:mod:`geomap.engine.train`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["validation_views"]


def _same_truth(a, b, atol: float = 1e-3) -> bool:
    if len(a.gt) != len(b.gt):
        return False
    return all(x.class_id == y.class_id and np.shape(x.points) == np.shape(y.points)
               and np.allclose(x.points, y.points, atol=atol) for x, y in zip(a.gt, b.gt))


def validation_views(cfg, index: int, frame=None) -> dict:
    """The camera views a run's validation fed its model for validation frame ``index``.

    The same samples as the trainer's validation and ``geomap predict --data val``: the run's
    world, appearance, relief, image size and rig, frame ``index``'s input seed, no training
    augmentation. So a picture drawn on them shows what the model saw, not a re-render of the
    map in the default world.

    Args:
        cfg: the run's :class:`~geomap.engine.config.TrainConfig` (a camera or fusion input on
            synthetic validation frames).
        index: the validation frame (``>= 0``; beyond the run's ``data.val_frames`` the same
            stream goes on, as ``geomap predict --frames``).
        frame: optional :class:`MapFrame` (e.g. read from a predictions file) whose ground truth
            must be that validation frame's.

    Returns:
        ``{"images": (C, 3, h, w) float32, "rig": CameraRig (the sample's), "heights": callable
        (N, 2) -> (N,) ground height (m) of the scene, "caption": str}``.

    Raises:
        ValueError: the run has no camera input or no synthetic validation frames, ``index`` is
            negative, or ``frame`` is not validation frame ``index`` of the run.

    Example:
        >>> from geomap.engine.config import TrainConfig
        >>> cfg = TrainConfig.from_dict({}, ["data.input=camera", "data.image_size=[16, 28]", "data.val_frames=1"])
        >>> v = validation_views(cfg, 0)
        >>> tuple(v["images"].shape), v["caption"][:29]
        ((6, 3, 16, 28), "the run's validation views of")
    """
    import torch

    from .config import TrainConfig
    from .inputs import InputBuilder, sample_seed
    from .train import VAL_SEED_OFFSET, build_frames

    if cfg.data.input not in ("camera", "fusion"):
        raise ValueError(f"the run's data.input is {cfg.data.input!r}: its model saw no camera views "
                         "(expected 'camera' or 'fusion')")
    if cfg.data.val_source != "synthetic":
        raise ValueError(f"the run's data.val_source is {cfg.data.val_source!r}: expected 'synthetic' "
                         "(real samples carry their own images)")
    if not isinstance(index, (int, np.integer)) or index < 0:
        raise ValueError(f"index: expected an integer >= 0, got {index!r}")
    n = max(int(index) + 1, cfg.data.val_frames)
    ref = build_frames(TrainConfig.from_dict(cfg.to_dict(), [f"data.val_frames={n}"]), "val")[int(index)]
    if frame is not None and not _same_truth(frame, ref):
        raise ValueError(f"frame {index}: its ground truth is not validation frame {index} of the run "
                         f"({len(frame.gt)} elements against {len(ref.gt)}): predictions of other frames?")
    builder = InputBuilder.from_config(cfg).without_augmentation()
    seed = sample_seed(cfg.seed + VAL_SEED_OFFSET, int(index))
    views: dict = {}
    images = builder.sample(ref, seed, views=views)["images"]
    relief = builder.scene(ref, seed).relief  # the ground the views were rendered on (zero when flat)

    def heights(p):
        return relief.height(torch.as_tensor(np.asarray(p, dtype=np.float64))).numpy()

    h, w = images.shape[-2:]
    caption = (f"the run's validation views of frame {index} ({h} x {w}, as its model saw them); "
               f"vectors on the scene's ground")
    return {"images": images, "rig": views["rig"], "heights": heights, "caption": caption}
