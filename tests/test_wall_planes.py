"""Walls from depth: vertical planes by Open3D RANSAC, OrientedPlane3 walls and factors, end to end."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from geometry.camera import PinholeCamera
from geometry.wall_planes import (
    PlaneParams,
    depth_to_points,
    fit_plane,
    merge_planes,
    plane_difference,
    plane_to_camera,
    plane_to_world,
    segment_planes,
    wall_planes,
)
from slam.config import RunConfig, WallConfig
from slam.frontend import Frontend
from slam.io import open_sequence
from slam.io.sequence import Frame, with_depth_noise
from slam.pipeline import run_sequence
from slam.walls.planes import (
    PlaneObservation,
    _refine,
    plane_factor,
    rigid_alignment,
    true_wall_errors,
)

SMALL = "synthetic:hallway?size=small&laps=2&seed=0"
CAMERA = PinholeCamera.from_fov(320, 240, 70.0)
# A level camera looking along world +x: camera x = world -y, y = world -z (down), z = world +x.
LOOKING_X = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


@pytest.fixture(scope="module")
def hallway_frames():
    """Frames 0, 40, 80, 120 of the small hallway, with 1 % depth noise."""
    seq = with_depth_noise(open_sequence(SMALL), 0.01, seed=0)
    frames = []
    for f in seq:
        if f.index % 40 == 0:
            frames.append(f)
        if f.index >= 120:
            break
    return seq, frames


def test_planes_of_rendered_hallway_frames_match_the_true_walls(hallway_frames):
    seq, frames = hallway_frames
    truth = wall_planes(seq.wall_model)
    angles, offsets = [], []
    for f in frames:
        planes = segment_planes(f.depth, seq.camera)
        assert planes, f"no plane in frame {f.index}"
        true_cam = [plane_to_camera(w, f.gt_pose) for w in truth]
        for p in planes:
            assert p.d > 0 and abs(p.normal[1]) < np.sin(np.radians(5))  # facing the camera, vertical
            a, o = min(
                (plane_difference(p.coefficients, t) for t in true_cam), key=lambda e: e[0] + 10 * e[1]
            )
            angles.append(a)
            offsets.append(o)
    # Measured (1 % depth noise, these 4 frames, 9 planes): angle median 0.15 deg, max 0.39 deg;
    # offset median 4 mm, max 1.2 cm.  Over every 10th of 260 frames: max 1.1 deg, 3.4 cm.
    assert len(angles) >= 8
    assert np.median(angles) < 0.4 and max(angles) < 1.5
    assert np.median(offsets) < 0.01 and max(offsets) < 0.05


def test_fit_plane_sigmas_match_the_spread_of_repeated_fits():
    """The fit's sigmas are the standard deviations of the plane over noise draws (independent points)."""
    rng = np.random.default_rng(1)
    params = PlaneParams(depth_sigma_fraction=0.01)
    uv = np.c_[rng.uniform(0, 319, 500), rng.uniform(0, 239, 500)]
    # the wall x_world = 3 seen from the origin, looking along +x: z_cam = 3 for all pixels
    true = plane_to_camera(np.array([-1.0, 0, 0, 3.0]), pose(LOOKING_X, [0, 0, 0]))
    normals, ds, sigmas = [], [], []
    for _ in range(200):
        X3 = CAMERA.backproject(uv, 3.0)
        X3 *= (1 + 0.01 * rng.standard_normal(len(X3)))[:, None]  # noise along the ray, 1 % of range
        p = fit_plane(X3, params)
        normals.append(p.normal)
        ds.append(p.d)
        sigmas.append(p.sigmas)
    normals, ds, sigmas = np.array(normals), np.array(ds), np.array(sigmas)
    assert np.abs(normals.mean(axis=0) - true[:3]).max() < 1e-3 and abs(ds.mean() - true[3]) < 1e-3
    tilt = np.degrees(np.arccos(np.clip(normals @ true[:3], -1, 1)))
    # the normal's two tangent directions together: E[angle^2] = 2 sigma^2 (isotropic; the
    # reported sigma is the larger one, so at most that)
    assert 0.5 < np.sqrt(np.mean(np.radians(tilt) ** 2) / 2) / sigmas[:, 0].mean() <= 1.2
    assert 0.7 < ds.std() / sigmas[:, 2].mean() < 1.3


