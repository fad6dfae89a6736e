"""One world for camera and LiDAR: the synthetic LiDAR scene holds the facades, trees and bushes (and
poles) of the cameras' Appearance, placed by the same functions for the same seed; ranges by hand."""
import math

import numpy as np
import pytest

from geomap.bev import CameraRig, render_views
from geomap.bev.lidar_sim import SURFACES, LidarConfig, build_lidar_scene, simulate_sweep
from geomap.bev.scene import Appearance, place_facades, place_vegetation, scene_poles
from geomap.data import MapElement, MapFrame
from geomap.render import Canvas

# a straight boundary at x = 5 with a divider at x = 0: the roadside (facades, plants) is at x > 5
FRAME = MapFrame(gt=[MapElement(2, [[5.0, -30.0], [5.0, 30.0]]), MapElement(0, [[0.0, -30.0], [0.0, 30.0]])])


def _cfg(**kw):
    base = dict(dropout=0.0, range_noise_m=0.0, intensity_noise=0.0, num_vehicles=0, pole_spacing=0.0,
                beams=1, elevations=(0.0,), azimuth_step_deg=90.0)
    base.update(kw)
    return LidarConfig(**base)


def test_a_beam_at_the_facade_returns_its_range():
    seed = 3
    walls = place_facades(FRAME, seed=seed)
    sensor = (0.0, 0.94, 1.84)
    here = walls[(np.minimum(walls[:, 1], walls[:, 3]) < sensor[1]) & (np.maximum(walls[:, 1], walls[:, 3]) > sensor[1])]
    assert len(here) == 1 and here[0, 0] == pytest.approx(here[0, 2])  # one wall piece across y = 0.94, along y
    x_wall = here[0, 0]
    assert 8.0 <= x_wall <= 11.0  # the sidewalk: 3 to 6 m beyond the boundary
    cfg = _cfg(position=sensor)  # horizontal beams towards +y, -x, -y, +x
    pts = simulate_sweep(FRAME, cfg, seed=seed, appearance=Appearance(facades=True))
    # only the beam towards +x meets something (the curb is 0.15 m high, the ground is parallel)
    assert pts.shape == (1, 5)
    np.testing.assert_allclose(pts[0, :3], [x_wall, 0.94, 1.84], atol=1e-5)  # range x_wall - 0 along +x
    assert pts[0, 3] == pytest.approx(255 * 0.2)  # facade reflectivity 0.2 at normal incidence (|cos| = 1)
    # the same frame without facades: nothing there
    for appearance in (None, Appearance(), Appearance(vegetation=0.0, fog=0.01)):
        assert len(simulate_sweep(FRAME, cfg, seed=seed, appearance=appearance)) == 0
    # a beam 5 degrees down meets the wall at 1.84 - x tan(5 deg) up, if the ground is not in the way first
    down = simulate_sweep(FRAME, _cfg(position=sensor, elevations=(-5.0,)), seed=seed,
                          appearance=Appearance(facades=True))
    ahead = down[np.argmax(down[:, 0])]
    np.testing.assert_allclose(ahead[:3], [x_wall, 0.94, 1.84 - x_wall * math.tan(math.radians(5))], atol=1e-5)


def test_a_beam_at_a_tree_returns_its_range():
    seed = 1
    plants = place_vegetation(FRAME, seed=seed, density=6.0)
    trees = plants[plants[:, 2] > 0]
    assert len(trees) >= 1
    x, y, trunk, radius, _ = trees[0]
    d = 3.0  # the sensor 3 m behind the plant along y (the next plant is >= 10 m away), beams along +y
    crown_z = trunk + 0.8 * radius
    app = Appearance(vegetation=6.0)
    hit = simulate_sweep(FRAME, _cfg(position=(x, y - d, crown_z)), seed=seed, appearance=app)
    ahead = hit[hit[:, 1] > y - d]
    assert len(ahead) == 1
    # the crown: a sphere of the plant's radius about (x, y, trunk + 0.8 r), as an icosphere (inside it by < 1.8 %)
    assert d - radius - 1e-6 <= ahead[0, 1] - (y - d) <= d - 0.98 * radius
    np.testing.assert_allclose(ahead[0, [0, 2]], [x, crown_z], atol=1e-6)
    trunk_hit = simulate_sweep(FRAME, _cfg(position=(x, y - d, 0.5 * trunk)), seed=seed, appearance=app)
    ahead = trunk_hit[trunk_hit[:, 1] > y - d]
    # the trunk: a 0.15 m cylinder of 8 sides (between the inscribed and the circumscribed radius)
    assert d - 0.15 - 1e-6 <= ahead[0, 1] - (y - d) <= d - 0.15 * math.cos(math.pi / 8) + 1e-6
    assert len(simulate_sweep(FRAME, _cfg(position=(x, y - d, crown_z)), seed=seed)) == 0  # no vegetation asked


