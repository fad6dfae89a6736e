"""Model inputs from map frames: the noisy BEV-raster option, the camera and LiDAR options.

Input options (``data.input`` of a config):

- ``raster``: a **noisy** rasterized map painted from the ground-truth elements, one channel
  per class (class id modulo 3): elements dropped, shifted, bent, truncated, false fragments
  added, blurred and noised (:func:`noisy_raster`), so that the network has to clean and
  vectorize it rather than copy it. Cheap: the CPU experiments use it.
- ``lift``: synthetic camera images (:func:`geomap.sim.render_views`) lifted back to the BEV
  plane (:func:`geomap.bev.lift_to_bev`): a (3, H, W) BEV image with the projection's blur and
  occlusions.
- ``camera``: the camera images with each sample's own intrinsics and camera-to-ego matrices,
  for the model's own camera -> BEV lifting. Optional: a non-flat synthetic ground (``relief``:
  grades, hills, crown; flat-ground lifting is then wrong), per-sample rig jitter (a body
  pitch / roll and height change: the images are rendered with, and the model receives, the
  jittered rig) and, for training, a random resize + crop of the images whose intrinsics
  follow (:func:`geomap.bev.resize_crop`).
- ``lidar``: a synthetic spinning-LiDAR sweep of the sample's scene
  (:func:`geomap.sim.simulate_sweep`: ground, curbs, the scene's vehicle boxes, poles, facades
  and vegetation on its ``relief``; brighter returns on paint), ``(N, 5)`` points ``(x, y, z,
  intensity, time_lag)`` per sample (:func:`geomap.data.lidar.model_points`; time lag 0 for a
  synthetic sweep), padded per batch with their counts ``num_points``.
- ``fusion``: the camera option's inputs and the ``lidar`` option's points of the same scene.

Each synthetic sample is one :class:`geomap.sim.Scene` (:meth:`InputBuilder.scene`), built once
and read by the cameras and the LiDAR.

Frames of real camera samples (nuScenes, Argoverse 2 sensor logs: :func:`sensor_frames`, or a
frames file of ``geomap data nuscenes|av2-sensor``) give the lift and camera options their own
images, preprocessed as MapTR, and their own calibration (:func:`sample_rig`) instead, and the
lidar and fusion options their own LiDAR sweep (nuScenes ``LIDAR_TOP`` with ``data.lidar_sweeps``
sweeps accumulated, Argoverse 2 ``sensors/lidar``) in the sample's ego frame.

Every sample is drawn from an explicit seed, so a training run is reproducible and a resumed
run sees exactly the inputs it would have seen.
"""
from __future__ import annotations

import copy
import math

import cv2
import numpy as np
import torch

from geomap.classes import DEFAULT_CLASSES, ClassTable

__all__ = ["noisy_raster", "InputBuilder", "sample_seed", "to_device", "sample_rig", "sensor_frames"]

_LINE_PX = 2  # painted line thickness in pixels of the input canvas


