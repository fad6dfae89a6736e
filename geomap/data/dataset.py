"""Model targets from map frames: a torch ``Dataset`` and its collate function.

``MapDataset(frames)`` wraps any sequence of :class:`~geomap.data.MapFrame` (a list, a
:class:`~geomap.data.SyntheticWorld`, the output of :func:`~geomap.data.av2_frames`) and turns
frame ``i``'s ground truth into the tensors a MapTR-style model is trained on:

=================  ======================  ==============================================
key                shape / type            content
=================  ======================  ==============================================
``labels``         ``(n,)`` int64          class ids
``points``         ``(n, N, 2)`` float32   fixed-N arc-length resampling, normalized [0, 1]
``perms``          ``(n, K, N, 2)``        permutation-equivalent variants, normalized;
                                           padded to ``K`` with copies of variant 0
``perm_mask``      ``(n, K)`` bool         True for real variants
``dense``          ``(n, M, 2)`` float32   original (clipped) points, normalized; padded
                                           with copies of each element's last point
``dense_lengths``  ``(n,)`` int64          real points per element
``frame``          ``MapFrame``            the source frame
``token``          ``str``                 its ``sample_token`` (``"<index>"`` when unset)
=================  ======================  ==============================================

``K = 2`` when the table has no polygon class, else ``N - 1`` (``2 (N - 1)`` with
``both_orientations``). ``M`` is the largest point count in the frame (at least 1).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .elements import MapFrame
from .geometry import PERM_PATTERNS, _check_n, equivalent_permutations, num_permutations, resample_polyline, \
    shifted_variants

__all__ = ["MapDataset", "collate_maps", "frame_targets", "pad_targets", "check_frames"]

_KEYS = ("labels", "points", "perms", "perm_mask", "dense", "dense_lengths")


def _name(frames, i) -> str:
    tok = getattr(frames[i], "sample_token", None)
    return f"frame {i}" + (f" ({tok!r})" if tok is not None else "")


def check_frames(frames: Sequence[MapFrame], *, classes: ClassTable = DEFAULT_CLASSES, where: str = "frames",
                 wanted: int | None = None, num_cameras: int | None = None) -> list[str]:
    """Check a training or validation set once, when it is built (not inside a DataLoader worker).

    Errors (``ValueError`` naming ``where`` and the frame): an item that is not a
    :class:`MapFrame`, a ground-truth class id outside ``classes``, a malformed camera sample
    (``meta["camera_sample"]``, see :class:`~geomap.data.CameraSample`), frames of different
    camera counts (a batch stacks the cameras of its frames). Warnings (returned): fewer frames
    than ``wanted``, a camera count other than ``num_cameras``, classes of the table that no
    frame's ground truth holds (a source without those layers).

    Args:
        frames: the frames (a lazily generated set such as ``SyntheticWorld`` is not walked).
        classes: the run's class table.
        where: what the frames are, for the messages (``"data (train)"``).
        wanted: the number of frames asked for.
        num_cameras: the number of cameras the model expects.

    Returns:
        The warnings (empty when none).

    Example:
        >>> from geomap.data import MapElement
        >>> f = MapFrame(gt=[MapElement(7, [[0.0, 0.0], [1.0, 1.0]])], sample_token="a")
        >>> check_frames([f])
        Traceback (most recent call last):
        ...
        ValueError: frames: frame 0 ('a'), gt[0]: class id 7 is not in the class table (ids [0, 1, 2])
        >>> check_frames([MapFrame(gt=[MapElement(0, [[0.0, 0.0], [1.0, 1.0]])])], wanted=3)[0]
        'frames: 3 frames asked, 1 available'
    """
    from .samples import CameraSample

    if not isinstance(frames, (list, tuple)):
        return []
    ids = set(classes.ids)
    seen: set = set()
    cams = None
    for i, f in enumerate(frames):
        if not isinstance(f, MapFrame):
            raise ValueError(f"{where}: frame {i}: expected a MapFrame, got {type(f).__name__}")
        for j, e in enumerate(f.gt):
            if e.class_id not in ids:
                raise ValueError(f"{where}: {_name(frames, i)}, gt[{j}]: class id {e.class_id} is not in the class "
                                 f"table (ids {sorted(ids)})")
            seen.add(e.class_id)
        if CameraSample.has_sample(f):
            try:
                c = len(CameraSample.from_frame(f).cameras)
            except ValueError as e:
                raise ValueError(f"{where}: {_name(frames, i)}: {e}") from None
            if cams is None:
                cams = (c, i)
            elif c != cams[0]:
                raise ValueError(f"{where}: {_name(frames, i)} has {c} cameras, {_name(frames, cams[1])} has "
                                 f"{cams[0]}: one set needs one camera count (a batch stacks the cameras)")
    warn = []
    if wanted is not None and len(frames) < wanted:
        warn.append(f"{where}: {wanted} frames asked, {len(frames)} available")
    if num_cameras is not None and cams is not None and cams[0] != num_cameras:
        warn.append(f"{where}: the frames have {cams[0]} cameras, the model config says num_cameras {num_cameras}")
    absent = [classes.name(k) for k in sorted(ids - seen)]
    if frames and absent:
        warn.append(f"{where}: no ground truth of the class(es) {absent} in {len(frames)} frames (a source without "
                    f"those map layers? their AP is left out)")
    return warn


def frame_targets(frame: MapFrame, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
                  num_points: int = 20, both_orientations: bool = False, perm_pattern: str = "resampled",
                  rng=None) -> dict:
    """The target tensors of one frame (see the module docstring for keys and shapes).

    Polygon elements are resampled as closed rings; a polygon element that is not closed
    (e.g. read from a file without the closing point) is closed by appending its first point.

    Args:
        frame: the frame whose ``gt`` becomes targets.
        canvas: normalization range.
        classes: class table (decides line vs polygon per id).
        num_points: ``N``, points per element after resampling (``>= 2``; ``>= 3`` for rings).
        both_orientations: include reversed rings among polygon variants (``resampled`` only).
        perm_pattern: polygon variants: ``"v2"`` / ``"v3"`` (MapTR's, from the original ring
            vertices, :func:`~geomap.data.shifted_variants`), ``"resampled"`` /
            ``"resampled_both"`` (shifts of the resampled ring,
            :func:`~geomap.data.equivalent_permutations`).
        rng: ``numpy.random.Generator`` for the random subset of ``v2`` / ``v3`` variants.

    Returns:
        dict with ``labels, points, perms, perm_mask, dense, dense_lengths``.

    Example:
        >>> from geomap.data import MapElement
        >>> t = frame_targets(MapFrame(gt=[MapElement(0, [[0, -30], [0, 30]])]), num_points=3)
        >>> t["points"][0].tolist(), t["perm_mask"].shape
        ([[0.5, 0.0], [0.5, 0.5], [0.5, 1.0]], torch.Size([1, 2]))
    """
    if not isinstance(frame, MapFrame):
        raise TypeError(f"frame: expected a MapFrame, got {type(frame).__name__}")
    if perm_pattern not in PERM_PATTERNS:
        raise ValueError(f"perm_pattern: expected one of {PERM_PATTERNS}, got {perm_pattern!r}")
    both = both_orientations or perm_pattern in ("v3", "resampled_both")
    has_poly = bool(classes.polygon_ids)
    k_max = num_permutations(num_points, closed=has_poly, both_orientations=both) if has_poly else 2
    k_max = max(k_max, 2)
    labels, pts, perms, masks, dense = [], [], [], [], []
    for j, el in enumerate(frame.gt):
        if el.class_id not in classes:
            raise ValueError(f"frame {frame.sample_token!r}, gt[{j}]: class id {el.class_id} is not in the class "
                             f"table {list(classes.ids)}")
        p = el.points
        if p.shape[0] == 0:
            raise ValueError(f"frame {frame.sample_token!r}, gt[{j}]: expected points of shape (P >= 1, 2), "
                             f"got shape {p.shape}")
        fixed, var = _element_variants(p, classes.is_polygon(el.class_id), num_points, perm_pattern, both, rng)
        mask = np.zeros(k_max, dtype=bool)
        mask[: var.shape[0]] = True
        if var.shape[0] < k_max:
            var = np.concatenate([var, np.repeat(var[:1], k_max - var.shape[0], axis=0)], axis=0)
        labels.append(el.class_id)
        pts.append(fixed)
        perms.append(var)
        masks.append(mask)
        dense.append(el.points)
    n = len(labels)
    m = max([d.shape[0] for d in dense], default=1)
    dense_arr = np.zeros((n, m, 2))
    for j, d in enumerate(dense):
        dense_arr[j, : d.shape[0]] = d
        dense_arr[j, d.shape[0]:] = d[-1]

    def norm(a, shape):
        a = np.asarray(a, dtype=np.float64).reshape(shape)
        return torch.from_numpy(np.clip(canvas.normalize(a), 0.0, 1.0)).float()

    return {
        "labels": torch.tensor(labels, dtype=torch.long),
        "points": norm(pts, (n, num_points, 2)),
        "perms": norm(perms, (n, k_max, num_points, 2)),
        "perm_mask": torch.from_numpy(np.asarray(masks, dtype=bool).reshape(n, k_max)),
        "dense": norm(dense_arr, (n, m, 2)),
        "dense_lengths": torch.tensor([d.shape[0] for d in dense], dtype=torch.long),
    }


def _element_variants(p, closed: bool, num_points: int, perm_pattern: str, both: bool, rng):
    """``(fixed (N, 2), variants (K, N, 2))`` of one element's points (rings closed first)."""
    if closed:
        if p.shape[0] < 2 or np.abs(p[0] - p[-1]).max() > 1e-9:
            p = np.concatenate([p, p[:1]], axis=0)
        if p.shape[0] < 3:  # a 1-point "ring": repeat it so it is a valid degenerate ring
            p = np.repeat(p[:1], 3, axis=0)
    fixed = resample_polyline(p, num_points)
    if perm_pattern in ("v2", "v3"):
        return fixed, shifted_variants(p, num_points, closed=closed, pattern=perm_pattern, rng=rng)
    return fixed, equivalent_permutations(fixed, closed=closed, both_orientations=both)