def test_camera_and_lidar_place_the_same_objects():
    seed = 5
    app = Appearance(poles=15.0, facades=True, vegetation=8.0)
    scene = build_lidar_scene(FRAME, LidarConfig(num_vehicles=0), seed=seed, appearance=app)
    views = render_views(FRAME, CameraRig.nuscenes((24, 40)), Canvas(), seed=seed, appearance=app)
    for name in ("poles", "facades", "vegetation"):
        assert len(getattr(scene, name)) > 0
        np.testing.assert_array_equal(getattr(scene, name), views[name])
    np.testing.assert_array_equal(scene.facades, place_facades(FRAME, seed=seed))
    np.testing.assert_array_equal(scene.poles, scene_poles(FRAME, seed=seed, spacing=15.0))
    kinds = np.bincount(scene.face_kind, minlength=len(SURFACES))
    assert kinds[SURFACES.index("facade")] == 2 * len(scene.facades)  # one quad per wall piece
    n_trees = int((scene.vegetation[:, 2] > 0).sum())
    assert kinds[SURFACES.index("vegetation")] == 320 * len(scene.vegetation) + 32 * n_trees  # crowns, trunks
    assert kinds[SURFACES.index("pole")] == 32 * len(scene.poles)
    # without an appearance the LiDAR keeps its own pole spacing and has no facades or plants
    plain = build_lidar_scene(FRAME, LidarConfig(num_vehicles=0, pole_spacing=20.0), seed=seed)
    np.testing.assert_array_equal(plain.poles, scene_poles(FRAME, seed=seed, spacing=20.0))
    assert plain.facades.shape == (0, 7) and plain.vegetation.shape == (0, 5)
    with pytest.raises(TypeError, match="appearance: expected an Appearance or None"):
        build_lidar_scene(FRAME, LidarConfig(num_vehicles=0), appearance={"facades": True})


def test_objects_stand_on_the_relief():
    seed, relief = 2, 1.0
    app = Appearance(facades=True, vegetation=6.0)
    scene = build_lidar_scene(FRAME, LidarConfig(num_vehicles=0, pole_spacing=0.0, max_range=40.0), seed=seed,
                              relief=relief, appearance=app)
    from geomap.bev.relief import GroundRelief
    import torch

    surf = GroundRelief.from_seed(seed, relief)

    def ground(x, y):
        return float(surf.height(torch.tensor([x, y], dtype=torch.float64)))

    facade = scene.mesh.faces[scene.face_kind == SURFACES.index("facade")]
    lows = scene.mesh.vertices[facade.ravel()][:, 2].reshape(-1, 3).min(1)
    want = [min(ground(x0, y0), ground(x1, y1)) - 0.3 for x0, y0, x1, y1, *_ in scene.facades for _ in range(2)]
    np.testing.assert_allclose(lows, want, atol=1e-9)  # the cameras' wall base: 0.3 m below its lower corner
    x, y, trunk, radius, _ = scene.vegetation[0]
    veg = scene.mesh.vertices[scene.mesh.faces[scene.face_kind == SURFACES.index("vegetation")].ravel()]
    top = trunk + radius * (0.8 if trunk > 0 else 0.6) + radius + ground(x, y)
    near = np.hypot(veg[:, 0] - x, veg[:, 1] - y) <= radius + 1e-9
    assert veg[near, 2].max() == pytest.approx(top, abs=1e-9)  # the icosphere's top vertex on the crown


def test_the_lidar_input_sees_the_cameras_appearance():
    from geomap.engine.inputs import InputBuilder

    cfg, app = _cfg(position=(0.0, 0.94, 1.84)), Appearance(facades=True)
    canvas = Canvas().resized(64, 32)
    got = InputBuilder("lidar", canvas, lidar=cfg, appearance=app).sample(FRAME, 3)["points"].numpy()
    want = simulate_sweep(FRAME, cfg, canvas=canvas, seed=3, appearance=app)
    assert len(want) == 1 and got.shape == (1, 5)  # the facade's return, in the model's layout (time lag 0)
    np.testing.assert_array_equal(got[:, :4], want[:, :4])
    assert got[0, 4] == 0.0
    assert len(InputBuilder("lidar", canvas, lidar=cfg).sample(FRAME, 3)["points"]) == 0