def test_plane_transforms_agree_with_gtsam():
    rng = np.random.default_rng(2)
    T = gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(size=3)), rng.normal(size=3))
    world = np.r_[(n := rng.normal(size=3)) / np.linalg.norm(n), 1.7]
    cam = plane_to_camera(world, T.matrix())
    assert np.allclose(cam, gtsam.OrientedPlane3(world).transform(T).planeCoefficients(), atol=1e-12)
    assert np.allclose(plane_to_world(cam, T.matrix()), world, atol=1e-12)


def test_merge_planes_groups_by_normal_and_offset():
    planes = np.array(
        [[0, 1, 0, 1.1], [0, 1, 0, 1.15], [0, -1, 0, 1.1], [0, 1, 0, -3.9], [0.05, 0.9987, 0, 1.12]]
    )
    walls, labels = merge_planes(planes, np.array([10, 5, 8, 4, 1]), max_angle_deg=5, max_offset_m=0.15)
    assert labels.tolist() == [0, 0, 1, 2, 0] and len(walls) == 3
    assert np.allclose(np.linalg.norm(walls[:, :3], axis=1), 1)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="depth image must be 240x320"):
        depth_to_points(np.ones((10, 10)), CAMERA)
    with pytest.raises(ValueError, match="up must be a non-zero 3-vector"):
        segment_planes(np.ones((240, 320)), CAMERA, up=(0, 0, 0))
    with pytest.raises(ValueError, match="min_depth_m < max_depth_m"):
        PlaneParams(min_depth_m=5.0, max_depth_m=1.0)


def test_oriented_plane_factors_recover_a_perturbed_pose():
    """Three walls (corridor sides and the end wall) seen from a pose pulled 0.3 m / 5 deg away."""
    walls = [np.array([0, 1.0, 0, 1.1]), np.array([0, -1.0, 0, 1.1]), np.array([-1.0, 0, 0, 5.0])]
    truth = pose(LOOKING_X, [1.0, 0.2, 1.2])
    seen = [plane_to_camera(w, truth) for w in walls]
    yaw = gtsam.Rot3.Yaw(np.radians(5)).matrix()
    predicted = pose(yaw @ LOOKING_X, [1.3, -0.1, 1.2])  # the walls do not see height: keep it
    cfg = WallConfig()

    class Seen:  # what _refine reads of a Plane
        def __init__(self, c):
            self.coefficients, self.sigmas = c, np.array([1e-3, 1e-3, 1e-3])

    refined = _refine(predicted, np.diag([1.0] * 6), [Seen(c) for c in seen], {0: 0, 1: 1, 2: 2}, walls, cfg)
    assert np.abs(refined[:3, 3] - truth[:3, 3]).max() < 1e-3
    assert np.abs(refined[:3, :3] - truth[:3, :3]).max() < 1e-4

    # The same with the walls as variables: two poses, odometry between them, walls from the first.
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    second = truth @ pose(np.eye(3), [0, 0, 1.0])  # 1 m further along the corridor
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(truth), gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
    step = gtsam.Pose3(np.linalg.inv(truth) @ second)
    graph.add(gtsam.BetweenFactorPose3(X(0), X(1), step, gtsam.noiseModel.Isotropic.Sigma(6, 0.5)))
    for i, T in enumerate((truth, second)):
        for j, w in enumerate(walls):
            obs = PlaneObservation(i, j, plane_to_camera(w, T), np.array([0.003, 0.003, 0.01]))
            graph.add(plane_factor(X(i), L(j), obs))
    values.insert(X(0), gtsam.Pose3(truth))
    values.insert(X(1), gtsam.Pose3(predicted @ pose(np.eye(3), [0, 0, 1.0])))
    for j, w in enumerate(walls):
        values.insert(L(j), gtsam.OrientedPlane3(w + np.r_[0, 0, 0, 0.2]))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    assert np.abs(result.atPose3(X(1)).matrix() - second).max() < 1e-3
    for j, w in enumerate(walls):
        assert np.allclose(result.atOrientedPlane3(L(j)).planeCoefficients(), w, atol=1e-3)


