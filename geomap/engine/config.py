"""Training configs: YAML files plus ``--set key=value`` overrides, validated by type.

A config has five sections (see ``configs/*.yaml``):

- ``model``: ``preset`` (``tiny`` | ``maptr_tiny``) and any field of
  :class:`geomap.model.ModelConfig` to override (typed by the preset's value);
- ``data``: where frames come from (``synthetic``, ``av2`` = an Argoverse 2 log folder,
  ``json`` = a toolkit frames file such as ``geomap data nuscenes ... --out F.json`` writes,
  ``nuscenes`` / ``av2_sensor`` = real camera samples under ``data.dataroot``),
  how many, the input option
  (``raster`` = a noisy painted BEV map, ``lift`` = camera images lifted to BEV,
  ``camera`` = the camera images themselves, ``lidar`` = a synthetic LiDAR sweep, ``fusion`` =
  camera images and the sweep), the noise of the raster input and ``lidar``, overrides of
  :class:`geomap.bev.lidar_sim.LidarConfig` for the synthetic sweeps;
- ``train``: recipe (``maptr`` | ``mapvr``), steps, batch, optimiser, schedule, logging;
- ``eval``: post-processing and metrics of the periodic validation;
- top level: ``name``, ``seed``, ``device``, ``out_dir`` and ``classes`` (``None``: MapTR's
  three classes; or ``{id: [name, "line"|"polygon"]}`` for extended tables).

Every key is checked: an unknown key names the section and lists the valid keys, a value of
the wrong type names the key, the expected type and the value received.

Example:
    >>> cfg = TrainConfig.from_dict({"train": {"steps": 10}}, overrides=["train.lr=1e-3"])
    >>> cfg.train.steps, cfg.train.lr
    (10, 0.001)
    >>> TrainConfig.from_dict({}, overrides=["train.stepz=3"])
    Traceback (most recent call last):
    ...
    ValueError: train.stepz: unknown key; valid keys of 'train': ...
"""
from __future__ import annotations

import copy
import math
import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

import yaml

__all__ = [
    "DataConfig",
    "TrainSection",
    "EvalConfig",
    "NoiseConfig",
    "TrainConfig",
    "load_config",
    "parse_override",
]


@dataclass
class NoiseConfig:
    """Corruptions of the painted BEV-raster input (so that it is not the answer itself).

    ``dropout``: probability to drop a whole element; ``jitter_m``: std of a per-element
    rigid shift (metres); ``point_noise_m``: std of per-vertex noise; ``truncate``: probability
    to keep only a random part of a line; ``clutter``: mean number of false line fragments;
    ``blur_px``: Gaussian blur sigma in pixels; ``pixel_noise``: std of additive noise.
    """

    dropout: float = 0.15
    jitter_m: float = 0.4
    point_noise_m: float = 0.15
    truncate: float = 0.2
    clutter: float = 2.0
    blur_px: float = 1.0
    pixel_noise: float = 0.05


@dataclass
class DataConfig:
    """Where frames come from and what the network sees."""

    source: Literal["synthetic", "av2", "json", "nuscenes", "av2_sensor"] = "synthetic"
    av2_log: Optional[str] = None
    # real camera samples (source nuscenes | av2_sensor): the nuScenes root or an AV2 sensor log
    dataroot: Optional[str] = None
    version: str = "v1.0-mini"  # nuScenes table folder
    av2_virtual: int = 64
    train_json: Optional[str] = None
    val_json: Optional[str] = None
    train_frames: int = 256
    val_frames: int = 32
    val_source: Literal["synthetic", "av2", "json", "nuscenes", "av2_sensor"] = "synthetic"
    input: Literal["raster", "lift", "camera", "lidar", "fusion"] = "raster"
    x_range: tuple[float, float] = (-15.0, 15.0)
    y_range: tuple[float, float] = (-30.0, 30.0)
    input_size: tuple[int, int] = (128, 64)
    image_size: tuple[int, int] = (96, 160)
    image_scale: tuple[float, float] = (1.0, 1.0)  # camera: training resize range (intrinsics follow)
    rig_jitter: tuple[float, float] = (0.0, 0.0)  # camera/lift: per-sample body pitch/roll (deg), height (m)
    relief: float = 0.0  # camera/lift: strength of the non-flat synthetic ground (0: flat)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    workers: int = 0
    lidar: dict = field(default_factory=dict)  # LidarConfig overrides (lidar and fusion inputs)


