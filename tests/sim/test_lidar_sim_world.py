"""One world for camera and LiDAR: the synthetic LiDAR scene holds the facades, trees and bushes (and
poles) of the cameras' Appearance, placed by the same functions for the same seed; ranges by hand."""
import math

import numpy as np
import pytest

from geomap.bev import CameraRig
from geomap.sim import render_views
from geomap.sim.lidar import SURFACES, LidarConfig, build_lidar_scene, simulate_sweep
from geomap.sim import Appearance, place_facades, place_vegetation, scene_poles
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
    from geomap.sim.relief import GroundRelief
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
    from geomap.sim.lidar import _on_sidewalks
    from geomap.sim import SIDEWALK_HEIGHT

    stand = ground(x, y) + SIDEWALK_HEIGHT * bool(_on_sidewalks(scene.sidewalks, [x, y]))  # on the sidewalk: its top
    top = trunk + radius * (0.8 if trunk > 0 else 0.6) + radius + stand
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


def _down(scene, xy):
    """The first hit of a ray straight down from 50 m above each ``(x, y)``: ``(z, surface)``."""
    from geomap.sim.lidar import _cast

    z, kinds = [], []
    for x, y in xy:
        ray, loc, tri = _cast(scene.mesh, np.array([x, y, 50.0]), np.array([[0.0, 0.0, -1.0]]))
        z.append(float(loc[0, 2]))
        kinds.append(SURFACES[scene.face_kind[tri[0]]])
    return np.array(z), kinds


def test_sidewalks_are_raised_slabs_of_the_cameras_pieces():
    from geomap.sim.lidar import _on_sidewalks, _sidewalk_slab
    from geomap.sim import SIDEWALK_HEIGHT, place_sidewalks

    seed = 3
    pieces = place_sidewalks(FRAME, seed=seed)
    scene = build_lidar_scene(FRAME, _cfg(), seed=seed, appearance=Appearance(facades=True))
    assert len(scene.sidewalks) == len(pieces) and all(np.array_equal(a, b) for a, b in zip(scene.sidewalks, pieces))
    gap = float(pieces[0][2, 0] - 5.0)  # the sidewalk's width beyond the boundary at x = 5
    # straight down: on the road the ground (or the curb within 0.15 m of the boundary), on the
    # sidewalk its top, 0.15 m up; beyond the facades' line the ground again
    xs = [2.0, 5.0 + 0.5 * gap, 5.0 + gap - 0.2, 5.0 + gap + 2.0]
    z, kinds = _down(scene, [(x, 0.5) for x in xs])
    assert kinds == ["ground", "sidewalk", "sidewalk", "ground"]
    np.testing.assert_allclose(z, [0.0, SIDEWALK_HEIGHT, SIDEWALK_HEIGHT, 0.0], atol=1e-9)
    assert _on_sidewalks(pieces, np.array([[5.0 + 0.5 * gap, 0.5], [2.0, 0.5]])).tolist() == [True, False]
    # a closed prism: watertight, its volume the piece's area x (height + embedding)
    slab = _sidewalk_slab(pieces[0], SIDEWALK_HEIGHT, None, 1.0)
    (ax, ay), (bx, by) = pieces[0][1] - pieces[0][0], pieces[0][3] - pieces[0][0]
    area = abs(ax * by - ay * bx)  # the parallelogram's area (a rectangle piece)
    assert slab.is_watertight
    assert abs(slab.volume) == pytest.approx(area * (SIDEWALK_HEIGHT + 0.1), rel=1e-9)
    # without facades there are no sidewalks
    plain = build_lidar_scene(FRAME, _cfg(), seed=seed, appearance=Appearance(vegetation=6.0))
    assert plain.sidewalks == [] and "sidewalk" not in {SURFACES[k] for k in np.unique(plain.face_kind)}


def test_sidewalks_follow_the_relief_and_carry_the_plants():
    from geomap.sim import SIDEWALK_HEIGHT, GroundRelief
    from geomap.sim.lidar import _heights

    seed, relief = 3, 1.0
    app = Appearance(facades=True, vegetation=6.0)
    scene = build_lidar_scene(FRAME, _cfg(ground_step=0.5), seed=seed, relief=relief, appearance=app)
    surface = GroundRelief.from_seed(seed, relief)  # the scene's relief, as the cameras'
    assert scene.world.relief == surface and not scene.world.flat
    gap = float(scene.sidewalks[0][2, 0] - 5.0)
    xy = np.array([(5.0 + f * gap, y) for f in (0.3, 0.6) for y in (-20.0, -3.0, 11.0, 24.0)])
    z, kinds = _down(scene, xy)
    assert set(kinds) == {"sidewalk"}
    # vertices at the exact height every 0.5 m, linear between: within a few millimetres
    np.testing.assert_allclose(z, _heights(surface, xy) + SIDEWALK_HEIGHT, atol=5e-3)
    assert np.ptp(z) > 0.05  # the relief is visible on the sidewalk
    # a trunk on the sidewalk stands on its top: its lowest vertex is the slab's height there
    trees = scene.vegetation[scene.vegetation[:, 2] > 0]
    x, y = trees[0, :2]
    near = scene.mesh.vertices[scene.mesh.faces[scene.face_kind == SURFACES.index("vegetation")].ravel()]
    near = near[np.hypot(near[:, 0] - x, near[:, 1] - y) < 0.16]  # the trunk's cylinder
    assert near[:, 2].min() == pytest.approx(float(_heights(surface, [x, y])) + SIDEWALK_HEIGHT, abs=1e-9)


def test_sweep_sees_the_sidewalk_brighter_than_asphalt():
    seed = 3
    cfg = LidarConfig(dropout=0.0, range_noise_m=0.0, intensity_noise=0.0, num_vehicles=0, pole_spacing=0.0,
                      beams=16, azimuth_step_deg=2.0)
    pts = simulate_sweep(FRAME, cfg, seed=seed, appearance=Appearance(facades=True))
    from geomap.sim import place_sidewalks
    from geomap.sim.lidar import _on_sidewalks

    pieces = place_sidewalks(FRAME, seed=seed)
    gap = float(pieces[0][2, 0] - 5.0)  # the facades stand at x = 5 + gap, the outer edge
    on = _on_sidewalks(pieces, pts[:, :2]) & (pts[:, 0] > 5.3) & (pts[:, 0] < 5.0 + gap - 0.1)
    low = pts[:, 2] < 0.5
    assert (on & low).sum() > 10
    np.testing.assert_allclose(pts[on & low, 2], 0.15, atol=1e-5)  # the slab's top
    road = (pts[:, 0] < 4.0) & (pts[:, 0] > 0.5) & low
    assert pts[on & low, 3].mean() > 1.5 * pts[road, 3].mean()
