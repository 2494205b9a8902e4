"""Landmarks placed from depth or stereo, and loop candidates after the camera looked away.

Unit tests of :mod:`slam.frontend.placement` and :mod:`slam.loops.revisits`; end to end, ``slam
run`` on the real TUM RGB-D piece (a hand-held camera that mostly turns over a desk) and the
rendered hallway as a KITTI stereo pair.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_dataset, write_kitti_hallway
from scipy.spatial.transform import Rotation

from geometry.camera import PinholeCamera
from geometry.se3 import invert, make_pose, pose_distance
from slam.frontend.placement import depth_placed, landmark_point_source
from slam.loops.revisits import LookAway, first_look_away, look_away_angle_deg

ROOT = Path(__file__).resolve().parents[1]
CAMERA = PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480)


def _turn(yaw_deg: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    return make_pose(Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix(), np.asarray(t, float))


def _views(points: np.ndarray, anchor_T_views: list[np.ndarray]) -> np.ndarray:
    out = []
    for T in anchor_T_views:
        v_T_a = invert(T)
        uv, _ = CAMERA.project(points @ v_T_a[:3, :3].T + v_T_a[:3, 3])
        out.append(uv)
    return np.stack(out)


@pytest.fixture
def patch_points():
    rng = np.random.default_rng(0)
    # a patch 10 cm across at 1.2 m, as a desk's object seen by a hand-held camera
    return np.column_stack([rng.uniform(-0.05, 0.05, 12), rng.uniform(-0.05, 0.05, 12), np.full(12, 1.2)])


def test_depth_placement_keeps_exact_points_and_drops_a_wrong_depth(patch_points):
    views = [np.eye(4), _turn(6.0, (0.02, 0, 0)), _turn(12.0, (0.04, 0, 0))]
    obs = _views(patch_points, views)
    X, good, misfit = depth_placed(patch_points, views, obs, CAMERA, 2.0, 1.0, 3)
    assert good.all() and misfit < 1e-6
    np.testing.assert_array_equal(X, patch_points)
    wrong = patch_points.copy()
    wrong[3] *= 1.6  # the background's depth behind a silhouette: off by tens of pixels in the others
    wrong[5] = np.nan  # no sound depth
    _, good, _ = depth_placed(wrong, views, obs, CAMERA, 2.0, 1.0, 3)
    assert not good[3] and not good[5] and good.sum() == 10


def test_depth_placement_tolerates_the_odometry_common_misfit_but_not_a_jump(patch_points):
    views = [np.eye(4), _turn(6.0), _turn(12.0)]
    obs = _views(patch_points, views)
    # the odometry's rotation is off by 0.5 deg in the last view: every point moves together
    slightly = [views[0], views[1], _turn(12.5)]
    _, good, misfit = depth_placed(patch_points, slightly, obs, CAMERA, 2.0, 1.0, 3)
    assert good.all() and 0.4 < misfit < 0.6
    # a track that jumped 3 deg (to a look-alike) contradicts the odometry: nothing is placed
    jumped = [views[0], views[1], _turn(15.0)]
    _, good, misfit = depth_placed(patch_points, jumped, obs, CAMERA, 2.0, 1.0, 3)
    assert not good.any() and misfit > 2.5
    # seen in too few views
    obs2 = obs.copy()
    obs2[2, :4] = np.nan
    _, good, _ = depth_placed(patch_points, views, obs2, CAMERA, 2.0, 1.0, 3)
    assert not good[:4].any() and good[4:].all()


def test_look_away_angle_is_the_fraction_of_the_horizontal_field_of_view():
    camera = PinholeCamera.from_fov(640, 480, 90.0)
    assert look_away_angle_deg(camera, 0.5) == pytest.approx(45.0)
    assert look_away_angle_deg(camera, 0.0) == 0.0


def test_look_away_online_equals_the_batch_answer():
    rng = np.random.default_rng(3)
    yaw = np.cumsum(rng.normal(0, 8, 200))  # a camera panning back and forth
    pitch = np.cumsum(rng.normal(0, 3, 200))
    poses = [
        make_pose(Rotation.from_euler("yx", [y, p], degrees=True).as_matrix(), np.zeros(3))
        for y, p in zip(yaw, pitch, strict=True)
    ]
    batch = first_look_away(poses, 30.0)
    online = LookAway(30.0)
    for T in poses:
        online.add(T)
    assert [len(poses) if f is None else f for f in online.first] == batch.tolist()
    assert (batch < len(poses)).sum() > 100  # the test means something: most were looked away from
    for j in range(len(poses)):
        for i in range(j + 1, len(poses), 17):
            axes_between = np.array([poses[k][:3, 2] for k in range(j + 1, i + 1)])
            turned = np.degrees(np.arccos(np.clip(axes_between @ poses[j][:3, 2], -1, 1))).max()
            assert online.out_of_view(j, i) == (turned >= 30.0)
    # a camera that only rolls (about its optical axis) never looks away
    roll = [
        make_pose(Rotation.from_euler("z", 10 * k, degrees=True).as_matrix(), np.zeros(3)) for k in range(36)
    ]
    assert (first_look_away(roll, 30.0) == len(roll)).all()
    assert (first_look_away(poses, 0.0) == len(poses)).all()  # 0: the path rule alone


def test_loop_candidates_after_a_turn_in_place_but_not_on_a_straight_path():
    from slam.config import LoopConfig
    from slam.loops.detection import LoopContext

    cfg = LoopConfig()
    # a turn in place by 60 deg and back (the look-away angle is 32.6 deg): no path, but the camera
    # looked away from keyframes 0-4 before keyframe 7, not from 5 and 6
    turn = [_turn(a) for a in (0, 20, 40, 60, 40, 20, 0, 5)]
    away = LookAway(look_away_angle_deg(CAMERA, cfg.look_away_fov_fraction))
    for T in turn:
        away.add(T)
    ctx = LoopContext(7, None, None, turn, [0.0] * 8, CAMERA, cfg, lambda k: away.out_of_view(k, 7))
    assert [k for k in range(7) if ctx.is_old(k)] == [0, 1, 2, 3, 4]
    # driving straight along a corridor: only the path rule, 8 m back
    straight = [make_pose(np.eye(3), np.array([0, 0, 0.3 * k])) for k in range(40)]
    away = LookAway(look_away_angle_deg(CAMERA, cfg.look_away_fov_fraction))
    for T in straight:
        away.add(T)
    path = [0.3 * k for k in range(40)]
    ctx = LoopContext(39, None, None, straight, path, CAMERA, cfg, lambda k: away.out_of_view(k, 39))
    assert [k for k in range(39) if ctx.is_old(k)] == [k for k in range(39) if path[39] - path[k] >= 8.0]


def test_landmark_depth_source_by_sequence(tmp_path):
    from slam.io import open_sequence
    from slam.io.sequence import Sequence

    seq = open_sequence("synthetic:hallway?size=small&laps=2&resolution=80x60&seed=0")
    assert landmark_point_source(seq, "auto") is not None  # rendered depth
    assert landmark_point_source(seq, "triangulate") is None
    mono = Sequence("mono", "folder/of/images", CAMERA, 0, lambda: iter([]), metadata={"has_depth": False})
    assert landmark_point_source(mono, "auto") is None
    with pytest.raises(ValueError, match=r"folder/of/images.*needs depth images or a second camera"):
        landmark_point_source(mono, "depth")
    with pytest.raises(ValueError, match="landmark_depth 'lidar'"):
        landmark_point_source(seq, "lidar")


def test_tum_hand_held_piece_learns_depth_landmarks_and_closes_its_revisits(tmp_path):
    """The real TUM RGB-D piece without flags: rgbd odometry, >= 50 landmarks placed from depth
    (12 from triangulation in the first version, 0 with ground-truth poses), loop closures on
    the revisits after the camera turned away and back, each within 10 cm / 6 deg of the true
    relative pose, and the optimized ATE below the odometry's."""
    from slam.map.store import load_map

    data = shared_dataset("rgbd_dataset_freiburg1_rpy-start")
    out = tmp_path / "tum.db"
    proc = subprocess.run(
        [sys.executable, "-m", "slam", "run", str(data), "--out", str(out), "--json"],
        capture_output=True, text=True, cwd=ROOT, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["odometry"] == "rgbd"
    # measured: 57 landmarks over 40 keyframes, all placed from depth (58 for a while in between)
    assert s["landmarks"] >= 50, s["frontend_stats"]
    assert s["frontend_stats"]["placed_from_depth"] >= s["landmarks"]
    assert s["revisited_stretches"] >= 1 and s["revisited_stretches_closed"] >= 1
    assert s["loop_closures_accepted"] >= 1 and s["loop_precision"] == 1.0
    # measured 0.0469 -> 0.0269 m with 9 closures (a constant pose scores 0.079 m: the camera mostly turns)
    assert s["ate_optimized_m"] < s["ate_odometry_m"]
    m = load_map(out)
    kept = {f.hypothesis for f in m.factors if f.kind == "loop" and f.active}
    assert kept
    for i in kept:
        h = m.hypotheses[i]
        true = invert(m.keyframes[h.match].gt_pose) @ m.keyframes[h.query].gt_pose
        dist, angle = pose_distance(true, h.relative_pose)
        # measured: at most 9.8 cm and 4.5 deg (7.9 cm before the compiled kNN graph; the odometry over
        # such spans: 5-8.5 cm, 2.0-2.3 deg)
        assert dist < 0.10 and angle < 6.0, (h.query, h.match, dist, angle)


def test_stereo_places_landmarks_at_their_rendered_depth(tmp_path):
    """The small hallway written as a KITTI stereo pair (12 cm baseline, 320x240): landmarks get
    their depth from the pair (no depth images), within a few per cent of the rendered depth."""
    from slam.config import RunConfig
    from slam.frontend import Frontend
    from slam.io import open_sequence

    root = tmp_path / "hall"
    camera, _, depths = write_kitti_hallway(root, 50)
    seq = open_sequence(str(root), odometry="gt")
    assert seq.stereo is not None and seq.metadata.get("has_depth") is False
    fe = Frontend(seq.camera, RunConfig(), landmark_point_source(seq, "auto"))
    for frame in seq:
        assert frame.depth is None
        fe.process(frame)
    fe.finish()
    assert fe.stats["placed_from_depth"] > 0 and len(fe.database) >= 3, fe.stats
    errors = []
    for lm in fe.database.landmarks:
        kf = fe.keyframes[lm.keyframe]
        uv, z = camera.project(lm.points_3d)
        truth = depths[kf.frame_index][np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        errors.extend(np.abs(z - truth) / truth)
    assert np.median(errors) < 0.03, np.median(errors)  # measured 1.3 % (10 landmarks, all from the pair)


def test_config_names_a_method_typo_with_the_file(tmp_path):
    from slam.backend.graph import INITIALIZATIONS, ODOMETRY_MODELS, OPTIMIZERS
    from slam.backend.robust import KERNELS
    from slam.config import CHOICES, RunConfig
    from slam.frontend import TRIFOCAL_MODES, WALL_SOURCES
    from slam.frontend.placement import LANDMARK_DEPTH

    assert CHOICES[("frontend", "trifocal")] == TRIFOCAL_MODES
    assert CHOICES[("frontend", "landmark_depth")] == LANDMARK_DEPTH
    assert CHOICES[("graph", "odometry_model")] == ODOMETRY_MODELS
    assert CHOICES[("graph", "robust_kernel")] == KERNELS
    assert CHOICES[("graph", "init")] == INITIALIZATIONS
    assert CHOICES[("graph", "optimizer")] == OPTIMIZERS
    assert CHOICES[("walls", "source")] == WALL_SOURCES
    bad = tmp_path / "bad.toml"
    bad.write_text('[graph]\nodometry_model = "wheels"\n')
    with pytest.raises(ValueError, match=r"bad\.toml: \[graph\] odometry_model must be one of auto, ground"):
        RunConfig.load(bad)
    proc = subprocess.run(
        [sys.executable, "-m", "slam", "run", "synthetic:hallway?size=small&laps=2&resolution=80x60&seed=0",
         "--out", str(tmp_path / "m.db"), "--config", str(bad)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 2 and "bad.toml" in proc.stderr and "wheels" in proc.stderr
    assert not (tmp_path / "m.db").exists()


def test_odometry_model_follows_the_odometry_source():
    from slam.backend.graph import odometry_covariance, odometry_model_for
    from slam.config import GraphConfig

    cfg = GraphConfig()
    sources = ("rgbd", "stereo?fast=1", "rgbd-dense", "sequence", None)
    assert [odometry_model_for(cfg, s) for s in sources] == ["visual"] * 3 + ["ground"] * 2
    step = _turn(6.0, (0.01, 0.0, 0.0))
    ground = odometry_covariance(step, 0.01, GraphConfig(odometry_model="ground"))
    visual = odometry_covariance(step, 0.01, GraphConfig(odometry_model="visual"))
    # a hand-held camera's roll and pitch: pinned by the ground model, free with visual odometry's
    assert np.sqrt(ground[0, 0]) == pytest.approx(0.001)
    assert np.sqrt(np.diag(visual)[:3]) == pytest.approx([0.1 * np.radians(6.0)] * 3)
    assert np.sqrt(np.diag(visual)[3:]) == pytest.approx([0.005] * 3)  # the floor: 10 % of 1 cm is less


def test_compiled_correlation_equals_opencv_on_textured_windows():
    """The verification's compiled search (landmarks.ncc_kernel) against the OpenCV calls it
    replaced (getRectSubPix, matchTemplate TM_CCOEFF_NORMED, minMaxLoc, the parabola)."""
    import cv2

    from landmarks.ncc_kernel import ncc_search

    rng = np.random.default_rng(5)
    ref = cv2.GaussianBlur(rng.uniform(0, 255, (60, 60)).astype(np.float32), (0, 0), 1.5)
    true_shift = np.array([1.3, -2.6])
    M = np.float32([[1, 0, 4 + true_shift[0]], [0, 1, 4 + true_shift[1]]])  # wide(p + 4 + shift) = ref(p)
    wide = cv2.warpAffine(ref, M, (68, 68), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    wide += rng.normal(0, 2.0, wide.shape).astype(np.float32)
    pts = rng.uniform(12, 48, (40, 2))
    pts[20:] = np.rint(pts[20:])  # on the pixel grid (Harris corners): the kernel copies, not samples
    shift, score = ncc_search(ref, wide, pts, 5, 4)
    for k, (x, y) in enumerate(pts):
        tmpl = cv2.getRectSubPix(ref, (11, 11), (float(x), float(y)))
        area = cv2.getRectSubPix(wide, (19, 19), (float(x) + 4, float(y) + 4))
        r = cv2.matchTemplate(area, tmpl, cv2.TM_CCOEFF_NORMED)
        _, best, _, (bx, by) = cv2.minMaxLoc(r)
        assert np.allclose(np.rint(shift[k] + 4), (bx, by), atol=1) and not np.isnan(shift[k]).any()
        assert score[k] == pytest.approx(best, abs=1e-4)
    assert np.median(np.linalg.norm(shift - true_shift, axis=1)) < 0.15  # finds the shift to sub-pixel
    # a window flatter than 8-bit quantization noise scores 0, whatever its rounding says
    flat = np.full((68, 68), 97.3, np.float32) + rng.normal(0, 0.02, (68, 68)).astype(np.float32)
    _, score = ncc_search(ref, flat, pts[:5], 5, 4)
    assert (score == 0.0).all()