class MapDataset(Dataset):
    """Map-element targets for training, one item per frame.

    Args:
        frames: a sequence of :class:`MapFrame` (``len`` and integer indexing).
        canvas: the range used to normalize points to ``[0, 1]``.
        classes: class table (line vs polygon per class id).
        num_points: ``N``, points per resampled element (default 20 as MapTR).
        both_orientations: polygon variants include the reversed ring.
        perm_pattern: see :func:`frame_targets` (default ``"resampled"``).
        seed: seeds the random subset of ``v2`` / ``v3`` variants: item ``i`` draws with
            ``(seed, i)``; :meth:`get` takes another seed (a training stream's draw).

    Example:
        >>> from geomap.data import SyntheticWorld
        >>> ds = MapDataset(SyntheticWorld(length=4))
        >>> item = ds[0]
        >>> item["points"].shape[1:], item["perms"].shape[1:]
        (torch.Size([20, 2]), torch.Size([19, 20, 2]))
    """

    def __init__(self, frames: Sequence[MapFrame], *, canvas: Canvas = Canvas(),
                 classes: ClassTable = DEFAULT_CLASSES, num_points: int = 20, both_orientations: bool = False,
                 perm_pattern: str = "resampled", seed: int = 0):
        if not hasattr(frames, "__len__") or not hasattr(frames, "__getitem__"):
            raise TypeError(f"frames: expected a sequence of MapFrame, got {type(frames).__name__}")
        if not isinstance(canvas, Canvas):
            raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
        if not isinstance(classes, ClassTable):
            raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
        self.num_points = _check_n(num_points, "num_points", minimum=3 if classes.polygon_ids else 2)
        self.frames = frames
        self.canvas = canvas
        self.classes = classes
        self.both_orientations = bool(both_orientations)
        if perm_pattern not in PERM_PATTERNS:
            raise ValueError(f"perm_pattern: expected one of {PERM_PATTERNS}, got {perm_pattern!r}")
        self.perm_pattern, self.seed = perm_pattern, int(seed)

    @property
    def num_variants(self) -> int:
        """``K``, the padded number of permutation variants per element."""
        if not self.classes.polygon_ids:
            return 2
        both = self.both_orientations or self.perm_pattern in ("v3", "resampled_both")
        return max(2, num_permutations(self.num_points, True, both))

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> dict:
        return self.get(index)

    def get(self, index: int, seed=None) -> dict:
        """Item ``index``; ``seed`` (default ``(self.seed, index)``) seeds its random variants."""
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"index: expected an int, got {type(index).__name__}")
        if not -len(self) <= index < len(self):
            raise IndexError(f"index: expected a value in [0, {len(self)}), got {index}")
        index = int(index) % len(self)
        frame = self.frames[index]
        if not isinstance(frame, MapFrame):
            raise TypeError(f"frames[{index}]: expected a MapFrame, got {type(frame).__name__}")
        rng = np.random.default_rng([self.seed, index] if seed is None else seed)
        item = frame_targets(frame, canvas=self.canvas, classes=self.classes, num_points=self.num_points,
                             both_orientations=self.both_orientations, perm_pattern=self.perm_pattern, rng=rng)
        item["frame"] = frame
        item["token"] = frame.sample_token if frame.sample_token is not None else str(index)
        return item