def sample_seed(seed: int, k: int) -> int:
    """A well-mixed 63-bit seed for sample counter ``k`` of a run seeded with ``seed``.

    Example:
        >>> sample_seed(0, 1) != sample_seed(0, 2) != sample_seed(1, 1)
        True
    """
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(k) & 0xFFFFFFFFFFFF])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def _truncate(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Keep a random contiguous part (40-90 % of the arc length) of a polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    total = float(seg.sum())
    if len(points) < 2 or total <= 0:
        return points
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    keep = rng.uniform(0.4, 0.9) * total
    start = rng.uniform(0.0, total - keep)
    ts = np.linspace(start, start + keep, max(2, len(points)))
    return np.stack([np.interp(ts, cum, points[:, 0]), np.interp(ts, cum, points[:, 1])], axis=1)


def noisy_raster(frame, canvas, *, seed: int = 0, noise=None, classes: ClassTable = DEFAULT_CLASSES) -> torch.Tensor:
    """Paint a frame's ground-truth elements as a corrupted 3-channel BEV raster.

    Lines are drawn 2 px wide, polygons filled at 0.5 with a full-intensity outline, in
    channel ``class_id % 3`` (OpenCV, anti-aliased), after these corruptions (all drawn from
    ``seed``): element dropout, a rigid per-element shift, per-vertex noise, random
    truncation of lines, false line fragments (``clutter``, a Poisson count), Gaussian blur
    and additive pixel noise. Rows follow the Canvas convention (row 0 = ``y_min``).

    Args:
        frame: a :class:`geomap.data.MapFrame` (its ``gt`` is painted).
        canvas: the input :class:`geomap.render.Canvas` (size ``(H, W)``).
        seed: the sample's seed (same seed -> same raster).
        noise: a :class:`geomap.engine.config.NoiseConfig` (``None``: its defaults); pass
            ``NoiseConfig(0, 0, 0, 0, 0, 0, 0)`` for a clean painting.
        classes: the class table (line or polygon painting per class).

    Returns:
        float32 tensor ``(3, H, W)`` in ``[0, 1]``.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> f = MapFrame(gt=[MapElement(0, [[0.0, -20.0], [0.0, 20.0]])])
        >>> img = noisy_raster(f, Canvas().resized(64, 32), seed=0)
        >>> img.shape, bool(img[0].max() > 0.5), float(img[1:].mean()) < 0.1
        (torch.Size([3, 64, 32]), True, True)
    """
    from .config import NoiseConfig

    if noise is None:
        noise = NoiseConfig()
    if not hasattr(frame, "gt"):
        raise TypeError(f"frame: expected a MapFrame, got {type(frame).__name__}")
    rng = np.random.default_rng(int(seed) & ((1 << 63) - 1))
    h, w = canvas.size
    img = np.zeros((3, h, w), dtype=np.float32)
    shift = 4  # sub-pixel precision of cv2 drawing

    def to_px(p):
        # OpenCV's integer pixel = pixel centre; geomap's continuous pixel u has centres at +0.5.
        uv = canvas.to_pixels(p) - 0.5
        return np.round(uv * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)

    for el in frame.gt:
        pts = np.asarray(el.points, dtype=np.float64)
        if len(pts) == 0 or rng.random() < noise.dropout:
            continue
        polygon = el.class_id in classes and classes.is_polygon(el.class_id)
        pts = pts + rng.normal(0.0, noise.jitter_m, size=2) if noise.jitter_m > 0 else pts
        if noise.point_noise_m > 0:
            pts = pts + rng.normal(0.0, noise.point_noise_m, size=pts.shape)
        if not polygon and noise.truncate > 0 and rng.random() < noise.truncate:
            pts = _truncate(pts, rng)
        ch = np.ascontiguousarray(img[el.class_id % 3])
        if polygon:
            cv2.fillPoly(ch, [to_px(pts)], 0.5, cv2.LINE_AA, shift)
            cv2.polylines(ch, [to_px(pts)], True, 1.0, _LINE_PX, cv2.LINE_AA, shift)
        else:
            cv2.polylines(ch, [to_px(pts)], False, 1.0, _LINE_PX, cv2.LINE_AA, shift)
        img[el.class_id % 3] = ch
    n_clutter = rng.poisson(noise.clutter) if noise.clutter > 0 else 0
    span = np.array([canvas.x_range[1] - canvas.x_range[0], canvas.y_range[1] - canvas.y_range[0]])
    lo = np.array([canvas.x_range[0], canvas.y_range[0]])
    for _ in range(n_clutter):
        start = lo + rng.random(2) * span
        ang = rng.uniform(0, 2 * math.pi)
        length = rng.uniform(2.0, 8.0)
        end = start + length * np.array([math.cos(ang), math.sin(ang)])
        c = int(rng.integers(0, 3))
        ch = np.ascontiguousarray(img[c])
        cv2.polylines(ch, [to_px(np.stack([start, end]))], False, float(rng.uniform(0.3, 1.0)),
                      _LINE_PX, cv2.LINE_AA, shift)
        img[c] = ch
    if noise.blur_px > 0:
        for c in range(3):
            img[c] = cv2.GaussianBlur(img[c], (0, 0), noise.blur_px)
    if noise.pixel_noise > 0:
        img += rng.normal(0.0, noise.pixel_noise, size=img.shape).astype(np.float32)
    return torch.from_numpy(np.clip(img, 0.0, 1.0))


GROUND_SOURCES = ("relief", "lidar")
"""Where :class:`InputBuilder`'s ``ground_height`` comes from."""


class InputBuilder:
    """Turns frames into the network's input dict, per sample and batched.

    Args:
        option: ``"raster"``, ``"lift"`` or ``"camera"`` (see the module docstring).
        canvas: the BEV canvas of the input (raster and lift options; BEV texture of the
            camera option).
        noise: :class:`geomap.engine.config.NoiseConfig` of the raster option.
        image_size: ``(h, w)`` of the camera images (lift and camera options).
        classes: the class table.
        lidar: the :class:`geomap.sim.LidarConfig` of the lidar and fusion options
            (``None``: its defaults).
        image_scale: ``(lo, hi)`` range of the random resize factor of the camera option
            (training augmentation; the images are cropped or zero-padded back to
            ``image_size`` at a random offset). ``(1, 1)``: none.
        rig_jitter: ``(degrees, metres)``: per-sample uniform body pitch and roll in
            ``+-degrees`` and height change in ``+-metres`` of the rig (lift and camera options).
        relief: strength of the non-flat ground of the synthetic world (grades, hills, crown;
            :class:`geomap.sim.GroundRelief`), seen by the cameras and the synthetic LiDAR; 0: flat.
        appearance: the synthetic views' roadside world and weather
            (:class:`geomap.sim.Appearance`; ``None``: none).
        ground_height: add each camera sample's ground ``ground_height`` ``(H, W)`` (camera
            and fusion options): the pixel lift's surface or the learned ground's target.
        ground_source: where that ground comes from: ``"relief"`` (the synthetic world's
            true relief, :meth:`ground_heights`) or ``"lidar"`` (measured from the sample's
            LiDAR sweep, :meth:`lidar_ground`: the fusion option's own points, or for the camera
            option a sweep of the same scene by ``lidar``; a real sample's own sweep).

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> b = InputBuilder("raster", Canvas().resized(32, 16))
        >>> x = b.collate([b.sample(MapFrame(), seed=s) for s in range(2)])
        >>> x["bev"].shape
        torch.Size([2, 3, 32, 16])
    """

    OPTIONS = ("raster", "lift", "camera", "lidar", "fusion")

    def __init__(self, option: str, canvas, *, noise=None, image_size=(96, 160), classes: ClassTable = DEFAULT_CLASSES,
                 lidar=None, image_scale=(1.0, 1.0), rig_jitter=(0.0, 0.0), relief: float = 0.0,
                 appearance=None, ground_height: bool = False, ground_source: str = "relief"):
        if option not in self.OPTIONS:
            raise ValueError(f"option: expected one of {list(self.OPTIONS)}, got {option!r}")
        self.option = option
        self.canvas = canvas
        self.noise = noise
        self.classes = classes
        self.image_size = tuple(int(v) for v in image_size)
        self.image_scale = tuple(float(v) for v in image_scale)
        self.rig_jitter = tuple(float(v) for v in rig_jitter)
        if len(self.image_scale) != 2 or not 0 < self.image_scale[0] <= self.image_scale[1]:
            raise ValueError(f"image_scale: expected (lo, hi) with 0 < lo <= hi, got {image_scale!r}")
        if len(self.rig_jitter) != 2 or min(self.rig_jitter) < 0:
            raise ValueError(f"rig_jitter: expected (degrees, metres) >= 0, got {rig_jitter!r}")
        self.relief = float(relief)
        if not self.relief >= 0:
            raise ValueError(f"relief: expected a strength >= 0, got {relief!r}")
        self._rig = None
        self.lidar = lidar
        self.appearance = appearance
        if not isinstance(ground_height, (bool, np.bool_)):
            raise TypeError(f"ground_height: expected a bool, got {ground_height!r}")
        self.ground_height = bool(ground_height)
        if ground_source not in GROUND_SOURCES:
            raise ValueError(f"ground_source: expected one of {list(GROUND_SOURCES)}, got {ground_source!r}")
        self.ground_source = ground_source

    @classmethod
    def from_config(cls, cfg) -> "InputBuilder":
        """The builder of a run: ``data.input`` and the options of a :class:`~geomap.engine.config.TrainConfig`.

        Example:
            >>> from geomap.engine.config import TrainConfig
            >>> InputBuilder.from_config(TrainConfig.from_dict({"data": {"input": "camera"}})).image_size
            (96, 160)
        """
        surface = cfg.model_config().lifting.pixel_surface
        return cls(cfg.data.input, cfg.canvas(), noise=cfg.data.noise, image_size=cfg.data.image_size,
                   classes=cfg.class_table(), lidar=cfg.lidar_config(), image_scale=cfg.data.image_scale,
                   rig_jitter=cfg.data.rig_jitter, relief=cfg.data.relief, appearance=cfg.appearance_config(),
                   ground_height=surface in ("truth", "lidar", "learned"),
                   ground_source="lidar" if surface == "lidar" else "relief")

    @property
    def rig(self):
        """The camera rig (nuScenes-style, at ``image_size``) of the lift and camera options."""
        if self._rig is None:
            from geomap.bev import CameraRig

            self._rig = CameraRig.nuscenes(image_size=self.image_size)
        return self._rig

    def ground_heights(self, frame, seed: int) -> torch.Tensor:
        """``(H, W)`` float32 height (m, ego frame) of the road surface under every cell of
        :attr:`canvas` in the synthetic world of ``(frame, seed)``: the scene's relief
        (:meth:`geomap.sim.GroundRelief.from_seed` of the builder's ``relief``, 0 at the ego
        origin; the raised sidewalks are not the road's), zeros on flat ground and for a real
        sample (its ground is not known here). The input ``ground_height`` of a sample when the
        builder was made with ``ground_height=True``.

        Example:
            >>> from geomap.data import MapFrame
            >>> from geomap.render import Canvas
            >>> b = InputBuilder("camera", Canvas().resized(8, 4), relief=1.0)
            >>> h = b.ground_heights(MapFrame(), seed=3)
            >>> h.shape, float(InputBuilder("camera", Canvas().resized(8, 4)).ground_heights(MapFrame(), 3).abs().max())
            (torch.Size([8, 4]), 0.0)
        """
        from geomap.data.samples import CameraSample
        from geomap.sim import GroundRelief

        hh, ww = self.canvas.size
        if self.relief == 0 or CameraSample.has_sample(frame):
            return torch.zeros(hh, ww)
        relief = GroundRelief.from_seed(int(seed) % (2 ** 31), self.relief)  # the scene's (make_scene)
        return relief.height(self.canvas.pixel_centres(dtype=torch.float64)).float()

    def without_augmentation(self) -> "InputBuilder":
        """The same builder without the training augmentation (``image_scale``), for evaluation."""
        out = copy.copy(self)
        out.image_scale = (1.0, 1.0)
        return out

    def jittered_rig(self, rng: np.random.Generator):
        """The rig of one sample: :attr:`rig` with a random body pitch / roll / height (``rig_jitter``)."""
        deg, metres = self.rig_jitter
        if deg == 0 and metres == 0:
            return self.rig
        from geomap.bev import CameraRig

        pitch, roll = np.radians(rng.uniform(-deg, deg, size=2))
        cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
        rx = torch.tensor([[1.0, 0, 0], [0, cp, -sp], [0, sp, cp]])  # pitch: about the lateral x axis
        ry = torch.tensor([[cr, 0, sr], [0, 1.0, 0], [-sr, 0, cr]])  # roll: about the forward y axis
        body = torch.eye(4)
        body[:3, :3] = rx @ ry
        body[2, 3] = rng.uniform(-metres, metres)
        r = self.rig
        return CameraRig(r.names, r.intrinsics, body.to(r.dtype) @ r.cam_to_ego, r.image_size)

    @property
    def lidar_config(self):
        """The synthetic LiDAR (:class:`geomap.sim.LidarConfig`; its defaults when ``lidar`` is None).

        Example:
            >>> from geomap.render import Canvas
            >>> InputBuilder("lidar", Canvas()).lidar_config.beams
            32
        """
        from geomap.sim import LidarConfig

        return self.lidar or LidarConfig()

    def scene(self, frame, seed: int):
        """The synthetic world of one sample (:func:`geomap.sim.make_scene`), the one scene that
        the cameras and the LiDAR of the sample see: the map's ground with the builder's
        ``relief`` and ``appearance``; with the LiDAR options its vehicle count and, unless the
        appearance has poles, its poles (``LidarConfig.num_vehicles`` / ``pole_spacing``).

        Example:
            >>> from geomap.data import MapElement, MapFrame
            >>> from geomap.render import Canvas
            >>> f = MapFrame(gt=[MapElement(2, [[6.0, -30.0], [6.0, 30.0]])])
            >>> fusion = InputBuilder("fusion", Canvas().resized(64, 32)).scene(f, seed=3)
            >>> camera = InputBuilder("camera", Canvas().resized(64, 32)).scene(f, seed=3)
            >>> len(fusion.poles) > 0, len(camera.poles), bool((fusion.vehicles == camera.vehicles).all())
            (True, 0, True)
        """
        from geomap.sim import frame_scene, make_scene

        seed = int(seed) % (2 ** 31)
        if self.option in ("lidar", "fusion"):  # the LiDAR config's vehicles and (default) poles
            return frame_scene(frame, self.lidar_config, canvas=self.canvas, classes=self.classes, seed=seed,
                               relief=self.relief, appearance=self.appearance, dtype=self.rig.dtype)
        return make_scene(frame, canvas=self.canvas, classes=self.classes, seed=seed, relief=self.relief,
                          appearance=self.appearance, dtype=self.rig.dtype)

    def sample(self, frame, seed: int, *, views: dict | None = None) -> dict:
        """Inputs of one frame: ``{"bev": (3, H, W)}`` or ``{"images": (C, 3, h, w),
        "intrinsics": (C, 3, 3), "cam_to_ego": (C, 4, 4)}``, ``{"points": (N, 5)}`` or both
        (float32, CPU).

        ``views``: an optional dict that receives what :func:`geomap.sim.render_views` returned
        for this sample's synthetic cameras (depth, ground hits, masks, ...), ``"rig"``, the
        (jittered) rig they were rendered with, and ``"crop"``, the ``(scale, (x0, y0))`` of the
        images' training resize + crop (``None``: none; the views are at the rig's size). A
        real camera sample gives ``"rig"`` (its own calibration, at its preprocessed size),
        ``"crop"``, ``"real": True`` (no rendered views: :func:`geomap.data.rendered.view_truth`
        projects its truth) and ``"points"``, its sweep when this sample read it (fusion option,
        or the measured ground); a LiDAR-only sample leaves it untouched.

        A synthetic frame gets one :meth:`scene`, which the cameras (lift, camera, fusion) and
        the LiDAR (lidar, fusion) read. A frame carrying a real camera sample (``geomap data
        nuscenes`` / ``av2-sensor``) gives its own images and calibration (:func:`sample_rig`)
        to the lift and camera options and its own LiDAR sweep (in its ego frame) to the lidar
        and fusion options instead."""
        if self.option == "raster":
            return {"bev": noisy_raster(frame, self.canvas, seed=seed, noise=self.noise, classes=self.classes)}
        from geomap.data.samples import CameraSample

        scene = None if CameraSample.has_sample(frame) else self.scene(frame, seed)
        out = {}
        if self.option != "lidar":
            out.update(self._camera_sample(frame, seed, scene, views))
        sweep = None  # read (or ray-cast) once per sample: the input, the measured ground, the depth truth
        if self.option in ("lidar", "fusion"):
            sweep = out["points"] = torch.from_numpy(self._sweep(frame, scene))
        if self.ground_height and self.option in ("camera", "fusion"):
            if self.ground_source == "lidar":
                if sweep is None:
                    sweep = torch.from_numpy(self._sweep(frame, scene))
                out["ground_height"] = self.lidar_ground(sweep)
            else:
                out["ground_height"] = self.ground_heights(frame, seed)
        if views is not None and views.get("real") and sweep is not None:
            views["points"] = sweep  # the real sample's depth truth reads the same sweep
        return out

    def lidar_ground(self, points) -> torch.Tensor:
        """``(H, W)`` float32 height (m, ego frame) of the road under every cell of
        :attr:`canvas`, measured from a LiDAR sweep ``points`` ``(N, >=3)``
        (:func:`geomap.bev.ground_from_points` with its defaults): the input ``ground_height``
        of a sample with ``ground_source='lidar'``.

        Example:
            >>> from geomap.render import Canvas
            >>> b = InputBuilder("camera", Canvas().resized(8, 4), ground_height=True, ground_source="lidar")
            >>> b.lidar_ground(torch.tensor([[0.0, 0.0, -0.2, 9.0, 0.0]])).unique().tolist()
            [-0.20000000298023224]
        """
        from geomap.bev import ground_from_points

        return ground_from_points(points, self.canvas)

    def _sweep(self, frame, scene) -> np.ndarray:
        """``(N, 5)`` float32 ``(x, y, z, intensity, time_lag)``: a real sample's (accumulated)
        sweep, or the synthetic one of the scene (one sweep: time lag 0)."""
        from geomap.data.lidar import model_points

        if scene is None:
            from geomap.data.samples import CameraSample

            return CameraSample.from_frame(frame).load_lidar().model_points()
        from geomap.sim import simulate_sweep

        return model_points(simulate_sweep(scene, self.lidar_config))

    def _camera_sample(self, frame, seed: int, scene, views: dict | None = None) -> dict:
        from geomap.bev import lift_to_bev, resize_crop
        from geomap.sim import render_views

        if scene is None:
            from geomap.data.samples import CameraSample

            images, rig = sample_rig(CameraSample.from_frame(frame), self.image_size)
            crop = self.augmentation(seed, synthetic=False)[1]
            if views is not None:  # no rendered views: the rig (for projected truth) and the crop
                views.update(rig=rig, crop=crop if self.option != "lift" else None, real=True)
        else:
            rig, crop = self.augmentation(seed)
            rendered = render_views(scene, rig)
            images = torch.as_tensor(rendered["images"], dtype=torch.float32)
            if views is not None:
                views.update(rendered, rig=rig, crop=crop if self.option != "lift" else None)
        if self.option == "lift":
            bev, _coverage = lift_to_bev(images, rig, self.canvas)
            return {"bev": bev.float()}
        k = torch.as_tensor(rig.intrinsics, dtype=torch.float32)
        if crop is not None:
            images, k = resize_crop(images, k, crop[0], crop[1], self.image_size)
        return {"images": images, "intrinsics": k,
                "cam_to_ego": torch.as_tensor(rig.cam_to_ego, dtype=torch.float32)}

    def augmentation(self, seed: int, *, synthetic: bool = True):
        """The random draws of one camera sample: ``(rig, crop)``.

        ``rig``: the (jittered, :meth:`jittered_rig`) rig of a synthetic sample (``None`` with
        ``synthetic=False``, a real sample: it has its own); ``crop``: ``(scale, (x0, y0))`` of
        the training resize + crop (:func:`geomap.bev.resize_crop` to ``image_size``), or
        ``None`` without ``image_scale``. A pure function of ``seed``: a rendered sample's crop
        is recomputed from its seed to align its ground truth with its images.

        Example:
            >>> from geomap.render import Canvas
            >>> b = InputBuilder("camera", Canvas(), image_size=(64, 112), image_scale=(0.9, 1.1))
            >>> b.augmentation(3)[1] == b.augmentation(3)[1], InputBuilder("camera", Canvas()).augmentation(3)[1]
            (True, None)
        """
        rng = np.random.default_rng(sample_seed(seed, 0x5CA1E))
        rig = self.jittered_rig(rng) if synthetic else None
        lo, hi = self.image_scale
        if (lo, hi) == (1.0, 1.0):
            return rig, None
        s = float(rng.uniform(lo, hi))
        h, w = self.image_size
        dx, dy = round(w * s) - w, round(h * s) - h
        x0 = int(rng.integers(min(0, dx), max(0, dx) + 1))
        y0 = int(rng.integers(min(0, dy), max(0, dy) + 1))
        return rig, (s, (x0, y0))

    @staticmethod
    def collate(samples: list[dict]) -> dict:
        """Stack per-sample input dicts along a new batch dim 0; point clouds ``(N_i, D)`` are
        zero-padded to ``(B, max N_i, D)`` with their counts in ``num_points`` ``(B,)``."""
        if not samples:
            raise ValueError("samples: expected at least one sample, got an empty list")
        out = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if k != "points"}
        if "points" in samples[0]:
            from geomap.model.pillars import pad_points

            out["points"], out["num_points"] = pad_points([s["points"] for s in samples])
        return out


