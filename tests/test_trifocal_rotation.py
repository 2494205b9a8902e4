"""The trifocal check when the three views (nearly) share a centre (landmarks.trifocal_check,
mode "poses"): the parallax bound that decides, the rotation's homographies that then check the
points, that views with a real baseline still go through the tensor exactly as before, and what the
real TUM freiburg1_rpy piece is (docs/results/trifocal.md, 2026-12-23)."""

from __future__ import annotations

import cv2
import numpy as np
from conftest import shared_dataset

from geometry.trifocal import triplet_errors
from landmarks.trifocal_check import (
    TrifocalCheckParams,
    check_candidate,
    rotation_only_homographies,
    tensor_from_poses,
    tensor_from_tracks,
    track_points,
)

K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
C0 = np.array([1.0, 2.0, 0.5])


def _pose(rotvec, centre) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rotvec, float))[0]
    T[:3, 3] = centre
    return T


def _project(pose: np.ndarray, X: np.ndarray) -> np.ndarray:
    h = (X - pose[:3, 3]) @ pose[:3, :3] @ K.T
    return h[:, :2] / h[:, 2:]


def _rotating(rng, baseline_m: float) -> list[np.ndarray]:
    """Three views turning 5 and 10 deg about one centre, views 2 and 3 moved by 1x and 2x ``baseline_m``."""
    d = rng.normal(0, 1, (2, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return [
        _pose([0, 0, 0], C0),
        _pose([0.02, 0.08, 0.01], C0 + baseline_m * d[0]),
        _pose([0.04, 0.17, -0.01], C0 + 2 * baseline_m * d[1]),
    ]


def _odometry(rng, poses: list[np.ndarray]) -> list[np.ndarray]:
    """The poses as drifting odometry measures them: 0.05 deg of rotation, 0.1 mm + 2 % of translation."""
    out = [poses[0]]
    for p in poses[1:]:
        rv = cv2.Rodrigues(p[:3, :3])[0].ravel() + rng.normal(0, np.radians(0.05), 3)
        c = p[:3, 3] + rng.normal(0, 1e-4 + 0.02 * np.linalg.norm(p[:3, 3] - C0), 3)
        out.append(_pose(rv, c))
    return out


def _patch(rng, poses, noise=0.3, n=12):
    """A 10 cm patch 0.6-4 m away, its n points tracked with ``noise`` px in every view."""
    centre = np.r_[rng.uniform(-0.4, 0.4, 2), 1.0] * rng.uniform(0.6, 4.0)
    X = C0 + centre + np.c_[rng.uniform(-0.05, 0.05, (n, 2)), np.zeros(n)]
    return [_project(p, X) + rng.normal(0, noise, (n, 2)) for p in poses]


def test_parallax_bound_holds_for_every_depth_beyond_the_nearest():
    rng = np.random.default_rng(0)
    for _ in range(20):
        poses = _rotating(rng, rng.uniform(1e-4, 0.05))
        x1 = np.c_[rng.uniform(0, 640, 50), rng.uniform(0, 480, 50)]
        Hs, bound = rotation_only_homographies(K, poses, x1, min_depth_m=0.5)
        for z in (0.5, 0.7, 1.5, 10.0, 1e6):
            X = C0 + z * np.c_[x1, np.ones(50)] @ np.linalg.inv(K).T  # camera 1 is unrotated
            for k in (1, 2):
                h = np.c_[x1, np.ones(50)] @ Hs[k - 1].T
                off = np.linalg.norm(_project(poses[k], X) - h[:, :2] / h[:, 2:], axis=1)
                assert (off <= bound[k - 1] * (1 + 1e-9) + 1e-9).all()
                if z == 0.5:  # the bound is reached at the nearest depth
                    np.testing.assert_allclose(off, bound[k - 1], rtol=1e-9, atol=1e-9)
    # Coincident centres: no parallax at all, the homographies are exact.
    same = [_pose(r, C0) for r in ([0, 0, 0], [0, 0.1, 0], [0.1, 0.2, 0])]
    assert rotation_only_homographies(K, same, x1)[1].max() == 0


def test_views_from_nearly_one_centre_are_checked_by_the_rotations_homographies():
    rng = np.random.default_rng(1)
    kept = caught_shift = caught_swap = 0
    tensor_rejected = 0
    n = 100
    tensor_only = TrifocalCheckParams(rotation_parallax_px=0.0)  # the tensor unless the centres coincide
    for _ in range(n):
        poses = _rotating(rng, 1.5e-4)  # 0.15 and 0.3 mm: < 1 px of parallax beyond 0.5 m
        odo = _odometry(rng, poses)
        views = _patch(rng, poses)
        r = check_candidate(views, K=K, poses=odo)
        assert "rotation-only" in r.reason and "homography transfer error" in r.reason and r.tensor is None
        kept += r.accepted
        tensor_rejected += not check_candidate(views, tensor_only, K=K, poses=odo).accepted
        a = rng.uniform(0, 2 * np.pi)
        # view 3 on a look-alike 8 px off
        shifted = [views[0], views[1], views[2] + 8.0 * np.array([np.cos(a), np.sin(a)])]
        caught_shift += not check_candidate(shifted, K=K, poses=odo).accepted
        other = _patch(rng, poses)  # view 2 followed onto another patch
        caught_swap += not check_candidate([views[0], other[1], views[2]], K=K, poses=odo).accepted
    # Measured (2026-12-23): 100 / 100 kept, 100 / 100 shifted and swapped caught; the tensor of the
    # same noisy poses wrongly rejects 2 of the 100 correct ones (its transfer amplifies the track noise
    # by the ratio of two tiny baselines).
    assert kept >= 98 and caught_shift >= 98 and caught_swap >= 98
    assert tensor_rejected >= 1


def test_reason_names_the_rotation_case_and_its_numbers():
    rng = np.random.default_rng(2)
    poses = _rotating(rng, 1e-4)
    views = _patch(rng, poses, noise=0.0)
    r = check_candidate(views, K=K, poses=poses)
    assert r.accepted and r.median_error < 1e-6
    assert r.reason.startswith("accepted: median homography transfer error 0.00 px <= 3.0 px")
    assert "parallax <=" in r.reason and "depth >= 0.5 m" in r.reason
    bad = check_candidate([views[0], views[1], views[2] + [20.0, 0.0]], K=K, poses=poses)
    assert not bad.accepted and bad.reason.startswith("rejected: median homography transfer error")
    assert 18 < bad.median_error < 20  # 20 px off, less the point's parallax allowance (< 1 px)


def test_views_with_a_real_baseline_go_through_the_tensor_as_before():
    rng = np.random.default_rng(3)
    for baseline in (0.01, 0.05, 0.3):
        for _ in range(10):
            poses = _rotating(rng, baseline)  # >= 10 px of parallax at 0.5 m
            views = _patch(rng, poses)
            for v in (views, [views[0], views[1], views[2] + [6.0, -4.0]]):
                r = check_candidate(v, K=K, poses=poses)
                pts = [np.r_[p, p.mean(axis=0, keepdims=True)] for p in v]  # the points and their centre
                err = np.fmax(*triplet_errors(tensor_from_poses(K, poses), *pts))
                np.testing.assert_array_equal(r.errors, err)
                assert r.accepted == (np.nanmedian(err) <= 3.0) and r.reason.endswith("(poses)")
                assert r.tensor is not None


def test_tum_rpy_piece_has_parallax_and_its_images_disagree_with_the_ground_truth():
    """The real TUM piece is not a pure rotation: the check rightly uses the tensor there.

    Its 0 landmarks (docs/results/trifocal.md, 2026-12-23) come from the poses: even the ground
    truth misfits the frames' own point tracks by a median of about 6 px, where a tensor estimated
    from those tracks fits them to under a pixel.
    """
    from slam.io import open_sequence

    root = shared_dataset("rgbd_dataset_freiburg1_rpy-start")

    frames = list(open_sequence(str(root), odometry="gt"))
    Kc = frames[0].camera.K
    grid = np.stack(np.meshgrid(np.linspace(0, 639, 9), np.linspace(0, 479, 7)), -1).reshape(-1, 2)
    # Triples spaced as the front end's keyframes (every 5-16 frames, 12 deg apart): the
    # centres move 1-5 cm, so a point 0.5 m away could shift by tens of pixels.
    bounds = [
        rotation_only_homographies(Kc, [frames[i + o].gt_pose for o in (0, 7, 14)], grid)[1].max()
        for i in range(0, len(frames) - 14)
    ]
    assert min(bounds) > 5 * TrifocalCheckParams().rotation_parallax_px  # measured 11.2 px (median 104)
    gt_err, own_err = [], []
    for i in range(0, len(frames) - 2, 24):
        f = frames[i : i + 3]
        x = track_points([g.image for g in f])
        T_gt = tensor_from_poses(Kc, [g.gt_pose for g in f])
        gt_err.append(np.nanmedian(np.fmax(*triplet_errors(T_gt, *x))))
        T, _ = tensor_from_tracks(x, TrifocalCheckParams(mode="tracks"))
        own_err.append(np.nanmedian(np.fmax(*triplet_errors(T, *x))))
    # Measured (consecutive frames, 7 triples): ground truth median 6.1 px (1.7-7.9), own tensor 0.59 px.
    assert np.median(gt_err) > 2.0 and np.median(own_err) < 1.0