def test_walls_from_depth_need_depth():
    cfg = RunConfig()
    cfg.walls.enabled, cfg.walls.source = True, "depth"
    fe = Frontend(CAMERA, cfg)
    frame = Frame(0, 0.0, np.zeros((240, 320), np.uint8), CAMERA, depth=None, odometry_pose=np.eye(4))
    with pytest.raises(ValueError, match=r"frame 0 has no depth image.*RGB-D"):
        fe.process(frame)
    cfg.walls.source = "lidar"
    with pytest.raises(ValueError, match="unknown \\[walls\\] source 'lidar'"):
        Frontend(CAMERA, cfg)


@pytest.fixture(scope="module")
def planes_map(tmp_path_factory):
    cfg = RunConfig()
    cfg.walls.enabled, cfg.walls.source, cfg.loops.enabled = True, "depth", False
    out = tmp_path_factory.mktemp("planes") / "map.db"
    return run_sequence(with_depth_noise(open_sequence(SMALL), 0.01, seed=0), out, cfg), out


@pytest.fixture(scope="module")
def planes_run(planes_map):
    return planes_map[0]


@pytest.mark.slow
def test_map_file_keeps_the_walls_and_every_plane_factor(planes_map):
    from slam.map.report import text_summary
    from slam.map.store import load_map

    run, path = planes_map
    s, data = run.summary, load_map(path)
    assert len(data.wall_planes) == s["wall_planes"]
    assert len(data.wall_plane_factors) == s["wall_plane_factors"]
    np.testing.assert_allclose(data.wall_planes, s["wall_planes_estimated"], atol=1e-5)
    counts = np.bincount([f.wall for f in data.wall_plane_factors], minlength=len(data.wall_planes))
    assert counts.tolist() == s["wall_plane_observations"]
    # chi-square at the optimum: the factors agree with the optimized poses and walls (3 dof each)
    chi2 = np.array([f.chi2 for f in data.wall_plane_factors])
    assert np.isfinite(chi2).all() and np.median(chi2) < 3.0
    assert f"wall_plane {len(chi2)}" in text_summary(data, path)
    # each row rebuilds its factor: its error at the stored optimum is the stored chi-square / 2
    for f in data.wall_plane_factors[::10]:
        values = gtsam.Values()
        values.insert(X(f.keyframe), gtsam.Pose3(data.optimized_poses[f.keyframe]))
        values.insert(L(f.wall), gtsam.OrientedPlane3(data.wall_planes[f.wall]))
        obs = PlaneObservation(f.keyframe, f.wall, f.plane, f.sigmas)
        error = plane_factor(X(f.keyframe), L(f.wall), obs).error(values)
        assert error == pytest.approx(0.5 * f.chi2, rel=1e-9)


@pytest.mark.slow
def test_depth_planes_alone_cut_the_trajectory_error(planes_run):
    s = planes_run.summary
    assert s["walls_source"] == "depth" and s["wall_lines"] is False and s["graph_init"] == "tracked"
    assert s["loop_hypotheses"] == 0
    # Measured (seed 0, 1 % depth noise): ATE 0.263 m -> 0.0086 m (31x) with 348 plane factors on
    # all 159 keyframes, 10 walls (the 8 true ones and 2 single observations of bad fits).
    assert s["wall_plane_keyframes"] >= 0.9 * s["keyframes"]
    assert 8 <= s["wall_planes"] <= 14
    assert s["ate_optimized_m"] <= s["ate_odometry_m"] / 10


@pytest.mark.slow
def test_walls_seen_from_several_keyframes_are_the_true_walls(planes_run):
    s = planes_run.summary
    aligned = rigid_alignment(planes_run.backend.poses, [k.gt_pose for k in planes_run.frontend.keyframes])
    truth = wall_planes(open_sequence(SMALL).wall_model)
    errors = true_wall_errors([np.array(w) for w in s["wall_planes_estimated"]], truth, aligned)
    seen = [e for e, n in zip(errors, s["wall_plane_observations"], strict=True) if n >= 5]
    # Measured: the 8 true walls, each once; angle <= 0.19 deg, offset <= 1.9 cm (aligned as for the ATE).
    assert sorted(e[0] for e in seen) == list(range(len(truth)))
    assert max(e[1] for e in seen) < 0.5 and max(e[2] for e in seen) < 0.04