def collate_maps(batch: Sequence[dict]) -> dict:
    """Collate :class:`MapDataset` items: per-sample tensors stay in lists (``n`` varies).

    Args:
        batch: list of items from ``MapDataset.__getitem__``.

    Returns:
        dict with the item keys (``labels``, ``points``, ``perms``, ``perm_mask``, ``dense``,
        ``dense_lengths``, ``frame``, ``token``), each a list of length ``B``, plus the aliases
        ``frames`` and ``tokens``.

    Example:
        >>> from geomap.data import SyntheticWorld
        >>> ds = MapDataset(SyntheticWorld(length=2))
        >>> b = collate_maps([ds[0], ds[1]])
        >>> len(b["points"]), b["tokens"] == [ds[0]["token"], ds[1]["token"]]
        (2, True)
    """
    if not isinstance(batch, (list, tuple)) or not batch:
        raise ValueError(f"batch: expected a non-empty list of MapDataset items, got {type(batch).__name__} "
                         f"of length {len(batch) if hasattr(batch, '__len__') else '?'}")
    out: dict = {}
    for k in _KEYS + ("frame", "token"):
        if any(k not in b for b in batch):
            raise ValueError(f"batch: every item needs the key {k!r} (items of MapDataset)")
        out[k] = [b[k] for b in batch]
    out["frames"] = out["frame"]
    out["tokens"] = out["token"]
    return out


