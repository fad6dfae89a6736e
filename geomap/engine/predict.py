"""Inference: MapTR's post-processing, predicted frames, prediction files.

Post-processing as MapTR's ``MapTRNMSFreeCoder``: sigmoid class scores of the last decoder
layer, top-``max_det`` over the flattened ``queries x classes`` scores (a query may appear
with several classes), points denormalized from ``[0, 1]`` to metres with the canvas range.
No rendering happens at inference (the MapVR losses change training only).
"""
from __future__ import annotations

from pathlib import Path

import torch

from geomap.data.elements import MapElement, MapFrame

__all__ = ["postprocess", "predict_frames", "write_predictions", "maptr_gt_path", "load_model"]


def postprocess(logits: torch.Tensor, points: torch.Tensor, canvas, *, max_det: int = 50,
                score_threshold: float = 0.0) -> list[list[MapElement]]:
    """Turn the last layer's outputs into scored elements in metres, per sample.

    Args:
        logits: ``(B, Q, C)`` class logits.
        points: ``(B, Q, N, 2)`` normalized ``[0, 1]`` points.
        canvas: the :class:`geomap.render.Canvas` whose range denormalizes the points.
        max_det: the number of (query, class) pairs kept per sample (MapTR: 50).
        score_threshold: drop detections scoring below it (MapTR: none).

    Returns:
        ``B`` lists of :class:`MapElement` (class id, ``(N, 2)`` metres, score), best first.

    Example:
        >>> from geomap.render import Canvas
        >>> logits = torch.tensor([[[4.0, -4.0], [-4.0, 0.0]]])   # B=1, Q=2, C=2
        >>> pts = torch.full((1, 2, 3, 2), 0.5)
        >>> els = postprocess(logits, pts, Canvas(), max_det=2)[0]
        >>> [(e.class_id, round(e.score, 3)) for e in els], els[0].points[0].tolist()
        ([(0, 0.982), (1, 0.5)], [0.0, 0.0])
    """
    if not isinstance(logits, torch.Tensor) or logits.dim() != 3:
        raise ValueError(f"logits: expected a tensor of shape (B, Q, C), got "
                         f"{tuple(logits.shape) if isinstance(logits, torch.Tensor) else type(logits).__name__}")
    if not isinstance(points, torch.Tensor) or points.dim() != 4 or points.shape[-1] != 2 \
            or points.shape[:2] != logits.shape[:2]:
        raise ValueError(f"points: expected shape (B, Q, N, 2) with (B, Q) = {tuple(logits.shape[:2])}, got "
                         f"{tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__}")
    if isinstance(max_det, bool) or not isinstance(max_det, int) or max_det < 1:
        raise ValueError(f"max_det: expected an integer >= 1, got {max_det!r}")
    b, q, c = logits.shape
    scores = logits.detach().float().sigmoid().reshape(b, q * c)
    k = min(max_det, q * c)
    top, idx = scores.topk(k, dim=1)
    query, label = idx // c, idx % c
    pts = points.detach().float()
    out = []
    for i in range(b):
        sel = pts[i, query[i]]                                    # (k, N, 2)
        metres = canvas.denormalize(sel.double()).cpu().numpy()
        s, lab = top[i].cpu().tolist(), label[i].cpu().tolist()
        out.append([MapElement(int(lab[j]), metres[j], float(s[j])) for j in range(k) if s[j] >= score_threshold])
    return out


@torch.no_grad()
def predict_frames(model, frames, builder, canvas, *, batch_size: int = 4, max_det: int = 50,
                   score_threshold: float = 0.0, device=None, seed: int = 0, progress: bool = False,
                   inputs=None) -> list[MapFrame]:
    """Run the network over frames and return copies with ``dt`` filled (ground truth kept).

    Args:
        model: the network (``out = model(inputs)``), put in eval mode here.
        frames: a sequence of :class:`MapFrame` (their ``gt`` is kept as the ground truth).
        builder: the :class:`~geomap.engine.inputs.InputBuilder` of the run.
        canvas: the canvas of the coordinates (normalized <-> metres).
        batch_size: frames per forward pass.
        max_det, score_threshold: see :func:`postprocess`.
        device: where to run (default: the model's device).
        seed: input seed of frame ``i`` is ``sample_seed(seed, i)`` (fixed validation noise).
        progress: show a tqdm bar.
        inputs: optional prebuilt network inputs, ``inputs[i]`` the input dict of ``frames[i]``
            (e.g. the samples a run trained on, read from its rendered folder); ``builder`` then
            only collates them and ``seed`` is unused.

    Returns:
        A list of :class:`MapFrame` (same order, ``gt``, token and pose copied, ``dt`` set).
    """
    from tqdm import tqdm

    from .inputs import sample_seed, to_device

    if batch_size < 1:
        raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size}")
    if inputs is not None and len(inputs) != len(frames):
        raise ValueError(f"inputs: expected one input per frame ({len(frames)}), got {len(inputs)}")
    was_training = model.training
    model.eval()
    if device is None:
        device = next(model.parameters()).device
    dtype = next(model.parameters()).dtype
    out_frames = []
    try:
        starts = range(0, len(frames), batch_size)
        for s in tqdm(starts, desc="predict", disable=not progress, unit="batch"):
            chunk = [frames[i] for i in range(s, min(s + batch_size, len(frames)))]
            items = [builder.sample(f, sample_seed(seed, s + j)) if inputs is None else inputs[s + j]
                     for j, f in enumerate(chunk)]
            out = model(to_device(builder.collate(items), device, dtype))
            dets = postprocess(out["logits"][-1], out["points"][-1], canvas, max_det=max_det,
                               score_threshold=score_threshold)
            for f, dt in zip(chunk, dets):
                out_frames.append(MapFrame(gt=list(f.gt), dt=dt, sample_token=f.sample_token, ego_pose=f.ego_pose,
                                           meta=dict(f.meta)))
    finally:
        model.train(was_training)
    return out_frames


