"""``slam export``: KITTI and PLY files read back by evo and Open3D give the map's numbers."""

import subprocess
import sys

import numpy as np
import pytest

from geometry.camera import PinholeCamera
from geometry.se3 import planar_pose
from geometry.walls import WallModel
from landmarks import Landmark, Patch, Region
from slam.frontend import Keyframe
from slam.map.export import LANDMARK_COLOUR, LOOK_ALIKE_COLOUR, MAX_WALL_POINTS, WALL_COLOUR, map_points
from slam.map.store import MapData, load_map, save_map


def slam(*args):
    return subprocess.run([sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True)


def _landmark(i: int, keyframe: int, points: np.ndarray, distinctive: bool) -> Landmark:
    region = Region(
        center=np.array([10.0, 20.0]), shape=np.eye(2) * 25, scale=5.0, saliency=1.0, detector="mst-laf"
    )
    patch = Patch(pixels=np.zeros((60, 60), np.float32), image_T_patch=np.eye(3))
    return Landmark(
        id=i, keyframe=keyframe, region=region, patch=patch, descriptors=np.full((1, 225), 1 / 15),
        points_3d=points, points_patch=np.zeros((len(points), 2)), distinctive=distinctive,
    )  # fmt: skip


@pytest.fixture
def small_map(tmp_path):
    """A map of three keyframes, two landmarks (one a look-alike) and one 2 m x 1 m wall."""
    poses = [planar_pose(x, 0.5 * x, 0.3 * x, 1.2) for x in (0.0, 1.0, 2.0)]
    data = MapData(
        source="test:export",
        camera=PinholeCamera.from_fov(320, 240, 70),
        config={},
        keyframes=[
            Keyframe(
                id=i, frame_index=3 * i, timestamp=10.0 + i, odometry_pose=T, gt_pose=T, path_length=float(i)
            )
            for i, T in enumerate(poses)
        ],
        optimized_poses=poses,
        landmarks=[
            _landmark(0, 1, np.array([[0.0, 0.0, 2.0], [0.1, -0.2, 2.5]]), True),
            _landmark(1, 2, np.array([[0.3, 0.1, 4.0]]), False),
        ],
        walls=WallModel.from_dict({"walls": [{"start": [0, 2], "end": [2, 2], "height": 1.0, "name": "w"}]}),
        summary={"frames": 9},
    )
    path = tmp_path / "map.db"
    save_map(path, data)
    return path


def test_kitti_export_reads_back_with_evo(small_map, tmp_path):
    from evo.tools import file_interface

    out = tmp_path / "est.kitti"
    res = slam("export", str(small_map), "--kitti", str(out))
    assert res.returncode == 0, res.stderr
    path = file_interface.read_kitti_poses_file(str(out))
    np.testing.assert_allclose(path.poses_se3, load_map(small_map).optimized_poses, atol=1e-12)


def test_ply_export_reads_back_with_open3d(small_map, tmp_path):
    import open3d as o3d

    out = tmp_path / "map.ply"
    res = slam("export", str(small_map), "--ply", str(out), "--tum", str(tmp_path / "t.tum"))
    assert res.returncode == 0, res.stderr
    cloud = o3d.io.read_point_cloud(str(out))
    points, colours = np.asarray(cloud.points), np.asarray(cloud.colors)
    data = load_map(small_map)
    expected, _, counts = map_points(data)
    assert counts == {"landmark_points": 3, "wall_points": len(points) - 3 - 3, "trajectory_points": 3}
    np.testing.assert_allclose(points, expected, atol=1e-9)
    # landmark points are in their anchor camera's frame: the world point is pose @ p
    T = data.optimized_poses[1]
    np.testing.assert_allclose(points[0], T[:3, :3] @ [0.0, 0.0, 2.0] + T[:3, 3], atol=1e-9)
    np.testing.assert_allclose(colours[0], LANDMARK_COLOUR, atol=1 / 255)
    np.testing.assert_allclose(colours[2], LOOK_ALIKE_COLOUR, atol=1 / 255)
    wall = points[np.all(np.abs(colours - WALL_COLOUR) < 1 / 255, axis=1)]
    assert np.allclose(wall[:, 1], 2.0) and wall[:, 0].min() == 0 and wall[:, 0].max() == 2.0
    assert wall[:, 2].min() == 0 and wall[:, 2].max() == pytest.approx(1.0)


def test_export_needs_an_output_and_an_optimized_map(small_map, tmp_path):
    res = slam("export", str(small_map))
    assert res.returncode == 2 and "--kitti" in res.stderr and "--ply" in res.stderr
    res = slam("export", str(small_map), "--ply", str(tmp_path / "no" / "dir.ply"))
    assert res.returncode == 2 and "cannot write" in res.stderr


def _distance_to_walls(points: np.ndarray, walls) -> np.ndarray:
    """Horizontal distance of each point to the nearest wall segment (walls are vertical planes)."""
    out = []
    for w in walls:
        a, b = np.asarray(w.start, float), np.asarray(w.end, float)
        s = np.clip((points[:, :2] - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        out.append(np.linalg.norm(points[:, :2] - (a + s[:, None] * (b - a)), axis=1))
    return np.min(out, axis=0)


@pytest.mark.slow
def test_mesh_export_lies_on_the_hallway_surfaces(small_hallway_map, tmp_path):
    """The TSDF mesh of the rendered hallway's depth along the optimized trajectory lies on its
    walls, floor and ceiling, up to the optimized trajectory's error (at most 0.15 m here)."""
    import open3d as o3d

    out = tmp_path / "mesh.ply"
    res = slam("export", str(small_hallway_map), "--mesh", str(out))
    assert res.returncode == 0 and res.stderr == "", res.stderr  # no progress line when not a terminal
    mesh = o3d.io.read_triangle_mesh(str(out))
    v = np.asarray(mesh.vertices)
    assert len(v) > 10000 and len(mesh.triangles) > 10000
    walls = load_map(small_hallway_map).walls.walls
    to_walls = _distance_to_walls(v, walls)
    height = walls[0].height
    to_surface = np.minimum(to_walls, np.minimum(np.abs(v[:, 2]), np.abs(v[:, 2] - height)))
    # measured: median 0.015 m, 95th percentile 0.085 m; 23 % of the vertices within 3 cm of a wall
    assert np.median(to_surface) < 0.04
    assert np.percentile(to_surface, 95) < 0.15
    assert (to_walls < 0.03).mean() > 0.1  # the walls are there, not only the floor and ceiling
    assert np.asarray(mesh.vertex_colors).std() > 0.02  # coloured from the images (posters)


def test_mesh_export_needs_an_rgbd_sequence_it_can_reopen(small_map, tmp_path):
    import cv2

    res = slam("export", str(small_map), "--mesh", str(tmp_path / "m.ply"))
    assert res.returncode == 2 and "--mesh" in res.stderr and "test:export" in res.stderr, res.stderr
    assert "re-open" in res.stderr
    # an image folder (no depth) as the map's source
    folder = tmp_path / "frames"
    folder.mkdir()
    data = load_map(small_map)
    for i in range(7):
        cv2.imwrite(str(folder / f"{i:04d}.png"), np.full((240, 320), 40 * i, np.uint8))
    c = data.camera
    (folder / "calibration.txt").write_text(f"{c.fx} {c.fy} {c.cx} {c.cy}\n")
    data.source = f"folder:{folder}?odometry=gt-noisy:0?sigma_d_frac=0.1"
    save_map(tmp_path / "folder.db", data)
    res = slam("export", str(tmp_path / "folder.db"), "--mesh", str(tmp_path / "m.ply"))
    assert res.returncode == 2 and "no depth images" in res.stderr and str(folder) in res.stderr, res.stderr
    assert not (tmp_path / "m.ply").exists()
    # a sequence moved away since the run
    data.source = f"tum:{tmp_path / 'gone'}"
    save_map(tmp_path / "gone.db", data)
    res = slam("export", str(tmp_path / "gone.db"), "--mesh", str(tmp_path / "m.ply"))
    assert res.returncode == 2 and "no such file or directory" in res.stderr, res.stderr


def test_walls_far_beyond_the_floorplan_give_points_or_none_but_no_error():
    from types import SimpleNamespace

    walls = WallModel.from_dict({"walls": [
        {"start": [1.3407807929942597e154, 0.0], "end": [0.0, 0.0], "height": 1.0, "name": "far"},  # fuzz's
        {"start": [-1.7e308, 0.0], "end": [1.7e308, 0.0], "height": 2.0, "name": "past float range"},
        {"start": [0.0, 2.0], "end": [2.0, 2.0], "height": 1.0, "name": "sound"},
    ]})  # fmt: skip
    data = SimpleNamespace(landmarks=[], walls=walls, optimized_poses=[np.eye(4)], keyframes=[])
    points, _, counts = map_points(data)
    assert np.isfinite(points).all()
    # the far wall is sampled coarsely (at most the cap), the one past float range not at all
    sound = 41 * 21  # 2 m x 1 m every 5 cm
    assert sound < counts["wall_points"] <= sound + MAX_WALL_POINTS
