import numpy as np
import pytest

from geometry.camera import PinholeCamera
from geometry.se3 import body_T_camera, invert, planar_pose, pose_distance, relative
from geometry.triangulation import projection_matrix, triangulate_points
from geometry.walls import WallModel


def test_camera_project_backproject_roundtrip():
    cam = PinholeCamera.from_fov(320, 240, 70)
    rng = np.random.default_rng(1)
    p = np.c_[rng.uniform(-1, 1, (20, 2)), rng.uniform(1, 5, 20)]
    uv, z = cam.project(p)
    np.testing.assert_allclose(cam.backproject(uv, z), p, atol=1e-12)
    assert cam.K[0, 0] == pytest.approx(160 / np.tan(np.radians(35)))


def test_forward_camera_looks_along_body_x():
    T = planar_pose(1.0, 2.0, np.pi / 2) @ body_T_camera(1.2)
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)  # optical axis = heading
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # image down = world down
    np.testing.assert_allclose(T[:3, 3], [1, 2, 1.2])
    d, a = pose_distance(T, T @ invert(relative(T, T)))
    assert d == pytest.approx(0) and a == pytest.approx(0, abs=1e-6)


def test_triangulation_recovers_points_from_three_views():
    cam = PinholeCamera.from_fov(320, 240, 70)
    poses = [planar_pose(0.3 * k, 0.0, 0.02 * k) @ body_T_camera(1.2) for k in range(3)]
    X = np.array([[3.0, 1.0, 1.5], [4.0, -1.1, 0.5], [5.0, 1.1, 2.0], [2.5, -1.0, 1.0]])
    Ps = [projection_matrix(cam.K, T) for T in poses]
    obs = []
    for T in poses:
        Xc = (X - T[:3, 3]) @ T[:3, :3]
        obs.append(cam.project(Xc)[0])
    Xhat, err = triangulate_points(Ps, obs)
    np.testing.assert_allclose(Xhat, X, atol=1e-8)
    assert err.max() < 1e-6
    # A view that disagrees by 50 pixels shows up in the reprojection errors.
    _, errbad = triangulate_points(Ps, [*obs[:2], obs[2] + 50.0])
    assert np.all(errbad.max(axis=1) > 5)


def test_wall_model_json_roundtrip_and_errors(tmp_path):
    wm = WallModel.from_dict({"walls": [{"start": [0, 0], "end": [4, 0], "height": 2.6, "name": "south"}]})
    p = tmp_path / "plan.json"
    wm.save(p)
    assert WallModel.load(p) == wm
    np.testing.assert_allclose(wm.walls[0].normal, [0, 1])
    bad = tmp_path / "bad.json"
    bad.write_text('{"walls": [{"start": [0, 0], "height": 2}]}')
    with pytest.raises(ValueError, match=r"bad\.json: wall 0"):
        WallModel.load(bad)


def test_revisited_stretches_split_runs_evenly():
    from slam.evaluation.trajectory import revisited_stretches

    # Two laps of a 20 m circle, keyframes 0.5 m apart.
    n = 40
    poses, path = [], []
    for k in range(2 * n + 1):
        a = 2 * np.pi * k / n
        poses.append(planar_pose(20 / (2 * np.pi) * np.cos(a), 20 / (2 * np.pi) * np.sin(a), a + np.pi / 2))
        path.append(0.5 * k)
    st = revisited_stretches(poses, path, min_separation_m=8.0, stretch_length_m=10.0)
    # Keyframes 39..80 revisit (39 is 0.5 m from 0): one 20.5 m run, cut into two equal stretches.
    assert [len(s) for s in st] == [21, 21]
    assert st[0][0] == n - 1 and st[-1][-1] == 2 * n