@dataclass
class TrainSection:
    """Optimisation, schedule and logging."""

    recipe: Literal["maptr", "mapvr"] = "mapvr"
    steps: int = 200
    batch_size: int = 2
    lr: float = 6e-4
    backbone_lr_mult: float = 0.1
    weight_decay: float = 0.01
    grad_clip: float = 35.0
    warmup_steps: int = 20
    warmup_ratio: float = 1.0 / 3.0
    min_lr_ratio: float = 1e-3
    amp: bool = True
    val_every: int = 100
    ckpt_every: int = 100
    max_bad_steps: int = 20
    cpu_allocator: Literal["retain", "system"] = "retain"


@dataclass
class EvalConfig:
    """Post-processing (MapTR's: sigmoid, top-k over queries x classes) and metrics."""

    max_det: int = 50
    score_threshold: float = 0.0
    metrics: list[str] = field(default_factory=lambda: ["raster", "chamfer"])
    workers: int = 1


_MODEL_PRESETS = ("tiny", "maptr_tiny")


@dataclass
class TrainConfig:
    """A whole training run; build it with :meth:`from_dict` or :func:`load_config`."""

    name: str = "run"
    seed: int = 0
    device: str = "auto"
    out_dir: str = "runs/run"
    classes: Optional[dict] = None
    model: dict = field(default_factory=lambda: {"preset": "tiny"})
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainSection = field(default_factory=TrainSection)
    eval: EvalConfig = field(default_factory=EvalConfig)

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict | None, overrides: list[str] | tuple[str, ...] = ()) -> "TrainConfig":
        """Build a validated config from a (YAML) dict and ``key=value`` overrides.

        Args:
            d: nested dict as read from YAML; missing keys take their defaults.
            overrides: strings ``"section.key=value"`` (value parsed as YAML), applied in order.

        Returns:
            The validated :class:`TrainConfig`.

        Example:
            >>> TrainConfig.from_dict({"model": {"preset": "tiny"}}).model["preset"]
            'tiny'
        """
        if d is None:
            d = {}
        if not isinstance(d, dict):
            raise TypeError(f"config: expected a mapping at the top level, got {type(d).__name__}")
        d = copy.deepcopy(d)
        for item in overrides:
            key, value = parse_override(item)
            _set_path(d, key, value)
        cfg = _build(cls, d, "")
        cfg.validate()
        return cfg

    def to_dict(self) -> dict:
        """Plain nested dict (YAML/JSON-serialisable); inverse of :meth:`from_dict`."""
        d = dataclasses.asdict(self)
        for k in ("x_range", "y_range", "input_size", "image_size", "image_scale", "rig_jitter"):
            d["data"][k] = list(d["data"][k])
        return d

    # -- checks across fields ----------------------------------------------------------
    def validate(self) -> None:
        """Check cross-field constraints; raises ``ValueError`` naming the key."""
        for k, v in _numbers(self.to_dict()):
            if not math.isfinite(v):
                raise ValueError(f"{k}: expected a finite number, got {v}")
        preset = self.model.get("preset", "tiny")
        if preset not in _MODEL_PRESETS:
            raise ValueError(f"model.preset: expected one of {list(_MODEL_PRESETS)}, got {preset!r}")
        positive_int = {"train.steps": self.train.steps, "train.batch_size": self.train.batch_size,
                        "train.val_every": self.train.val_every,
                        "train.ckpt_every": self.train.ckpt_every, "data.train_frames": self.data.train_frames,
                        "data.val_frames": self.data.val_frames, "eval.max_det": self.eval.max_det,
                        "train.max_bad_steps": self.train.max_bad_steps}
        for k, v in positive_int.items():
            if v <= 0:
                raise ValueError(f"{k}: expected an integer > 0, got {v}")
        for k, v in {"train.warmup_steps": self.train.warmup_steps, "data.workers": self.data.workers,
                     "data.av2_virtual": self.data.av2_virtual}.items():
            if v < 0:
                raise ValueError(f"{k}: expected an integer >= 0, got {v}")
        for k, v in {"train.lr": self.train.lr, "train.grad_clip": self.train.grad_clip}.items():
            if not v > 0:
                raise ValueError(f"{k}: expected a value > 0, got {v}")
        for k, v in {"train.backbone_lr_mult": self.train.backbone_lr_mult,
                     "train.weight_decay": self.train.weight_decay}.items():
            if v < 0:
                raise ValueError(f"{k}: expected a value >= 0, got {v}")
        for k, v in {"train.warmup_ratio": self.train.warmup_ratio, "train.min_lr_ratio": self.train.min_lr_ratio,
                     "data.noise.dropout": self.data.noise.dropout,
                     "data.noise.truncate": self.data.noise.truncate}.items():
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{k}: expected a value in [0, 1], got {v}")
        for k, v in dataclasses.asdict(self.data.noise).items():
            if v < 0:
                raise ValueError(f"data.noise.{k}: expected a value >= 0, got {v}")
        for k in ("input_size", "image_size"):
            if min(getattr(self.data, k)) <= 0:
                raise ValueError(f"data.{k}: expected positive (H, W), got {getattr(self.data, k)}")
        for k in ("x_range", "y_range"):
            lo, hi = getattr(self.data, k)
            if not lo < hi:
                raise ValueError(f"data.{k}: expected (min, max) with min < max, got {(lo, hi)}")
        bad = [m for m in self.eval.metrics if m not in ("raster", "chamfer")]
        if bad or not self.eval.metrics:
            raise ValueError(f"eval.metrics: expected a non-empty list of 'raster'/'chamfer', got {self.eval.metrics}")
        if "av2" in (self.data.source, self.data.val_source) and not self.data.av2_log:
            raise ValueError("data.av2_log: required when data.source or data.val_source is 'av2', got None")
        if {"nuscenes", "av2_sensor"} & {self.data.source, self.data.val_source} and not self.data.dataroot:
            raise ValueError("data.dataroot: required when data.source or data.val_source is 'nuscenes' or "
                             "'av2_sensor' (the nuScenes root or an Argoverse 2 sensor log), got None")
        if self.data.source == "json" and not self.data.train_json:
            raise ValueError("data.train_json: required when data.source is 'json' (a toolkit frames JSON), got None")
        if self.data.val_source == "json" and not self.data.val_json:
            raise ValueError("data.val_json: required when data.val_source is 'json' (a toolkit frames JSON), got None")
        self.class_table()  # raises on a malformed table
        self.lidar_config()  # raises on an unknown or ill-typed LiDAR key
        if self.device not in ("auto", "cpu") and not self.device.startswith("cuda"):
            raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda[:i]', got {self.device!r}")

    # -- derived objects ---------------------------------------------------------------
    def model_config(self):
        """The :class:`geomap.model.ModelConfig`: the preset with the ``model`` overrides.

        The input option follows ``data.input`` (``raster``/``lift`` -> ``"bev"``,
        ``camera``, ``lidar``, ``fusion`` -> the same name); override keys are typed by the
        preset's values.
        """
        from geomap.model import ModelConfig

        over = dict(self.model)
        preset = over.pop("preset", "tiny")
        base = (ModelConfig.tiny() if preset == "tiny" else ModelConfig.maptr_tiny()).to_dict()
        for k, v in over.items():
            if k not in base:
                raise ValueError(f"model.{k}: unknown key; valid keys of 'model': {['preset'] + sorted(base)}")
            base[k] = _coerce_like(v, base[k], f"model.{k}")
        if "num_classes" in base:  # the class table decides the classifier width
            n = len(self.class_table())
            if "num_classes" in over and over["num_classes"] != n:
                raise ValueError(f"model.num_classes: {over['num_classes']} does not match the {n} classes of "
                                 f"the class table; set classes instead")
            base["num_classes"] = n
        for k in ("x_range", "y_range"):  # one range for data, model and metrics
            if k in base:
                if k in over and tuple(base[k]) != tuple(getattr(self.data, k)):
                    raise ValueError(f"model.{k}: {list(base[k])} does not match data.{k}="
                                     f"{list(getattr(self.data, k))}; set data.{k} instead")
                base[k] = tuple(getattr(self.data, k))
        if "input" in base:
            want = self.data.input if self.data.input in ("camera", "lidar", "fusion") else "bev"
            if "input" in over and over["input"] != want:
                raise ValueError(f"model.input: {over['input']!r} does not match data.input={self.data.input!r} "
                                 f"(expected {want!r})")
            base["input"] = want
        return ModelConfig.from_dict(base)

    def lidar_config(self):
        """The synthetic LiDAR: :class:`geomap.bev.lidar_sim.LidarConfig` with ``data.lidar``'s
        overrides (typed by the defaults)."""
        from geomap.bev.lidar_sim import LidarConfig

        base = dataclasses.asdict(LidarConfig())
        over = {}
        for k, v in self.data.lidar.items():
            if k not in base:
                raise ValueError(f"data.lidar.{k}: unknown key; valid keys of 'data.lidar': {sorted(base)}")
            over[k] = _coerce_like(v, base[k], f"data.lidar.{k}") if base[k] is not None else v
        try:
            return LidarConfig(**over)
        except (TypeError, ValueError) as e:
            raise ValueError(f"data.lidar: {e}") from None

    def class_table(self):
        """The :class:`geomap.classes.ClassTable` (``classes``: ``None`` = the MapTR default,
        or ``{id: [name, "line"|"polygon"]}``)."""
        from geomap.classes import ClassTable

        try:
            return ClassTable.from_config(self.classes)
        except (TypeError, ValueError) as e:
            raise ValueError(f"classes: {e}") from None

    def canvas(self):
        """The input canvas (``data.x_range``, ``data.y_range`` at ``data.input_size``)."""
        from geomap.render import Canvas

        h, w = self.data.input_size
        return Canvas(tuple(self.data.x_range), tuple(self.data.y_range), h, w)

    def resolved_device(self):
        """``torch.device``: ``auto`` is CUDA when available, else CPU."""
        import torch

        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device: {self.device!r} requested but CUDA is not available")
        return torch.device(self.device)