def to_device(inputs: dict, device, dtype=None) -> dict:
    """Move an input dict (tensors) to ``device`` (and float tensors to ``dtype``).

    Args:
        inputs: ``{name: tensor}``, e.g. ``{"bev": (B, 3, H, W)}``.
        device: the target device.
        dtype: optional float dtype for floating-point tensors (integer tensors keep theirs).

    Returns:
        A new dict with the moved tensors.

    Example:
        >>> to_device({"bev": torch.zeros(1, 3, 2, 2)}, "cpu", torch.float64)["bev"].dtype
        torch.float64
    """
    out = {}
    for k, v in inputs.items():
        v = v.to(device, non_blocking=True)
        if dtype is not None and v.is_floating_point():
            v = v.to(dtype)
        out[k] = v
    return out


def sample_rig(sample, image_size) -> tuple[torch.Tensor, "CameraRig"]:
    """A real camera sample's preprocessed images and the camera rig that matches them.

    MapTR's preprocessing (:func:`geomap.data.samples.preprocess_images`) with one scale for
    all cameras, chosen so that the first camera fits ``image_size`` (``min(h / h0, w / w0)``),
    padded to a multiple of 32; images in ``[0, 1]`` (the model normalises them), padding at
    the ImageNet mean (0 once normalised, as MapTR). The rig holds this sample's own intrinsics
    (updated to the resize) and camera -> ego transforms, so every sample of a batch carries
    its own calibration.

    Args:
        sample: a :class:`geomap.data.samples.CameraSample`.
        image_size: ``(h, w)`` the first camera is scaled to fit.

    Returns:
        ``(images (C, 3, H, W) float32, rig)`` with ``rig.image_size == (H, W)``.

    Example:
        >>> import numpy as np, cv2, tempfile, os
        >>> from geomap.data.samples import CameraSample
        >>> p = os.path.join(tempfile.mkdtemp(), "cam.jpg")
        >>> _ = cv2.imwrite(p, np.zeros((90, 160, 3), np.uint8))
        >>> K = np.array([[[126.6, 0, 79.5], [0, 126.6, 44.5], [0, 0, 1]]])
        >>> s = CameraSample("t", ["CAM_FRONT"], [p], [[90, 160]], K, np.eye(4)[None], np.eye(4))
        >>> images, rig = sample_rig(s, (45, 80))
        >>> tuple(images.shape), rig.image_size, round(float(rig.intrinsics[0, 0, 2]), 2)
        ((1, 3, 64, 96), (64, 96), 39.5)
    """
    from geomap.bev import CameraRig
    from geomap.data.samples import IMAGENET_MEAN, preprocess_images

    h, w = (int(v) for v in image_size)
    raw, k = sample.load_images()
    h0, w0 = raw[0].shape[:2]
    images, k = preprocess_images(raw, k, scale=min(h / h0, w / w0), normalize=False, mean=IMAGENET_MEAN)
    rig = CameraRig(sample.cameras, torch.as_tensor(k, dtype=torch.float32),
                    torch.as_tensor(sample.cam_to_ego, dtype=torch.float32), tuple(images.shape[-2:]))
    return images, rig


