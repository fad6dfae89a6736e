"""3D export: ribbon/polygon geometry against shapely, the AV2 ground surface against the logged drive."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
import trimesh

from geomap.bev import AV2_EGO_HEIGHT, GroundSurface, build_scene, export_glb, ground_heights
from geomap.bev.export3d import Y_UP
from geomap.data import MapElement, MapFrame

AV2_LOG = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
LOG_ID = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def frame():
    return MapFrame(gt=[MapElement(0, [[0.0, -20.0], [0.0, 0.0], [3.0, 20.0]]),
                        MapElement(1, [[-6.0, 10.0], [6.0, 10.0], [6.0, 13.0], [0.0, 14.0], [-6.0, 13.0]]),
                        MapElement(2, [[7.0, -30.0], [7.0, 30.0]]),
                        MapElement(0, [[1.0, 1.0]])])  # degenerate: skipped


def tri_area(mesh):
    return float(mesh.area)


class TestBuildScene:
    def test_geometries_and_areas(self):
        scene = build_scene(frame())
        assert sorted(scene.geometry) == ["000_divider", "001_ped_crossing", "002_boundary", "ground"]
        div = scene.geometry["000_divider"]
        length = 20.0 + float(np.hypot(3.0, 20.0))
        # a ribbon of width 0.15 along the polyline: area = width x length, up to the miter at the bend
        assert tri_area(div) == pytest.approx(0.15 * length, rel=2e-3)
        poly = scene.geometry["001_ped_crossing"]
        ref = shapely.Polygon(frame().gt[1].points).area
        assert tri_area(poly) == pytest.approx(ref, rel=1e-9)
        # upward normals, flat at the paint lift
        assert bool((poly.face_normals[:, 2] > 0.999).all()) and bool((div.face_normals[:, 2] > 0.999).all())
        assert np.allclose(poly.vertices[:, 2], 0.03)
        b = scene.geometry["002_boundary"]
        assert np.allclose(b.bounds, [[6.85, -30.0, 0.03], [7.15, 30.0, 0.03]])
        g = scene.geometry["ground"]
        assert np.allclose(g.bounds, [[-15, -30, 0], [15, 30, 0]]) and tri_area(g) == pytest.approx(1800.0)

    def test_concave_polygon_triangulation(self):
        # an L-shaped ring: the constrained triangulation must not fill the notch
        ring = [[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]]
        scene = build_scene(MapFrame(gt=[MapElement(1, ring)]), ground_mesh=False)
        assert tri_area(scene.geometry["000_ped_crossing"]) == pytest.approx(7.0)

    def test_exception(self):
        with pytest.raises(TypeError, match="frame"):
            build_scene([])
        with pytest.raises(ValueError, match="ego_pose"):
            surf = GroundSurface(np.zeros((2, 2)), np.eye(2), np.zeros(2), 1.0)
            build_scene(frame(), ground=surf)
        with pytest.raises(ValueError, match="class id 9"):
            build_scene(MapFrame(gt=[MapElement(9, [[0, 0], [1, 1]])]))


def test_glb_round_trip(tmp_path):
    p = export_glb(frame(), tmp_path / "sub" / "f.glb")
    loaded = trimesh.load(p)
    assert isinstance(loaded, trimesh.Scene)
    assert sorted(loaded.geometry) == ["000_divider", "001_ped_crossing", "002_boundary", "ground"]
    # Y-up: glTF (X, Y, Z) = (x, z, -y); the boundary at x = 7 spans y in [-30, 30]
    dumped = {n: loaded.geometry[n].copy().apply_transform(loaded.graph[n][0]) for n in loaded.graph.nodes_geometry}
    b = dumped["002_boundary"].bounds
    assert np.allclose(b, [[6.85, 0.03, -30.0], [7.15, 0.03, 30.0]], atol=1e-5)
    orig = build_scene(frame()).geometry["001_ped_crossing"]
    assert np.allclose(np.sort(dumped["001_ped_crossing"].vertices, axis=0),
                       np.sort(trimesh.transform_points(orig.vertices, Y_UP), axis=0), atol=1e-5)


@pytest.mark.skipif(not AV2_LOG.exists(), reason=f"Argoverse 2 sample log not found at {AV2_LOG}")
class TestAV2Ground:
    @staticmethod
    def poses():
        import pyarrow.feather as feather
        from kornia.geometry.conversions import quaternion_to_rotation_matrix
        import torch

        t = feather.read_table(AV2_LOG / "city_SE3_egovehicle.feather").to_pydict()
        q = torch.tensor([t["qw"], t["qx"], t["qy"], t["qz"]], dtype=torch.float64).T
        r = quaternion_to_rotation_matrix(q).numpy()
        out = np.tile(np.eye(4), (len(r), 1, 1))
        out[:, :3, :3] = r
        out[:, :3, 3] = np.stack([t["tx_m"], t["ty_m"], t["tz_m"]], 1)
        return out

    @staticmethod
    def surface():
        return GroundSurface.load(AV2_LOG / "map" / f"{LOG_ID}_ground_height_surface____PIT.npy",
                                  AV2_LOG / "map" / f"{LOG_ID}___img_Sim2_city.json")

    def test_heights_follow_the_logged_drive(self):
        """The road under later logged ego poses, seen from the first pose's ego frame, is where
        the exported ground is: the later ego origin minus AV2_EGO_HEIGHT. The road rises by
        0.55 m in the (pitched) first ego frame over the drive, so a flat export would be off by
        that much."""
        poses = self.poses()
        surf = self.surface()
        f0 = MapFrame(ego_pose=poses[0])
        inv0 = np.linalg.inv(poses[0])
        xy, want = [], []
        for k in range(200, len(poses), 300):
            p = inv0 @ poses[k][:, 3]  # AV2 ego of pose 0: x forward, y left
            xy.append([-p[1], p[0]])
            want.append(p[2] - AV2_EGO_HEIGHT + AV2_EGO_HEIGHT)  # the road under pose k, geomap z
        xy = np.array(xy)
        got = ground_heights(f0, surf, xy)
        assert np.abs(got - np.array(want)).max() < 0.1  # 0.29-0.37 m axle heights, float16 raster
        assert np.ptp(want) > 0.4
        assert abs(float(ground_heights(f0, surf, np.zeros((1, 2)))[0])) < 0.1  # under the car: ~0

    def test_cli_export_on_ground(self, tmp_path):
        import json

        from geomap.cli import main

        pose = self.poses()[0]
        f = MapFrame(gt=[MapElement(0, [[0.0, -25.0], [0.0, 25.0]]), MapElement(1, [[-4, 8], [4, 8], [4, 11], [-4, 11]])],
                     ego_pose=pose, sample_token="t0")
        frames = tmp_path / "frames.json"
        frames.write_text(json.dumps([f.to_toolkit()]))
        out = tmp_path / "f.glb"
        rc = main(["export3d", str(frames), "--frame", "0", "--out", str(out), "--quiet",
                   "--ground-height", str(AV2_LOG / "map" / f"{LOG_ID}_ground_height_surface____PIT.npy"),
                   "--sim2", str(AV2_LOG / "map" / f"{LOG_ID}___img_Sim2_city.json")])
        assert rc == 0
        scene = trimesh.load(out)
        assert sorted(scene.geometry) == ["000_divider", "001_ped_crossing", "ground"]
        g = scene.geometry["ground"].copy().apply_transform(scene.graph["ground"][0])
        heights = g.vertices[:, 1]  # Y-up
        assert np.ptp(heights) > 0.5  # not flat: the road climbs along the drive
        d = scene.geometry["000_divider"].copy().apply_transform(scene.graph["000_divider"][0])
        far_end = d.vertices[np.argmin(d.vertices[:, 2])]  # glTF Z = -y: a corner of the y = 25 end
        ref = ground_heights(f, self.surface(), np.array([[far_end[0], 25.0]]))[0] + 0.03
        assert far_end[1] == pytest.approx(ref, abs=1e-4)