def pad_targets(batch: dict) -> dict:
    """Stack the per-sample lists of :func:`collate_maps` into padded batch tensors.

    Args:
        batch: the dict of :func:`collate_maps`.

    Returns:
        dict with ``labels (B, n_max)`` (``-1`` where padded), ``mask (B, n_max)`` bool (True
        for real elements), ``points (B, n_max, N, 2)``, ``perms (B, n_max, K, N, 2)``,
        ``perm_mask (B, n_max, K)`` (False where padded), ``dense (B, n_max, M_max, 2)`` and
        ``dense_lengths (B, n_max)`` (0 where padded); padded values are 0.

    Example:
        >>> from geomap.data import SyntheticWorld
        >>> ds = MapDataset(SyntheticWorld(length=2))
        >>> p = pad_targets(collate_maps([ds[0], ds[1]]))
        >>> p["mask"].sum(1).tolist() == [len(ds[0]["labels"]), len(ds[1]["labels"])]
        True
    """
    if not isinstance(batch, dict) or any(k not in batch for k in _KEYS):
        raise ValueError(f"batch: expected the dict of collate_maps with keys {list(_KEYS)}")
    labels = batch["labels"]
    b = len(labels)
    if b == 0:
        raise ValueError("batch: expected at least one sample, got 0")
    n_max = max(int(x.shape[0]) for x in labels)
    pts0, perms0 = batch["points"][0], batch["perms"][0]
    num_points, k = pts0.shape[1], perms0.shape[1]
    m_max = max(int(d.shape[1]) for d in batch["dense"])
    out = {
        "labels": torch.full((b, n_max), -1, dtype=torch.long),
        "mask": torch.zeros((b, n_max), dtype=torch.bool),
        "points": torch.zeros((b, n_max, num_points, 2), dtype=pts0.dtype),
        "perms": torch.zeros((b, n_max, k, num_points, 2), dtype=perms0.dtype),
        "perm_mask": torch.zeros((b, n_max, k), dtype=torch.bool),
        "dense": torch.zeros((b, n_max, m_max, 2), dtype=batch["dense"][0].dtype),
        "dense_lengths": torch.zeros((b, n_max), dtype=torch.long),
    }
    for i in range(b):
        n = int(labels[i].shape[0])
        if batch["points"][i].shape[1:] != (num_points, 2) or batch["perms"][i].shape[1] != k:
            raise ValueError(f"batch['points'][{i}] / ['perms'][{i}]: expected (n, {num_points}, 2) / (n, {k}, "
                             f"{num_points}, 2) like sample 0, got {tuple(batch['points'][i].shape)} / "
                             f"{tuple(batch['perms'][i].shape)}")
        out["labels"][i, :n] = labels[i]
        out["mask"][i, :n] = True
        out["points"][i, :n] = batch["points"][i]
        out["perms"][i, :n] = batch["perms"][i]
        out["perm_mask"][i, :n] = batch["perm_mask"][i]
        m = batch["dense"][i].shape[1]
        out["dense"][i, :n, :m] = batch["dense"][i]
        out["dense_lengths"][i, :n] = batch["dense_lengths"][i]
    return out
