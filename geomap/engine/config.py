"""Training configs: structured (OmegaConf) dataclasses, YAML files and ``--set`` overrides.

A config has six sections (see ``configs/*.yaml``), each a dataclass, nested all the way down:

- ``model``: ``preset`` (``tiny`` | ``maptr_tiny``) and any field of
  :class:`geomap.model.ModelConfig` to override (``null``: the preset's value); the BEV range,
  the input option and the number of classes are not set here: they follow ``data.x_range``,
  ``data.y_range``, ``data.input`` and ``classes`` (one place each);
- ``recipe``: ``name`` (``maptr`` | ``mapvr``) and any field of :class:`geomap.model.Recipe`
  to override (``null``: the named recipe's value), e.g. ``--set recipe.line_grad=public``;
- ``data``: where frames come from (``synthetic``, ``av2`` = an Argoverse 2 log folder,
  ``json`` = a toolkit frames file such as ``geomap data nuscenes ... --out F.json`` writes,
  ``nuscenes`` / ``av2_sensor`` = real camera samples under ``data.dataroot``), how many, the
  BEV range, the input option (``raster`` = a noisy painted BEV map, ``lift`` = camera images
  lifted to BEV, ``camera`` = the camera images themselves, ``lidar`` = a synthetic LiDAR sweep,
  ``fusion`` = camera images and the sweep), the noise of the raster input, overrides of
  :class:`geomap.sim.LidarConfig` for the synthetic sweeps (``data.lidar``) and the
  polygon permutation variants (``perm_pattern``);
- ``train``: steps, batch, optimiser, schedule, logging;
- ``eval``: post-processing and metrics of the periodic validation;
- top level: ``name``, ``seed``, ``device``, ``out_dir`` and ``classes`` (``None``: MapTR's
  three classes; or ``{id: [name, "line"|"polygon"]}`` for extended tables).

OmegaConf merges the YAML and the overrides into the schema (:class:`TrainConfig`): an unknown
key or a value of the wrong type is an error naming the key's path; ranges and cross-field
constraints are checked afterwards. ``train.recipe`` (the earlier spelling) is read as
``recipe.name``.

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

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional

import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from geomap.sim import LidarConfig
from geomap.sim import Appearance
from geomap.model.config import ModelConfig
from geomap.model.recipes import Recipe, get_recipe

MIN_INPUT_SIDE = 16
"""The smallest side of ``data.input_size`` (the BEV raster the model reads and validation scores)."""
MAX_SIDE = 8192
"""The largest side of ``data.input_size`` and ``data.image_size`` (pixels)."""

__all__ = [
    "MIN_INPUT_SIDE",
    "MAX_SIDE",
    "DataConfig",
    "TrainSection",
    "EvalConfig",
    "NoiseConfig",
    "ModelSection",
    "RecipeSection",
    "TrainConfig",
    "load_config",
    "parse_override",
]


def _num(default, *, gt=None, ge=None, le=None):
    """A dataclass field with a range, checked by :meth:`TrainConfig.validate`."""
    return field(default=default, metadata={"gt": gt, "ge": ge, "le": le})


@dataclass
class NoiseConfig:
    """Corruptions of the painted BEV-raster input (so that it is not the answer itself).

    ``dropout``: probability to drop a whole element; ``jitter_m``: std of a per-element
    rigid shift (metres); ``point_noise_m``: std of per-vertex noise; ``truncate``: probability
    to keep only a random part of a line; ``clutter``: mean number of false line fragments;
    ``blur_px``: Gaussian blur sigma in pixels; ``pixel_noise``: std of additive noise.
    """

    dropout: float = _num(0.15, ge=0.0, le=1.0)
    jitter_m: float = _num(0.4, ge=0.0)
    point_noise_m: float = _num(0.15, ge=0.0)
    truncate: float = _num(0.2, ge=0.0, le=1.0)
    clutter: float = _num(2.0, ge=0.0)
    blur_px: float = _num(1.0, ge=0.0)
    pixel_noise: float = _num(0.05, ge=0.0)


# keys set elsewhere, one place each
_DERIVED_MODEL = {"x_range": "data.x_range", "y_range": "data.y_range", "input": "data.input",
                  "num_classes": "classes"}


def _override_section(name: str, source, first: tuple | None = None, exclude=()):
    """A dataclass with ``first`` then every field of ``source`` as ``Optional`` (``None``: keep)."""
    hints = {k: (Dict[str, Any] if dataclasses.is_dataclass(t) else t)  # sub-configs: merged key by key
             for k, t in typing.get_type_hints(source).items()}
    rest = [(f.name, Optional[hints[f.name]], None) for f in dataclasses.fields(source)
            if f.name not in exclude and (first is None or f.name != first[0])]
    cls = dataclasses.make_dataclass(name, ([first] if first else []) + rest)
    cls.__module__ = __name__
    return cls


LidarSection = _override_section("LidarSection", LidarConfig)
LidarSection.__doc__ = """``data.lidar``: :class:`geomap.sim.LidarConfig` fields to override."""
AppearanceSection = _override_section("AppearanceSection", Appearance)
AppearanceSection.__doc__ = """``data.appearance``: :class:`geomap.sim.Appearance` fields (the synthetic
camera world: poles, facades, vegetation, lighting, fog, wet road, texture; all off by default)."""


@dataclass
class DataConfig:
    """Where frames come from, the BEV range (the one place for it) and what the network sees.

    ``perm_pattern``: the permutation-equivalent variants of a polygon ground truth: ``v2``
    (MapTR's configs: shifts of the original ring vertices, resampled; at most ``N - 1``),
    ``v3`` (``v2`` and the reversed ring), ``resampled`` (cyclic shifts of the resampled ring,
    ``N - 1``) or ``resampled_both`` (and their reverses).
    """

    source: Literal["synthetic", "av2", "json", "nuscenes", "av2_sensor"] = "synthetic"
    av2_log: Optional[str] = None
    # real camera samples (source nuscenes | av2_sensor): the nuScenes root or an AV2 sensor log
    dataroot: Optional[str] = None
    version: str = "v1.0-mini"  # nuScenes table folder
    lidar_sweeps: int = _num(1, ge=0, le=64)  # nuscenes lidar/fusion: LIDAR_TOP sweeps accumulated per sample
    av2_virtual: int = _num(64, ge=0, le=1_000_000)
    train_json: Optional[str] = None
    val_json: Optional[str] = None
    train_frames: int = _num(256, gt=0, le=10_000_000)
    val_frames: int = _num(32, gt=0, le=1_000_000)
    val_source: Literal["synthetic", "av2", "json", "nuscenes", "av2_sensor"] = "synthetic"
    input: Literal["raster", "lift", "camera", "lidar", "fusion"] = "raster"
    x_range: tuple[float, float] = (-15.0, 15.0)
    y_range: tuple[float, float] = (-30.0, 30.0)
    input_size: tuple[int, int] = (128, 64)
    image_size: tuple[int, int] = (96, 160)
    image_scale: tuple[float, float] = (1.0, 1.0)  # camera: training resize range (intrinsics follow)
    rig_jitter: tuple[float, float] = (0.0, 0.0)  # camera/lift: per-sample body pitch/roll (deg), height (m)
    relief: float = 0.0  # camera/lift/lidar/fusion: strength of the non-flat synthetic ground (0: flat)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    perm_pattern: Literal["v2", "v3", "resampled", "resampled_both"] = "v2"
    workers: int = _num(0, ge=0, le=256)
    # a folder of `geomap data render` (synthetic camera / lidar / fusion / lift inputs rendered once):
    # the training inputs are read from it instead of being rendered at each step
    rendered: Optional[str] = None
    lidar: LidarSection = field(default_factory=LidarSection)  # LidarConfig overrides (lidar, fusion inputs)
    appearance: AppearanceSection = field(default_factory=AppearanceSection)  # camera/lift: the synthetic world


@dataclass
class TrainSection:
    """Optimisation, schedule and logging."""

    steps: int = _num(200, gt=0)
    batch_size: int = _num(2, gt=0, le=4096)
    lr: float = _num(6e-4, gt=0.0)
    backbone_lr_mult: float = _num(0.1, ge=0.0)
    weight_decay: float = _num(0.01, ge=0.0)
    grad_clip: float = _num(35.0, gt=0.0)
    warmup_steps: int = _num(20, ge=0)
    warmup_ratio: float = _num(1.0 / 3.0, ge=0.0, le=1.0)
    min_lr_ratio: float = _num(1e-3, ge=0.0, le=1.0)
    # the cosine reaches min_lr_ratio at this fraction of `steps`, then the rate stays there (1.0: at
    # `steps`, MapTR's schedule; < 1 leaves a tail at the floor whose validation curve shows that the
    # schedule has run its course)
    decay_frac: float = _num(1.0, gt=0.0, le=1.0)
    amp: bool = True
    val_every: int = _num(100, gt=0)
    ckpt_every: int = _num(100, gt=0)
    max_bad_steps: int = _num(20, gt=0)
    cpu_allocator: Literal["retain", "system"] = "retain"
    # the dense warm-up: for the first N steps only the dense terms train (recipe.seg_weight,
    # pv_seg_weight, depth_weight; the decoder's terms are skipped, its parameters get no gradient)
    dense_warmup_steps: int = _num(0, ge=0)


@dataclass
class EvalConfig:
    """Post-processing (MapTR's: sigmoid, top-k over queries x classes) and metrics."""

    max_det: int = _num(50, gt=0, le=10_000)
    score_threshold: float = _num(0.0, ge=0.0, le=1.0)
    metrics: List[Literal["raster", "chamfer"]] = field(default_factory=lambda: ["raster", "chamfer"])
    workers: int = _num(1, gt=0, le=256)


ModelSection = _override_section("ModelSection", ModelConfig,
                                 ("preset", Literal["tiny", "maptr_tiny"], "tiny"), tuple(_DERIVED_MODEL))
ModelSection.__doc__ = """``model``: a preset and :class:`geomap.model.ModelConfig` fields to override."""
RecipeSection = _override_section("RecipeSection", Recipe, ("name", Literal["maptr", "mapvr"], "mapvr"))
RecipeSection.__doc__ = """``recipe``: a named recipe and :class:`geomap.model.Recipe` fields to override."""


@dataclass
class TrainConfig:
    """A whole training run; build it with :meth:`from_dict` or :func:`load_config`."""

    name: str = "run"
    seed: int = 0
    device: str = "auto"
    out_dir: str = "runs/run"
    classes: Optional[Dict[Any, Any]] = None
    model: ModelSection = field(default_factory=ModelSection)
    recipe: RecipeSection = field(default_factory=RecipeSection)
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
            >>> TrainConfig.from_dict({"model": {"preset": "tiny"}}).model.preset
            'tiny'
            >>> TrainConfig.from_dict({}, ["recipe.name=maptr", "recipe.l1_weight=2"]).make_recipe().l1_weight
            2.0
        """
        if d is None:
            d = {}
        if isinstance(d, DictConfig):
            d = OmegaConf.to_container(d)
        if not isinstance(d, dict):
            raise TypeError(f"config: expected a mapping at the top level, got {type(d).__name__}")
        cfg = _merge(OmegaConf.structured(cls), _legacy(d))
        for item in overrides:
            key, value = parse_override(item)
            key = "recipe.name" if key == "train.recipe" else key
            cfg = _merge(cfg, _from_dotlist(key, item))
        out = OmegaConf.to_object(cfg)
        out.validate()
        return out

    def to_dict(self) -> dict:
        """Plain nested dict (YAML/JSON-serialisable; the override fields of ``model``,
        ``recipe`` and ``data.lidar`` left at ``None`` omitted); inverse of :meth:`from_dict`."""
        d = _plain(OmegaConf.to_container(OmegaConf.structured(self)))
        for part in (d["model"], d["recipe"], d["data"]["lidar"]):
            for f in [f for f, v in part.items() if v is None]:
                del part[f]
        return d

    # -- checks across fields ----------------------------------------------------------
    def validate(self) -> None:
        """Check ranges and cross-field constraints; raises ``ValueError`` naming the key."""
        for k, v in _numbers(self.to_dict()):
            if not math.isfinite(v):
                raise ValueError(f"{k}: expected a finite number, got {v}")
        for path, section in (("data", self.data), ("data.noise", self.data.noise), ("train", self.train),
                              ("eval", self.eval)):
            _check_ranges(section, path)
        self._check_sizes()
        for k in ("x_range", "y_range"):
            lo, hi = getattr(self.data, k)
            if not lo < hi:
                raise ValueError(f"data.{k}: expected (min, max) with min < max, got {(lo, hi)}")
        if self.train.decay_frac < 1.0 and self.train.warmup_steps >= self.train.decay_frac * self.train.steps:
            raise ValueError(f"train.decay_frac: the cosine must end after the warm-up, got decay_frac "
                             f"{self.train.decay_frac} x steps {self.train.steps} <= warmup_steps "
                             f"{self.train.warmup_steps}")
        if not self.eval.metrics:
            raise ValueError(f"eval.metrics: expected a non-empty list of 'raster'/'chamfer', got {self.eval.metrics}")
        if "av2" in (self.data.source, self.data.val_source) and not self.data.av2_log:
            raise ValueError("data.av2_log: required when data.source or data.val_source is 'av2', got None")
        if {"nuscenes", "av2_sensor"} & {self.data.source, self.data.val_source} and not self.data.dataroot:
            raise ValueError("data.dataroot: required when data.source or data.val_source is 'nuscenes' or "
                             "'av2_sensor' (the nuScenes root or an Argoverse 2 sensor log), got None")
        if self.data.rendered is not None and (self.data.source != "synthetic" or self.data.input == "raster"):
            raise ValueError(f"data.rendered: reads rendered synthetic sensor inputs, so needs data.source "
                             f"'synthetic' and data.input 'lift', 'camera', 'lidar' or 'fusion'; got source "
                             f"{self.data.source!r}, input {self.data.input!r}")
        if self.data.source == "json" and not self.data.train_json:
            raise ValueError("data.train_json: required when data.source is 'json' (a toolkit frames JSON), got None")
        if self.data.val_source == "json" and not self.data.val_json:
            raise ValueError("data.val_json: required when data.val_source is 'json' (a toolkit frames JSON), got None")
        if self.device not in ("auto", "cpu") and not self.device.startswith("cuda"):
            raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda[:i]', got {self.device!r}")
        self.class_table()  # each raises ValueError naming the key on a bad value
        self.lidar_config()
        self._check_dense(self.model_config(), self.make_recipe())

    def _check_dense(self, model, recipe) -> None:
        """A dense loss needs its head; the dense warm-up needs a dense loss."""
        for weight, head in (("seg_weight", "aux_seg"), ("pv_seg_weight", "aux_pv"), ("depth_weight", "aux_depth")):
            if getattr(recipe, weight) > 0 and not getattr(model, head):
                raise ValueError(f"recipe.{weight}: {getattr(recipe, weight)} > 0 needs the head it trains "
                                 f"(model.{head}=true), got model.{head}=false")
        if recipe.height_weight > 0 and getattr(getattr(model, "lifting", None), "pixel_surface", None) != "learned":
            raise ValueError(f"recipe.height_weight: {recipe.height_weight} > 0 trains the predicted ground height "
                             f"(model.lifting.pixel_surface=learned), got model.lifting.pixel_surface="
                             f"{getattr(getattr(model, 'lifting', None), 'pixel_surface', None)}")
        if self.train.dense_warmup_steps > 0 and not (recipe.seg_weight or recipe.pv_seg_weight or recipe.depth_weight):
            raise ValueError(f"train.dense_warmup_steps: {self.train.dense_warmup_steps} > 0 trains the dense terms "
                             f"alone, but recipe.seg_weight, pv_seg_weight and depth_weight are all 0")
        if recipe.height_weight > 0 and self.data.source != "synthetic":
            import warnings

            warnings.warn(f"recipe.height_weight: data.source {self.data.source!r} has no known ground; its samples' "
                          f"ground_height is 0 (the flat ground), which the height loss then trains towards", stacklevel=2)
        if (recipe.pv_seg_weight > 0 or recipe.depth_weight > 0) and self.data.source != "synthetic":
            import warnings

            warnings.warn(f"recipe.pv_seg_weight / depth_weight: data.source {self.data.source!r} has no rendered "
                          f"PV truth; its samples' truth is projected with their calibration (the map on the flat "
                          f"ground, no occlusion; depth only where their LiDAR sweep lands)", stacklevel=2)

    def _check_sizes(self) -> None:
        """Sizes the model's strides can use, and at most :data:`MAX_SIDE` pixels a side."""
        stride = self.model_config().backbone.neck_stride if self.data.input in ("camera", "fusion", "lift") else 1
        for k, low, why in (("input_size", MIN_INPUT_SIDE, "the BEV stem's stride 4 and the validation metrics' "
                                                           "raster need at least this"),
                            ("image_size", max(stride, 1), f"the image features are read at stride {stride} "
                                                           f"(model.backbone.neck_stride)")):
            h, w = getattr(self.data, k)
            if min(h, w) < low or max(h, w) > MAX_SIDE:
                raise ValueError(f"data.{k}: expected (H, W) with each side in [{low}, {MAX_SIDE}] ({why}), "
                                 f"got {(h, w)}")
        lo, hi = self.data.image_scale
        if not 0 < lo <= hi <= 8:
            raise ValueError(f"data.image_scale: expected (min, max) with 0 < min <= max <= 8, got {(lo, hi)}")

    # -- derived objects ---------------------------------------------------------------
    def model_config(self) -> ModelConfig:
        """The :class:`geomap.model.ModelConfig`: the preset with the ``model`` overrides, the
        BEV range of ``data``, the input of ``data.input`` (``raster``/``lift`` -> ``"bev"``,
        ``camera``, ``lidar``, ``fusion`` -> the same name) and the classifier width of the class
        table.

        Example:
            >>> TrainConfig.from_dict({}, ["data.x_range=[-10, 10]"]).model_config().x_range
            (-10.0, 10.0)
        """
        over = _set_fields(self.model, "preset")
        preset = ModelConfig.tiny() if self.model.preset == "tiny" else ModelConfig.maptr_tiny()
        for k, v in over.items():  # a sub-config (model.backbone, model.lifting): merged key by key
            if isinstance(v, dict):
                base = getattr(preset, k).to_dict()
                unknown = sorted(set(v) - set(base))
                if unknown:
                    raise ValueError(f"model.{k}: unknown key(s) {unknown}; valid keys: {sorted(base)}")
                over[k] = {**base, **v}
        derived = {"x_range": tuple(self.data.x_range), "y_range": tuple(self.data.y_range),
                   "input": self.data.input if self.data.input in ("camera", "lidar", "fusion") else "bev",
                   "num_classes": len(self.class_table())}
        try:
            return preset.replace(**over, **derived)
        except (TypeError, ValueError) as e:
            raise type(e)(f"model.{e}") from None

    def lidar_config(self) -> LidarConfig:
        """The synthetic LiDAR: :class:`geomap.sim.LidarConfig` with the fields set in
        ``data.lidar``.

        Example:
            >>> TrainConfig.from_dict({}, ["data.lidar.beams=16"]).lidar_config().beams
            16
        """
        try:
            return LidarConfig(**_set_fields(self.data.lidar))
        except (TypeError, ValueError) as e:
            raise ValueError(f"data.lidar: {e}") from None

    def appearance_config(self) -> Appearance:
        """The synthetic camera world: :class:`geomap.sim.Appearance` with the fields set in
        ``data.appearance``.

        Example:
            >>> TrainConfig.from_dict({}, ["data.appearance.fog=0.01"]).appearance_config().fog
            0.01
        """
        try:
            return Appearance(**_set_fields(self.data.appearance))
        except (TypeError, ValueError) as e:
            raise ValueError(f"data.appearance: {e}") from None

    def make_recipe(self) -> Recipe:
        """The :class:`geomap.model.Recipe`: ``recipe.name`` with the fields set in ``recipe``.

        Example:
            >>> TrainConfig.from_dict({}, ["recipe.line_grad=public"]).make_recipe().line_grad
            'public'
        """
        try:
            return get_recipe(self.recipe.name, **_set_fields(self.recipe, "name"))
        except (TypeError, ValueError) as e:
            raise type(e)(f"recipe.{e}") from None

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

    try:  # PyYAML's YAML 1.1 reads 3e-4 as a string; the schema's float fields convert it
        d = yaml.load(path.read_text(), Loader=_StrictLoader)
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise FileFormatError(f"config {str(path)!r}: invalid YAML: {' '.join(str(e).split())}") from None
    try:
        return TrainConfig.from_dict(d or {}, overrides)
    except (TypeError, ValueError) as e:
        keys = [str(o).split("=", 1)[0].strip() for o in overrides]
        keys += ["recipe.name" for k in keys if k == "train.recipe"]
        if any(str(e).startswith((k + ":", k + "[", k + ".")) or str(e).startswith("--set") for k in keys):
            raise ValueError(str(e)) from None  # an override's value, not the file's
        if overrides and _valid(d):  # the file alone is fine: the overrides made it wrong
            raise ValueError(f"{e} (the config file alone is valid; this comes from --set {', '.join(keys)})") from None
        raise FileFormatError(f"config {str(path)!r}: {e}") from None


def _valid(d) -> bool:
    try:
        TrainConfig.from_dict(d or {})
    except (TypeError, ValueError):
        return False
    return True


class _StrictLoader(yaml.SafeLoader):
    """``yaml.safe_load`` that refuses a key given twice in one mapping (YAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        keys = [self.construct_object(k, deep=True) for k, _ in node.value]
        dup = next((k for i, k in enumerate(keys) if isinstance(k, (str, int, float)) and k in keys[:i]), None)
        if dup is not None:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {dup!r}", node.start_mark)
        return super().construct_mapping(node, deep=deep)


def parse_override(item: str) -> tuple[str, Any]:
    """Split ``"a.b=value"`` into ``("a.b", parsed value)``; the value is parsed as OmegaConf
    parses a dotlist (YAML, with ``3e-4`` read as a float).

    Example:
        >>> parse_override("train.lr=3e-4")
        ('train.lr', 0.0003)
        >>> parse_override("data.input_size=[64, 32]")
        ('data.input_size', [64, 32])
    """
    if not isinstance(item, str) or "=" not in item:
        raise ValueError(f"--set: expected key=value (e.g. train.lr=3e-4), got {item!r}")
    key = item.split("=", 1)[0].strip()
    if not key or any(not part for part in key.split(".")):
        raise ValueError(f"--set: expected a dotted key like train.lr, got {key!r}")
    value = OmegaConf.select(_from_dotlist(key, item), key)
    return key, OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


# -- internals ---------------------------------------------------------------------------
def _from_dotlist(key: str, item: str):
    """``OmegaConf.from_dotlist`` of one override; a value YAML cannot parse is a ``ValueError``
    naming the option and the value."""
    raw = _dotlist_value(item)
    try:
        return OmegaConf.from_dotlist([f"{key}={raw}"])
    except (yaml.YAMLError, OmegaConfBaseException) as e:
        why = " ".join(str(e).split("\n")[0].split())
        raise ValueError(f"--set {key}: cannot read {raw!r} as a YAML value ({why}); in a flow mapping or list put "
                         f"a space after each ':' and ',' and quote the value for the shell, e.g. "
                         f"--set 'classes={{0: [divider, line]}}'") from None


def _dotlist_value(item: str) -> str:
    raw = item.split("=", 1)[1]
    return raw if raw.strip() else "''"


def _legacy(d: dict) -> dict:
    """The earlier spelling ``train.recipe`` read as ``recipe.name``."""
    train = d.get("train")
    if not isinstance(train, dict) or "recipe" not in train:
        return d
    d = {**d, "train": {k: v for k, v in train.items() if k != "recipe"}}
    recipe = d.get("recipe") or {}
    if not isinstance(recipe, dict):
        return d
    if recipe.get("name", train["recipe"]) != train["recipe"]:
        raise ValueError(f"train.recipe: {train['recipe']!r} contradicts recipe.name={recipe['name']!r}; "
                         f"set recipe.name only")
    d["recipe"] = {**recipe, "name": train["recipe"]}
    return d


def _merge(base, update):
    """``OmegaConf.merge`` with errors that name the key's path (ValueError / TypeError)."""
    try:
        return OmegaConf.merge(base, update)
    except OmegaConfBaseException as e:
        if OmegaConf.is_config(update):
            update = OmegaConf.to_container(update)
        key = getattr(e, "full_key", None) or _locate(base, update) or "config"
        raise _error(base, key, e, update) from None


def _locate(base, update, prefix: str = "") -> str | None:
    """The first leaf key of ``update`` that does not merge into ``base`` (for the message)."""
    if not isinstance(update, dict):
        return None
    for k, v in update.items():
        path = f"{prefix}{k}"
        node = {}
        for part in reversed(path.split(".")):
            node = {part: node} if node != {} else {part: v}
        try:
            OmegaConf.merge(base, node)
        except OmegaConfBaseException:
            return _locate(base, v, path + ".") or path
    return None


def _error(base, key: str, e: Exception, update) -> Exception:
    first = str(e).splitlines()[0]
    if "$VALUE" in first:  # an element of a list or tuple: say which value
        value = OmegaConf.select(OmegaConf.create(update), key) if isinstance(update, dict) else update
        value = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
        first = f"an element of {value!r} could not be converted to" + first.split("converted to")[-1]
    if isinstance(e, ConfigKeyError):
        parent, _, leaf = key.rpartition(".")
        if parent == "model" and leaf in _DERIVED_MODEL:
            return ValueError(f"{key}: not a model key; it follows {_DERIVED_MODEL[leaf]} (set it there)")
        node = OmegaConf.select(base, parent) if parent else base
        valid = list(node.keys()) if isinstance(node, DictConfig) else []
        return ValueError(f"{key}: unknown key; valid keys of '{parent or 'config'}': {valid}")
    if "Invalid value" in first and "expected one of" in first:
        return ValueError(f"{key}: {first}")
    return TypeError(f"{key}: {first}")


def _check_ranges(section, path: str) -> None:
    for f in dataclasses.fields(section):
        meta = f.metadata
        if not meta:
            continue
        v = getattr(section, f.name)
        what = "an integer" if isinstance(v, int) else "a value"
        if meta.get("le") is not None and not (v <= meta["le"] and (v > meta["gt"] if meta["ge"] is None else v >= meta["ge"])):
            low = f"[{meta['ge']:g}" if meta["ge"] is not None else f"({meta['gt']:g}"
            raise ValueError(f"{path}.{f.name}: expected {what} in {low}, {meta['le']:g}], got {v}")
        for op, ok in (("gt", lambda a, b: a > b), ("ge", lambda a, b: a >= b)):
            if meta.get(op) is not None and not ok(v, meta[op]):
                sign = ">" if op == "gt" else ">="
                raise ValueError(f"{path}.{f.name}: expected {what} {sign} {meta[op]:g}, got {v}")


def _set_fields(section, skip: str | None = None) -> dict:
    """The fields of an override section that are set (not ``None``), tuples for lists."""
    return {f.name: (tuple(v) if isinstance(v, list) else v) for f in dataclasses.fields(section)
            if f.name != skip and (v := getattr(section, f.name)) is not None}


def _numbers(d, prefix=""):
    """``(dotted key, value)`` of every float in a nested dict/list config."""
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, (list, tuple)) else ()
    for k, v in items:
        key = f"{prefix}.{k}" if isinstance(d, dict) and prefix else (f"{prefix}[{k}]" if prefix else str(k))
        if isinstance(v, float):
            yield key, v
        elif isinstance(v, (dict, list, tuple)):
            yield from _numbers(v, key)


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