def _numbers(d, prefix=""):
    """``(dotted key, value)`` of every float in a nested dict/list config."""
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, (list, tuple)) else ()
    for k, v in items:
        key = f"{prefix}.{k}" if isinstance(d, dict) and prefix else (f"{prefix}[{k}]" if prefix else str(k))
        if isinstance(v, float):
            yield key, v
        elif isinstance(v, (dict, list, tuple)):
            yield from _numbers(v, key)


def load_config(path, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Read a YAML config file and apply ``key=value`` overrides.

    Args:
        path: the YAML file.
        overrides: ``"section.key=value"`` strings.

    Returns:
        The validated :class:`TrainConfig`.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "c.yaml")
        >>> _ = open(p, "w").write("train:\\n  steps: 5\\n")
        >>> load_config(p, ["train.batch_size=1"]).train.batch_size
        1
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config: no such file {str(path)!r}")
    from geomap._io import FileFormatError

    try:
        d = yaml.load(path.read_text(), Loader=_StrictLoader)
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise FileFormatError(f"config {str(path)!r}: invalid YAML: {' '.join(str(e).split())}") from None
    try:
        return TrainConfig.from_dict(d or {}, overrides)
    except (TypeError, ValueError) as e:
        keys = [str(o).split("=", 1)[0].strip() for o in overrides]
        if any(str(e).startswith((k + ":", k + "[", k + ".")) or str(e).startswith("--set") for k in keys):
            raise ValueError(str(e)) from None  # an override's value, not the file's
        raise FileFormatError(f"config {str(path)!r}: {e}") from None