def _visible_walls(walls, T: np.ndarray, max_range: float = 8.0) -> list[int]:
    """Walls hit by rays across the camera's horizontal field of view (2D ray casting)."""
    c = T[:2, 3]
    hit = set()
    for u in np.linspace(0, CAMERA.width - 1, 33):
        ray = T[:3, :3] @ np.r_[(u - CAMERA.cx) / CAMERA.fx, 0.0, 1.0]
        r = ray[:2] / np.linalg.norm(ray[:2])
        best, which = max_range, None
        for j, w in enumerate(walls.walls):
            a, b = np.asarray(w.start), np.asarray(w.end)
            M = np.c_[r, a - b]
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            s, t = np.linalg.solve(M, a - c)
            if 0 < s < best and 0 <= t <= 1:
                best, which = s, j
        if which is not None:
            hit.add(which)
    return sorted(hit)


@pytest.mark.parametrize("smoothing", [True, False])
def test_tracked_walls_from_exact_planes_fix_the_drift(smoothing):
    """The factor-graph part alone: planes of the visible true walls (plus 1 cm / 0.3 deg noise) at
    the small hallway's keyframes, its drifting odometry; no rendering, no Open3D."""
    from geometry.wall_planes import Plane
    from slam.backend.graph import make_factors
    from slam.config import KeyframeConfig
    from slam.evaluation.trajectory import ate_rmse
    from slam.frontend import select_keyframe
    from slam.sim.hallway import HallwayConfig, corridor_walls, hallway_trajectory
    from slam.walls.planes import optimize_with_walls, track_planes, wall_plane_graph, wall_values

    hc = HallwayConfig(size="small")
    traj, model = hallway_trajectory(hc), corridor_walls(hc)
    truth = wall_planes(model)
    keep, last = [], None
    for i, T in enumerate(traj.odometry_poses):
        if select_keyframe(last, T, KeyframeConfig()):
            keep.append(i)
            last = T
    gt, odo = traj.gt_poses[keep], list(traj.odometry_poses[keep])
    rng = np.random.default_rng(0)
    planes = []
    for T in gt:
        seen = []
        for j in _visible_walls(model, T):
            p = plane_to_camera(truth[j], T)
            n = p[:3] + np.radians(0.3) * rng.standard_normal(3) * [1, 0, 1]  # stays vertical
            seen.append(Plane(n / np.linalg.norm(n), p[3] + 0.01 * rng.standard_normal(), 500, 0.01,
                              np.array([np.radians(0.1)] * 2 + [0.003]), np.zeros(3)))  # fmt: skip
        planes.append(seen)
    cfg = RunConfig()
    path = np.r_[0, np.cumsum(np.linalg.norm(np.diff(traj.odometry_poses[:, :3, 3], axis=0), axis=1))]
    factors = make_factors(odo, list(path[keep]), [], cfg.graph)
    steps = [np.eye(6)] + [f.covariance for f in factors if f.kind == "odometry"]
    obs, walls, tracked = track_planes(planes, odo, steps, cfg.walls, smoothing=smoothing)
    be, estimated = optimize_with_walls(
        factors, cfg.graph, wall_plane_graph(obs), tracked, wall_values(walls)
    )
    ts = list(range(len(gt)))
    # Measured: 8 walls either way; ATE 0.263 m (odometry) -> 0.0085 m after the batch either way;
    # the tracked poses (the batch's start) 0.0085 m with smoothing, 0.023 m without; walls within
    # 0.12 deg and 2.8 cm of the truth.
    assert len(walls) == len(truth)
    assert ate_rmse(list(gt), be.poses, ts) < ate_rmse(list(gt), odo, ts) / 10
    if smoothing:
        assert ate_rmse(list(gt), tracked, ts) < 0.015
    errors = true_wall_errors(estimated, truth)
    assert sorted(e[0] for e in errors) == list(range(len(truth)))
    assert max(e[1] for e in errors) < 0.5 and max(e[2] for e in errors) < 0.05