def sensor_frames(cfg, split: str) -> list:
    """Frames of real camera samples (``data.source`` / ``val_source`` ``nuscenes`` or ``av2_sensor``).

    ``nuscenes``: the keyframes of MapTR's ``train`` / ``val`` split of ``data.version`` under
    ``data.dataroot``. ``av2_sensor``: ``data.dataroot`` is a sensor log (or a folder of logs),
    sampled at 10 Hz; when both splits read it, val takes the first ``val_frames`` samples and
    train the rest. At most ``train_frames`` / ``val_frames`` frames.

    Args:
        cfg: the run's :class:`~geomap.engine.config.TrainConfig`.
        split: ``"train"`` or ``"val"``.

    Returns:
        list of :class:`geomap.data.MapFrame` carrying their camera samples.

    Example:
        >>> # sensor_frames(cfg, "val") with data.source nuscenes and data.dataroot set; see docs/data.md
    """
    from pathlib import Path

    source = cfg.data.source if split == "train" else cfg.data.val_source
    n = cfg.data.train_frames if split == "train" else cfg.data.val_frames
    root = Path(cfg.data.dataroot)
    if not root.exists():
        raise FileNotFoundError(f"data.dataroot: no such directory {str(root)!r}")
    kw = {"canvas": cfg.canvas(), "classes": cfg.class_table()}
    if source == "nuscenes":
        from geomap.data.nuscenes_samples import nuscenes_samples

        samples = nuscenes_samples(root, cfg.data.version, split, lidar_sweeps=cfg.data.lidar_sweeps, **kw)
    else:
        from geomap.data.av2_sensor import av2_sensor_samples

        logs = [root] if (root / "city_SE3_egovehicle.feather").is_file() else \
            sorted(p for p in root.iterdir() if (p / "city_SE3_egovehicle.feather").is_file())
        samples = [s for log in logs for s in av2_sensor_samples(log, rate=10.0, **kw).samples]
        if cfg.data.source == cfg.data.val_source == "av2_sensor":
            samples = samples[:cfg.data.val_frames] if split == "val" else samples[cfg.data.val_frames:]
    if not samples:
        raise ValueError(f"data: {source} under {str(root)!r} gave no {split} samples")
    return [s.to_frame() for s in samples[:n]]
