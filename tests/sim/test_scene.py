"""One world, two sensors: the Scene is built once, immutable, and read by cameras and LiDAR;
the simulator's sizes are bounded; the old geomap.bev names resolve to geomap.sim with a warning."""
from __future__ import annotations

import dataclasses
import importlib
import sys
import warnings

import numpy as np
import pytest
import torch

from geomap.bev import CameraRig
from geomap.data import MapElement, MapFrame
from geomap.render.canvas import Canvas
from geomap.sim import (APPEARANCE_RANGES, Appearance, LidarConfig, Scene, lidar_meshes, make_scene, render_views,
                        simulate_sweep)

CANVAS = Canvas().resized(64, 32)
ROAD = MapFrame(gt=[MapElement(0, [[1.75, -30.0], [1.75, 30.0]]), MapElement(0, [[-1.75, -30.0], [-1.75, 30.0]]),
                    MapElement(2, [[6.0, -30.0], [6.0, 30.0]]), MapElement(2, [[-6.0, -30.0], [-6.0, 30.0]])])
SMALL = LidarConfig(beams=4, azimuth_step_deg=6.0, max_range=30.0)


class TestScene:
    def test_immutable_and_rendered_the_same_twice(self):
        s = make_scene(ROAD, canvas=CANVAS, seed=2, appearance=Appearance.rich())
        with pytest.raises(dataclasses.FrozenInstanceError):
            s.seed = 3
        rig = CameraRig.nuscenes((16, 28))
        a, b = render_views(s, rig), render_views(s, rig)
        for key in ("images", "depth", "ground_mask", "occluder_mask"):
            assert torch.equal(a[key], b[key]), key
        assert np.array_equal(simulate_sweep(s, SMALL), simulate_sweep(s, SMALL))

    def test_same_seed_same_scene_other_seed_other_scene(self):
        a, b, c = (make_scene(ROAD, canvas=CANVAS, seed=k, appearance=Appearance(poles=10.0, vegetation=8.0))
                   for k in (4, 4, 5))
        for name in ("poles", "vegetation", "vehicle_paint", "horizon"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert torch.equal(a.texture, b.texture) and torch.equal(a.vehicles, b.vehicles)
        assert a.camera_stream == b.camera_stream
        assert not torch.equal(a.texture, c.texture) and not np.array_equal(a.poles, c.poles)

    def test_the_lidar_reads_the_scenes_objects(self):
        s = make_scene(ROAD, canvas=CANVAS, seed=3, appearance=Appearance(poles=12.0, facades=True, vegetation=5.0))
        m = lidar_meshes(s, SMALL)
        assert m.world is s and m.poles is s.poles and m.facades is s.facades and m.vegetation is s.vegetation
        assert np.array_equal(m.boxes, s.vehicles.numpy())
        assert [p.tolist() for p in m.sidewalks] == [p.tolist() for p in s.sidewalks]
        # the views show the same objects
        out = render_views(s, CameraRig.nuscenes((16, 28)))
        assert out["poles"] is s.poles and out["occluders"] is s.vehicles

    def test_one_scene_per_sample_nothing_placed_twice(self, count_placements):
        """InputBuilder's fusion sample places every object once (cameras and LiDAR share it)."""
        from geomap.engine.inputs import InputBuilder

        calls = count_placements("place_occluders", "scene_poles", "place_facades", "place_vegetation",
                                 "place_sidewalks", "paint_bev")
        b = InputBuilder("fusion", CANVAS, image_size=(16, 28), lidar=SMALL, appearance=Appearance.rich())
        x = b.sample(ROAD, seed=7)
        assert x["images"].shape[:2] == (6, 3) and x["points"].shape[1] == 5
        assert calls == {name: 1 for name in calls} and len(calls) == 6

    def test_fusion_cameras_see_the_lidars_poles(self):
        """Without an appearance the LiDAR options' scene has the LiDAR's poles, in both sensors."""
        from geomap.engine.inputs import InputBuilder

        s = InputBuilder("fusion", CANVAS, lidar=SMALL).scene(ROAD, 3)
        assert s.appearance.poles == SMALL.pole_spacing and len(s.poles) > 0
        assert InputBuilder("camera", CANVAS).scene(ROAD, 3).poles.shape == (0, 3)

    def test_exceptions(self):
        with pytest.raises(TypeError, match="frame: expected a MapFrame"):
            make_scene("road")
        with pytest.raises(TypeError, match="appearance: expected an Appearance"):
            make_scene(ROAD, appearance={"fog": 0.1})
        with pytest.raises(TypeError, match="scene options"):
            render_views(make_scene(ROAD, canvas=CANVAS), CameraRig.nuscenes((8, 16)), seed=3)
        with pytest.raises(TypeError, match="scene: expected a Scene"):
            lidar_meshes(ROAD)
        with pytest.raises(TypeError, match="rig: expected a CameraRig"):
            render_views(make_scene(ROAD, canvas=CANVAS), None)


class TestBounds:
    """Every count, spacing, density and size a user sets has a range, checked before any work."""

    @pytest.mark.parametrize("name", sorted(APPEARANCE_RANGES))
    def test_appearance_field_bounds(self, name):
        lo, hi, zero = APPEARANCE_RANGES[name]
        assert getattr(Appearance(**{name: hi}), name) == hi
        assert getattr(Appearance(**{name: lo}), name) == lo
        for bad in (hi * 1.01 + 1e-6, -1e-3, float("nan"), float("inf"), 1e9):
            with pytest.raises(ValueError, match=rf"^{name}: expected .*\[{lo}, {hi}\], got "):
                Appearance(**{name: bad})
        if zero:  # 0 means none; just above it is not a spacing
            assert getattr(Appearance(**{name: 0.0}), name) == 0.0
            with pytest.raises(ValueError, match=rf"{name}: expected 0 \(none\) or a value in \[{lo}, {hi}\], got 1e-09"):
                Appearance(**{name: 1e-9})
        with pytest.raises(ValueError, match=name):
            Appearance(**{name: True})

    def test_the_cli_reports_the_range(self):
        from geomap.cli.bev_cmd import parse_appearance

        with pytest.raises(ValueError, match=r"poles: expected 0 \(none\) or a value in \[1.0, 500.0\], got 1e-09"):
            parse_appearance(["poles=1e-9"])
        with pytest.raises(ValueError, match=r"vegetation: expected a value in \[0.0, 50.0\], got 1000000000.0"):
            parse_appearance(["vegetation=1e9"])

    @pytest.mark.parametrize("field, bad, match", [
        ("beams", 0, r"beams: expected an int in \[1, 256\], got 0"),
        ("beams", 257, r"beams: expected an int in \[1, 256\], got 257"),
        ("beams", 2.5, r"beams: expected an int"),
        ("azimuth_step_deg", 0.001, r"azimuth_step_deg: expected a value in \[0.01, 360.0\], got 0.001"),
        ("azimuth_step_deg", 400.0, r"azimuth_step_deg: expected a value in \[0.01, 360.0\]"),
        ("max_range", 1e4, r"max_range: expected a value in \[0.1, 500.0\], got 10000.0"),
        ("range_noise_m", 2.0, r"range_noise_m: expected a value in \[0.0, 1.0\], got 2.0"),
        ("intensity_noise", -0.1, r"intensity_noise: expected a value in \[0.0, 1.0\]"),
        ("curb_height", 1.5, r"curb_height: expected a value in \[0.0, 1.0\], got 1.5"),
        ("curb_width", 0.0, r"curb_width: expected a value in \[0.01, 2.0\], got 0.0"),
        ("marking_resolution", 1e-4, r"marking_resolution: expected a value in \[0.02, 1.0\], got 0.0001"),
        ("ground_step", 0.01, r"ground_step: expected a value in \[0.05, 20.0\], got 0.01"),
        ("pole_spacing", 1e-9, r"pole_spacing: expected 0 \(none\) or a value in \[1.0, 500.0\], got 1e-09"),
        ("num_vehicles", 51, r"num_vehicles: expected an int in \[0, 50\], got 51"),
        ("num_vehicles", -1, r"num_vehicles: expected an int in \[0, 50\], got -1"),
        ("position", (0.0, float("nan"), 1.8), r"position: expected finite"),
        ("elevations", (100.0,) * 32, r"elevations: expected angles in \(-90, 90\)"),
    ])
    def test_lidar_config_bounds(self, field, bad, match):
        with pytest.raises(ValueError, match=match):
            LidarConfig(**{field: bad})

    def test_lidar_config_limits_the_work(self):
        assert LidarConfig(beams=256, azimuth_step_deg=0.1).beams == 256  # 921,600 rays: accepted
        with pytest.raises(ValueError, match=r"at most 2000000 rays .* got 3600000"):
            LidarConfig(beams=100, azimuth_step_deg=0.01)
        with pytest.raises(ValueError, match=r"ground_step: expected at most 2000 cells .* got 4400"):
            LidarConfig(max_range=100.0, ground_step=0.05)
        edge = LidarConfig(beams=1, azimuth_step_deg=360.0, max_range=500.0, ground_step=0.51, num_vehicles=50,
                           curb_width=2.0, marking_resolution=1.0)
        assert edge.max_range == 500.0

    def test_scene_bounds(self):
        with pytest.raises(ValueError, match=r"relief: expected a value in \[0.0, 5.0\], got 5.5"):
            make_scene(ROAD, relief=5.5)
        with pytest.raises(ValueError, match=r"relief: expected a value in \[0.0, 5.0\], got -0.1"):
            make_scene(ROAD, relief=-0.1)
        with pytest.raises(ValueError, match=r"count: expected an int in \[0, 50\], got 51"):
            make_scene(ROAD, num_occluders=51)
        with pytest.raises(ValueError, match=r"canvas: expected at most 16777216 pixels"):
            make_scene(ROAD, canvas=Canvas().resized(8192, 4096))
        assert len(make_scene(ROAD, canvas=CANVAS, num_occluders=0).vehicles) == 0

    def test_ray_march_and_paint_raster_bounds(self):
        from geomap.bev import pixel_rays
        from geomap.sim import GroundRelief, relief_hits

        rig = CameraRig.nuscenes((4, 8))
        with pytest.raises(ValueError, match=r"steps: expected an int in \[2, 4096\], got 1000000000"):
            relief_hits(rig, GroundRelief(), pixel_rays(rig), steps=10 ** 9)
        with pytest.raises(ValueError, match=r"iters: expected an int in \[0, 64\], got 100"):
            relief_hits(rig, GroundRelief(), pixel_rays(rig), iters=100)
        with pytest.raises(ValueError, match=r"t_max: expected a value in \[1.0, 10000.0\], got 1e\+300"):
            relief_hits(rig, GroundRelief(), pixel_rays(rig), t_max=1e300)
        wide = make_scene(ROAD, canvas=Canvas(x_range=(-300.0, 300.0), y_range=(-300.0, 300.0), height=64, width=64),
                          num_occluders=0)
        with pytest.raises(ValueError, match=r"marking_resolution: expected a paint raster of at most 67108864 pixels"):
            lidar_meshes(wide, LidarConfig(marking_resolution=0.05))

    def test_placement_bounds(self):
        from geomap.sim import place_vegetation, scene_poles

        with pytest.raises(ValueError, match=r"spacing: expected 0 \(none\) or a value in \[1.0, 500.0\], got 0.5"):
            scene_poles(ROAD, spacing=0.5)
        with pytest.raises(ValueError, match=r"density: expected a value in \[0.0, 50.0\], got 1000000000.0"):
            place_vegetation(ROAD, density=1e9)
        assert scene_poles(ROAD, spacing=0).shape == (0, 3)


class TestDeprecatedPaths:
    """The simulator's former names in geomap.bev: the same objects, with a DeprecationWarning."""

    @pytest.mark.parametrize("name, new", [
        ("render_views", "geomap.sim.camera"), ("Appearance", "geomap.sim.appearance"),
        ("simulate_sweep", "geomap.sim.lidar"), ("LidarConfig", "geomap.sim.lidar"),
        ("build_lidar_scene", "geomap.sim.lidar"), ("paint_bev", "geomap.sim.paint"),
        ("place_occluders", "geomap.sim.placement"), ("scene_poles", "geomap.sim.placement"),
        ("GroundRelief", "geomap.sim.relief"), ("relief_hits", "geomap.sim.relief"),
        ("render_relief_ground", "geomap.sim.relief"),
    ])
    def test_package_names(self, name, new):
        import geomap.bev

        with pytest.warns(DeprecationWarning, match=rf"geomap.bev.{name} moved to geomap.sim.{name}"):
            old = getattr(geomap.bev, name)
        assert old is getattr(importlib.import_module(new), name)

    @pytest.mark.parametrize("old, name, new", [
        ("lidar_sim", "simulate_sweep", "geomap.sim.lidar"), ("lidar_sim", "LidarConfig", "geomap.sim.lidar"),
        ("scene", "Appearance", "geomap.sim.appearance"), ("scene", "place_facades", "geomap.sim.placement"),
        ("views", "render_views", "geomap.sim.camera"), ("views", "paint_bev", "geomap.sim.paint"),
        ("world", "sample_light", "geomap.sim.light"), ("world", "cast_shadows", "geomap.sim.paint"),
        ("relief", "RaisedGround", "geomap.sim.relief"),
    ])
    def test_submodules(self, monkeypatch, old, name, new):
        monkeypatch.delitem(sys.modules, f"geomap.bev.{old}", raising=False)
        with pytest.warns(DeprecationWarning, match=rf"geomap.bev.{old} moved to .*geomap.sim"):
            module = importlib.import_module(f"geomap.bev.{old}")
        assert getattr(module, name) is getattr(importlib.import_module(new), name)
        with pytest.raises(AttributeError, match="moved to"):
            module.no_such_name  # noqa: B018

    def test_the_warning_names_the_users_line(self, monkeypatch):
        import geomap.bev

        with pytest.warns(DeprecationWarning) as rec:
            geomap.bev.simulate_sweep  # noqa: B018
        assert rec[0].filename == __file__
        for old in ("lidar_sim", "views"):
            monkeypatch.delitem(sys.modules, f"geomap.bev.{old}", raising=False)
            monkeypatch.delattr(geomap.bev, old, raising=False)
        with pytest.warns(DeprecationWarning) as rec:
            import geomap.bev.lidar_sim  # noqa: F401
        assert rec[0].filename == __file__
        with pytest.warns(DeprecationWarning) as rec:
            from geomap.bev import views  # noqa: F401
        assert [r.filename for r in rec] == [__file__]

    def test_from_import_and_unknown_names(self):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            from geomap.bev.lidar_sim import simulate_sweep as old  # noqa: F401
        assert old is simulate_sweep
        import geomap.bev

        with pytest.raises(AttributeError, match="no attribute 'nothing'"):
            geomap.bev.nothing  # noqa: B018

    def test_new_paths_do_not_warn(self):
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            import geomap.sim  # noqa: F401
            from geomap.bev import CameraRig as _, lift_to_bev as _l  # noqa: F401
            assert isinstance(make_scene(ROAD, canvas=CANVAS), Scene)