class _StrictLoader(yaml.SafeLoader):
    """``yaml.safe_load`` that refuses a key given twice in one mapping (YAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        keys = [self.construct_object(k, deep=True) for k, _ in node.value]
        dup = next((k for i, k in enumerate(keys) if isinstance(k, (str, int, float)) and k in keys[:i]), None)
        if dup is not None:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {dup!r}", node.start_mark)
        return super().construct_mapping(node, deep=deep)


def parse_override(item: str) -> tuple[str, Any]:
    """Split ``"a.b=value"`` into ``("a.b", parsed value)``; the value is parsed as YAML.

    Example:
        >>> parse_override("train.lr=3e-4")
        ('train.lr', 0.0003)
        >>> parse_override("data.input_size=[64, 32]")
        ('data.input_size', [64, 32])
    """
    if not isinstance(item, str) or "=" not in item:
        raise ValueError(f"--set: expected key=value (e.g. train.lr=3e-4), got {item!r}")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ValueError(f"--set: expected a dotted key like train.lr, got {key!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    # YAML 1.1 reads "3e-4" as a string; accept plain floats written that way.
    if isinstance(value, str):
        try:
            value = float(value) if any(c in value for c in ".eE") else value
        except ValueError:
            pass
    return key, value


# -- internals ---------------------------------------------------------------------------
def _set_path(d: dict, key: str, value) -> None:
    parts = key.split(".")
    cur = d
    for i, p in enumerate(parts[:-1]):
        nxt = cur.get(p)
        if nxt is None:
            nxt = cur[p] = {}
        if not isinstance(nxt, dict):
            raise ValueError(f"--set {key}: {'.'.join(parts[:i + 1])} is not a section")
        cur = nxt
    cur[parts[-1]] = value


def _build(cls, d, prefix: str):
    if not isinstance(d, dict):
        raise TypeError(f"{prefix.rstrip('.') or 'config'}: expected a mapping, got {type(d).__name__} {d!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for k, v in d.items():
        if k not in names:
            section = prefix.rstrip(".") or "config"
            raise ValueError(f"{prefix}{k}: unknown key; valid keys of '{section}': {names}")
        kwargs[k] = _coerce(v, hints[k], f"{prefix}{k}")
    return cls(**kwargs)


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value, tp, key: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key + ".")
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except (TypeError, ValueError) as e:
                errors.append(str(e))
        raise TypeError(errors[0] if errors else f"{key}: unexpected value {value!r}")
    if origin is Literal:
        if value not in args:
            raise ValueError(f"{key}: expected one of {list(args)}, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise TypeError(f"{key}: expected a bool (true/false), got {type(value).__name__} {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise TypeError(f"{key}: expected an int, got {type(value).__name__} {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{key}: expected a float, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise TypeError(f"{key}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise TypeError(f"{key}: expected a list of {len(args)} values {_type_name(tp)}, got {value!r}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise TypeError(f"{key}: expected a list, got {type(value).__name__} {value!r}")
        return [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise TypeError(f"{key}: expected a mapping, got {type(value).__name__} {value!r}")
        return dict(value)
    return value  # pragma: no cover - no other field types are declared


def _coerce_like(value, like, key: str):
    """Type ``value`` like the preset's ``like`` (used for the free-form ``model`` section)."""
    if like is None:
        return value
    if isinstance(like, dict):  # a sub-config (model.backbone, model.lifting): merged key by key
        if not isinstance(value, dict):
            raise TypeError(f"{key}: expected a mapping with keys of {sorted(like)}, got {value!r}")
        unknown = sorted(set(value) - set(like))
        if unknown:
            raise ValueError(f"{key}: unknown key(s) {unknown}; valid keys: {sorted(like)}")
        return {**like, **{k: _coerce_like(v, like[k], f"{key}.{k}") for k, v in value.items()}}
    if isinstance(like, bool):
        return _coerce(value, bool, key)
    if isinstance(like, int):
        return _coerce(value, int, key)
    if isinstance(like, float):
        return _coerce(value, float, key)
    if isinstance(like, str):
        return _coerce(value, str, key)
    if isinstance(like, (list, tuple)):
        if not isinstance(value, (list, tuple)) or (len(value) != len(like) and not like):
            raise TypeError(f"{key}: expected a list of {len(like)} values like {list(like)}, got {value!r}")
        # another length (e.g. lifting.heights): typed like the first item; ModelConfig checks the length
        likes = like if len(value) == len(like) else [like[0]] * len(value)
        out = [_coerce_like(v, l, f"{key}[{i}]") for i, (v, l) in enumerate(zip(value, likes))]
        return type(like)(out)
    return value