def maptr_gt_path(path) -> Path:
    """The ground-truth file written next to a MapTR-layout prediction file: ``<stem>_gt.json``.

    Example:
        >>> maptr_gt_path("runs/x/pred.json").name
        'pred_gt.json'
    """
    path = Path(path)
    return path.with_name(path.stem + "_gt" + (path.suffix or ".json"))


def write_predictions(frames, path, *, maptr_layout: bool = False, classes=None) -> Path:
    """Write predicted frames as the toolkit JSON (``[{"gt", "dt", "sample_token"}]``) atomically.

    With ``maptr_layout`` MapTR's submission is written to ``path`` and its ground-truth file
    next to it (:func:`maptr_gt_path`) with :func:`geomap.metrics.io.write_maptr`; score them
    with ``geomap eval all --pred P.json --gt P_gt.json``.

    Args:
        frames: :class:`MapFrame` list with ``gt`` and ``dt``.
        path: the output ``.json`` file.
        maptr_layout: write MapTR's layouts instead of the toolkit's.
        classes: the class table (MapTR's ``cls_name``; default the three MapTR classes).

    Returns:
        The path written.

    Example:
        >>> import tempfile, os, json
        >>> p = os.path.join(tempfile.mkdtemp(), "p.json")
        >>> f = MapFrame(gt=[MapElement(0, [[0, 0], [1, 1]])], dt=[MapElement(0, [[0, 0], [1, 1]], 0.9)])
        >>> _ = write_predictions([f], p)
        >>> json.load(open(p))[0]["dt"][0]["score"]
        0.9
    """
    path = Path(path)
    frames = list(frames)
    if maptr_layout:
        from geomap.metrics.io import write_maptr

        write_maptr(frames, path, maptr_gt_path(path), classes=classes)
        return path
    from geomap.metrics.io import save_frames

    save_frames(frames, path)  # atomic (temporary file + os.replace)
    return path


def load_model(checkpoint, device=None):
    """Rebuild the network and run config from a checkpoint.

    Args:
        checkpoint: a file written by the trainer.
        device: where to put the network (default CPU).

    Returns:
        ``(model, TrainConfig)``, the model in eval mode.
    """
    from geomap.model import MapVRNet, ModelConfig

    from .checkpoint import load_checkpoint
    from .config import TrainConfig

    state = load_checkpoint(checkpoint)
    if not isinstance(state.get("model_config"), dict) or not isinstance(state.get("config"), dict):
        raise ValueError(f"checkpoint {str(checkpoint)!r}: has no model/run config (not written by geomap train)")
    if "pillar_time_lag" not in state["model_config"]:  # written before the points' time lag (9 pillar inputs)
        state["model_config"]["pillar_time_lag"] = False
        if isinstance(state["config"].get("model"), dict):
            state["config"]["model"]["pillar_time_lag"] = False
    try:
        cfg = TrainConfig.from_dict(state["config"])  # typed and validated
        if cfg.model_config().to_dict() != ModelConfig.from_dict(state["model_config"]).to_dict():
            raise ValueError("its model_config is not the one its run config gives")
        net = MapVRNet(cfg.model_config())
        net.load_state_dict(state["model"])
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, ArithmeticError) as e:  # content
        msg = " ".join(str(e).split())[:300]
        raise ValueError(f"checkpoint {str(checkpoint)!r}: does not hold a usable model "
                         f"({type(e).__name__}: {msg})") from None
    net.to(device or "cpu").eval()
    return net, cfg
