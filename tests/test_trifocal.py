"""Trifocal tensor (geometry.trifocal) and the trifocal landmark check (landmarks.trifocal_check):
exact synthetic geometry, noise, outliers, bad input; and measured on real EuRoC and corridor frames.

The measured numbers quoted in the floors are in docs/results/trifocal.md (``python tests/test_trifocal.py``
prints them again)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from geometry.trifocal import (
    cameras_from_tensor,
    epipoles,
    estimate_trifocal,
    fundamental_matrices,
    linear_trifocal,
    tensor_from_cameras,
    transfer_error,
    transfer_point,
    triplet_errors,
)
from landmarks.trifocal_check import (
    TrifocalCheckParams,
    TrifocalRecord,
    centre_check,
    check_candidate,
    check_views,
    tensor_from_poses,
    track_points,
)

K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def _pose(rotvec, centre) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rotvec, float))[0]
    T[:3, 3] = centre
    return T


def _camera(pose: np.ndarray) -> np.ndarray:
    R, c = pose[:3, :3], pose[:3, 3]
    return K @ np.c_[R.T, -R.T @ c]


def _project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    h = np.c_[X, np.ones(len(X))] @ P.T
    return h[:, :2] / h[:, 2:]


def _scene(n=200, seed=1, noise=0.0, collinear=False):
    """Three cameras 0.3 m apart looking at points 4-8 m away (pixels of a 640x480 image)."""
    rng = np.random.default_rng(seed)
    centres = [[0, 0, 0], [0.3, 0.05, 0.1], [0.55, -0.1, 0.25]]
    if collinear:
        centres = [[0, 0, 0], [0.3, 0, 0.1], [0.6, 0, 0.2]]
    poses = [_pose(rng.normal(0, 0.05, 3), c) for c in centres]
    X = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(4, 8, n)]
    clean = [_project(_camera(p), X) for p in poses]
    noisy = [x + rng.normal(0, noise, x.shape) for x in clean]
    return poses, clean, noisy


def _aligned_difference(T_est: np.ndarray, T_true: np.ndarray) -> float:
    """Frobenius distance of two unit-norm tensors after fixing the sign (they are equal up to scale)."""
    a, b = T_est / np.linalg.norm(T_est), T_true / np.linalg.norm(T_true)
    return float(np.linalg.norm(a * np.sign(np.sum(a * b)) - b))


# ------------------------------------------------------------------------------ exact geometry


def test_canonical_cameras_give_eq_15_1():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    T = tensor_from_cameras(np.eye(3, 4), A, B)
    expected = np.stack([np.outer(A[:, i], B[:, 3]) - np.outer(A[:, 3], B[:, i]) for i in range(3)])
    expected /= np.linalg.norm(expected)
    assert np.allclose(T, expected, atol=1e-14)
    # Projective invariance (H&Z 15.1.3): a 4x4 transformation of space changes nothing.
    H = rng.normal(size=(4, 4))
    assert _aligned_difference(tensor_from_cameras(np.eye(3, 4) @ H, A @ H, B @ H), T) < 1e-12


def test_synthetic_transfer_is_exact_to_machine_precision():
    poses, x, _ = _scene()
    T = tensor_from_cameras(*(_camera(p) for p in poses))
    # Measured: 6.6e-13 px (corrected), 5.1e-13 px (uncorrected) on 640x480 pixels, i.e. ~1e-15
    # relative: machine precision.
    assert np.max(transfer_error(T, *x)) < 1e-9
    assert np.max(transfer_error(T, *x, correct=False)) < 1e-9
    F21, F31 = fundamental_matrices(T)
    h = [np.c_[p, np.ones(len(p))] for p in x]
    for F, a, b in ((F21, h[0], h[1]), (F31, h[0], h[2])):
        residual = np.abs(np.sum(b * (a @ F.T), axis=1)) / np.linalg.norm(a @ F.T, axis=1)[:, None].ravel()
        assert residual.max() < 1e-9  # pixels from the epipolar line
    # Epipoles are the projections of camera 1's centre.
    e2, e3 = epipoles(T)
    for e, pose in ((e2, poses[1]), (e3, poses[2])):
        expected = _project(_camera(pose), poses[0][:3, 3][None])[0]
        assert np.allclose(e[:2] / e[2], expected, atol=1e-8)
    # The cameras recovered from the tensor have the same tensor (Alg. 15.1).
    assert _aligned_difference(tensor_from_cameras(*cameras_from_tensor(T)), T) < 1e-10
    assert _aligned_difference(tensor_from_poses(K, poses), T) < 1e-12


def test_transfer_is_undefined_at_the_epipole():
    poses, x, _ = _scene(n=5)
    T = tensor_from_cameras(*(_camera(p) for p in poses))
    F21, _ = fundamental_matrices(T)
    e1 = np.linalg.svd(F21)[2][-1]  # F21 e = 0: the epipole of camera 2 in view 1
    x1 = np.r_[x[0], [e1[:2] / e1[2]]]
    x2 = np.r_[x[1], [[100.0, 100.0]]]
    out = transfer_point(T, x1, x2, correct=False)
    assert np.isfinite(out[:-1]).all() and np.isnan(out[-1]).all()
    e2, _ = epipoles(T)  # x2 at the epipole e': the transfer line passes through camera 1's centre
    out = transfer_point(T, x[0], np.r_[x[1][:-1], [e2[:2] / e2[2]]], correct=False)
    assert np.isfinite(out[:-1]).all() and np.isnan(out[-1]).all()


# ------------------------------------------------------------------------------ estimation


def test_noisy_estimate_equals_true_tensor_up_to_scale():
    rows = []
    for sigma in (0.05, 0.5):
        poses, clean, noisy = _scene(noise=sigma)
        T_true = tensor_from_cameras(*(_camera(p) for p in poses))
        T = linear_trifocal(*noisy)
        rows.append((_aligned_difference(T, T_true), np.median(transfer_error(T, *clean))))
    # Measured (200 triplets): |T - T_true| 8.9e-4 at 0.05 px, 9.9e-3 at 0.5 px, i.e. proportional to
    # the noise; the estimate transfers the noise-free points with median 0.026 px and 0.27 px (the
    # true tensor transfers the noisy points with median 0.10 and 1.05 px).  Floors: 2x.
    (d_small, e_small), (d_big, e_big) = rows
    assert d_big < 0.02 and e_big < 0.55
    assert d_small < 0.002 and e_small < 0.055
    assert 5 < d_big / d_small < 20  # the error scales with the noise: it is the noise
    # Without the epipole refinement (one re-solve), the estimate is as good here.
    poses, clean, noisy = _scene(noise=0.5)
    T1 = linear_trifocal(*noisy, refine_epipoles=False)
    assert np.median(transfer_error(T1, *clean)) < 0.55


@pytest.mark.parametrize("collinear", [False, True])
def test_ransac_survives_30_percent_outlier_triplets(collinear):
    _poses, clean, noisy = _scene(n=200, noise=0.5, seed=3, collinear=collinear)
    rng = np.random.default_rng(7)
    bad = rng.permutation(200)[:60]  # 30 %: view 3 replaced by random pixels
    noisy[2][bad] = rng.uniform([0, 0], [640, 480], (60, 2))
    T, inliers = estimate_trifocal(*noisy, threshold=2.5, seed=0)
    good = np.setdiff1d(np.arange(200), bad)
    # Measured: 0 of 60 outliers kept, 137 (general) and 134 (collinear) of 140 inliers found,
    # noise-free points transferred with median 0.22 and 0.26 px (the true tensor gives 1.0-1.1 px
    # on the noisy ones).  Floors: at most 1 outlier, 85 % of the inliers, 2x the error.
    assert inliers[bad].sum() <= 1
    assert inliers[good].mean() >= 0.85
    assert np.median(transfer_error(T, clean[0][good], clean[1][good], clean[2][good])) < 0.5
    # The same seed draws the same samples, but the arithmetic is not bit-stable: on the AMD EPYC
    # VM OpenBLAS rounds differently with the arrays' memory alignment, and the sampling follows
    # the first flipped comparison (measured: 2 of 200 flags swapped, 0.22 against 0.36 px; a
    # bit-for-bit check passed on the earlier Intel Xeon VM).  Same answer up to a few flags.
    T_again, inl_again = estimate_trifocal(*noisy, threshold=2.5, seed=0)
    assert (inl_again != inliers).sum() <= 4 and inl_again[bad].sum() <= 1
    assert np.median(transfer_error(T_again, clean[0][good], clean[1][good], clean[2][good])) < 0.5


def test_bad_input_is_refused_with_the_problem_named():
    _poses, x, _ = _scene(n=10)
    with pytest.raises(ValueError, match="at least 7"):
        estimate_trifocal(x[0][:6], x[1][:6], x[2][:6])
    with pytest.raises(ValueError, match="same number"):
        estimate_trifocal(x[0], x[1][:9], x[2])
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        linear_trifocal(x[0], x[1], np.c_[x[2], x[2][:, :1]])
    nan = x[2].copy()
    nan[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        estimate_trifocal(x[0], x[1], nan)
    with pytest.raises(ValueError, match="3x4"):
        tensor_from_cameras(np.eye(3), np.eye(3, 4), np.eye(3, 4))
    with pytest.raises(ValueError, match=r"\(3, 3, 3\)"):
        transfer_point(np.zeros((3, 3)), x[0], x[1])
    with pytest.raises(ValueError, match="mode"):
        TrifocalCheckParams(mode="guess")
    with pytest.raises(ValueError, match="needs K"):
        check_candidate(x, TrifocalCheckParams(mode="poses"))
    with pytest.raises(ValueError, match="point tracks"):
        check_candidate(x, TrifocalCheckParams(mode="tracks"))


# ------------------------------------------------------------------------------ the check


def test_check_accepts_a_true_patch_and_rejects_a_jumped_one():
    poses, x, _ = _scene(n=12, noise=0.3, seed=5)
    pts = [v[:12] for v in x]
    ok = check_candidate(pts, K=K, poses=poses)
    assert ok.accepted and ok.median_error < 1.5 and ok.num_points == 13 and "accepted" in ok.reason
    jumped = [pts[0], pts[1], pts[2] + [25.0, -10.0]]  # view 3 found on a look-alike 27 px away
    bad = check_candidate(jumped, K=K, poses=poses)
    assert not bad.accepted and bad.median_error > 15 and "rejected: median" in bad.reason
    lost = [p.copy() for p in pts]
    lost[1][3:] = np.nan  # only 3 points seen in all views, + centre = 4: still judged
    assert check_candidate(lost, K=K, poses=poses).num_points == 4
    lost[2][:2] = np.nan
    few = check_candidate(lost, K=K, poses=poses)
    assert not few.accepted and "points seen in all three views" in few.reason
    lenient = check_candidate(lost, TrifocalCheckParams(accept_unverifiable=True), K=K, poses=poses)
    assert lenient.accepted and lenient.reason.startswith("accepted unverified")
    # Longer tracks: every consecutive triple must pass.
    poses4 = [*poses, _pose([0.0, 0.02, 0.0], [0.8, 0.0, 0.3])]
    X = np.c_[np.random.default_rng(2).uniform(-1, 1, (12, 2)), np.full(12, 6.0)]
    views4 = [_project(_camera(p), X) for p in poses4]
    assert check_views(views4, K=K, poses=poses4).accepted
    views4[3] = views4[3] + 20.0
    assert not check_views(views4, K=K, poses=poses4).accepted


def test_check_with_coincident_centres_uses_the_rotation_homography():
    poses = [_pose([0, a, 0], [1.0, 2.0, 0.5]) for a in (0.0, 0.05, 0.1)]
    d = np.c_[np.random.default_rng(0).uniform(-1, 1, (10, 2)), np.ones(10)]
    x = [_project(_camera(p), poses[0][:3, 3] + d @ poses[0][:3, :3].T) for p in poses]
    r = check_candidate(x, K=K, poses=poses)
    assert r.accepted and r.median_error < 1e-9 and "rotation-only" in r.reason
    x[2] = x[2] + 5.0
    assert not check_candidate(x, K=K, poses=poses).accepted


def test_check_in_tracks_mode_estimates_the_tensor_from_the_frames_tracks():
    _poses, _clean, noisy = _scene(n=150, noise=0.3, seed=9)
    tracks = [v.copy() for v in noisy]
    tracks[0][:5] = np.nan  # lost tracks are skipped
    params = TrifocalCheckParams(mode="tracks")
    cand = [v[100:112] for v in noisy]
    r = check_candidate(cand, params, tracks=tracks)
    assert r.accepted and r.tensor is not None
    wrong = check_candidate([cand[0], cand[1], cand[2] + [0.0, 12.0]], params, tensor=r.tensor)
    assert not wrong.accepted and wrong.median_error > 6
    few = check_candidate(cand, params, tracks=[v[:10] for v in tracks])
    assert not few.accepted and "track triplets" in few.reason
    cache: dict = {}
    first = check_views(cand, params, tracks=tracks, keyframes=[4, 5, 6], cache=cache)
    assert first.accepted and list(cache) == [(4, 5, 6)]
    # The cached tensor is reused (the tracks are not even looked at again).
    again = check_views(cand, params, tracks=[v[:10] for v in tracks], keyframes=[4, 5, 6], cache=cache)
    assert again.accepted and again.reason.endswith("(given tensor)")


def test_centre_check_is_a_reliability_hook_and_records_its_verdicts():
    poses, x, _ = _scene(n=40, noise=0.2, seed=4)
    order = [np.arange(40), np.random.default_rng(0).permutation(40), np.arange(40)[::-1]]
    centres = [x[v][np.argsort(order[v])] for v in range(3)]  # region r of view v is point order[v][r]
    regions = np.stack([order[0], order[1], order[2]], axis=1)  # (40, 3): the true links
    regions[:5, 2] = regions[5:10, 2]  # five candidates linked to another region in view 3
    records: list[TrifocalRecord] = []
    for params, kw in (
        (TrifocalCheckParams(), {"K": K, "poses": poses}),
        (TrifocalCheckParams(mode="tracks"), {}),
    ):
        ok = centre_check(centres, params, records=records, **kw)(0, regions)
        assert ok.shape == (40,) and not ok[:5].any() and ok[5:].all()
    assert len(records) == 80 and all(r.error > 3 for r in records if not r.accepted)


# ------------------------------------------------------------------------------ real frames


def _euroc(frames):
    """Undistorted grey frames (sensor.yaml radial-tangential, OpenCV) and camera poses
    (ground-truth body pose composed with T_BS), full resolution."""
    from scipy.spatial.transform import Rotation

    root = shared_dataset("euroc-v1-01-start")
    cam = root / "mav0" / "cam0"
    fs = cv2.FileStorage(str(cam / "sensor.yaml"), cv2.FILE_STORAGE_READ)

    def seq(node):
        return np.array([node.at(i).real() for i in range(node.size())])

    T_BS = seq(fs.getNode("T_BS").getNode("data")).reshape(4, 4)
    fu, fv, cu, cv = seq(fs.getNode("intrinsics"))
    Kc = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    m1, m2 = cv2.initUndistortRectifyMap(
        Kc, seq(fs.getNode("distortion_coefficients")), None, Kc, (752, 480), 5
    )
    rows = [line.split(",") for line in (cam / "data.csv").read_text().splitlines() if line[:1] != "#"]
    gt = np.loadtxt(root / "groundtruth.txt")
    images, poses = {}, {}
    for f in frames:
        stamp, name = int(rows[f][0]) * 1e-9, rows[f][1].strip()
        img = cv2.imread(str(cam / "data" / name), cv2.IMREAD_GRAYSCALE)
        images[f] = cv2.remap(img, m1, m2, cv2.INTER_LINEAR)
        j = int(np.argmin(np.abs(gt[:, 0] - stamp)))
        assert abs(gt[j, 0] - stamp) < 1e-3
        body = np.eye(4)
        body[:3, :3] = Rotation.from_quat(gt[j, 4:8]).as_matrix()
        body[:3, 3] = gt[j, 1:4]
        poses[f] = body @ T_BS
    return images, poses, Kc


def _derangement(rng, n):
    """A random permutation without fixed points: every track gets another track's view 3."""
    order = rng.permutation(n)
    perm = np.empty(n, np.int64)
    perm[order] = np.roll(order, 1)
    return perm


def _mask(image):
    return cv2.erode((image > 0).astype(np.uint8), np.ones((15, 15), np.uint8))


def euroc_figures(starts=range(0, 93, 8), seed=0, step=1):
    """Tracked triplets of frames (i, i+step, i+2 step) with the ground-truth tensor."""
    triple = lambda i: (i, i + step, i + 2 * step)  # noqa: E731
    frames = sorted({f for i in starts for f in triple(i)})
    images, poses, Kc = _euroc(frames)
    rng = np.random.default_rng(seed)
    good, swapped, far, near_ok, tilted, motion, n = [], [], [], [], [], [], 0
    for i in starts:
        imgs = [images[f] for f in triple(i)]
        x = track_points(imgs, max_points=800, mask=_mask(imgs[0]))
        motion.append(np.fmax(np.linalg.norm(x[1] - x[0], axis=1), np.linalg.norm(x[2] - x[0], axis=1)))
        P = [poses[f] for f in triple(i)]
        T = tensor_from_poses(Kc, P)
        good.append(np.fmax(*triplet_errors(T, *x)))
        perm = _derangement(rng, len(x[0]))
        s = np.fmax(*triplet_errors(T, x[0], x[1], x[2][perm]))  # view 3 from another track
        swapped.append(s)
        dist = np.linalg.norm(x[2][perm] - x[2], axis=1)
        far.append(s[dist > 10])
        near_ok.append(dist[~(s > TrifocalCheckParams().threshold_px)])  # swaps the check let through
        P3 = P[2].copy()
        P3[:3, :3] = P3[:3, :3] @ cv2.Rodrigues(np.array([0, np.radians(0.3), 0]))[0]
        tilted.append(np.fmax(*triplet_errors(tensor_from_poses(Kc, [P[0], P[1], P3]), *x)))
        n += len(x[0])
    cat = np.concatenate
    return {
        "triples": len(starts),
        "triplets": n,
        "median": float(np.nanmedian(cat(good))),
        "p95": float(np.nanpercentile(cat(good), 95)),
        "rejected_swaps": float(np.mean(cat(swapped) > TrifocalCheckParams().threshold_px)),
        "rejected_far_swaps": float(np.mean(cat(far) > TrifocalCheckParams().threshold_px)),
        "swap_median": float(np.nanmedian(cat(swapped))),
        "swap_distance_of_accepted": float(np.max(cat(near_ok))) if len(cat(near_ok)) else 0.0,
        "tilted_median": float(np.nanmedian(cat(tilted))),
        "motion_median": float(np.median(cat(motion))),  # the error of "nothing moved"
        "baseline_mm": float(
            1e3 * max(np.linalg.norm(poses[i + 2 * step][:3, 3] - poses[i][:3, 3]) for i in starts)
        ),
    }


def test_euroc_tracked_triplets_transfer_with_ground_truth_poses():
    f = euroc_figures()
    # Measured 2026-12-13 (12 triples, 4413 triplets): median 0.059 px, 95th percentile 0.14 px;
    # every triplet whose view-3 point was swapped to another track's (median 218 px off) rejected
    # at 3 px; a 0.3 deg error in the third pose raises the median to 3.0 px.  The points move by
    # 0.24 px (median) in two frames, so "nothing moved" would err by that much.  The camera moves
    # less than 1 mm in 0.1 s here (the MAV is still on the ground): the tensor is near its
    # rotation-only limit.  Floors: 0.5 px (8x), 1 px, 99 % (tracks are >= 7 px apart, but a swap
    # to a neighbour within 3 px would rightly pass), 1.5 px, half of "nothing moved".
    assert f["triplets"] >= 2000
    assert f["median"] < 0.5 and f["p95"] < 1.0
    assert f["rejected_swaps"] >= 0.99 and f["rejected_far_swaps"] >= 0.999
    assert f["tilted_median"] > 1.5  # the ground-truth poses matter: a wrong pose fails the check
    # ... and they explain the little motion there is: "nothing moved" errs by 0.24 px (median).
    assert f["median"] < 0.5 * f["motion_median"]


def corridor_figures(starts=range(0, 54, 4), seed=0):
    """Consecutive reference frames, tensor from KLT tracks by RANSAC (no calibration, no poses)."""
    root = shared_dataset("corridor-dev") / "ref"
    files = sorted(root.glob("*.jpg"))
    up = [cv2.resize(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), (320, 240)) for p in files]
    rng = np.random.default_rng(seed)
    good, far, inl = [], [], []
    for i in starts:
        imgs = up[i : i + 3]
        x = track_points(imgs, mask=cv2.erode((imgs[0] > 20).astype(np.uint8), np.ones((15, 15), np.uint8)))
        T, mask = estimate_trifocal(*x, threshold=1.5, seed=0)
        inl.append(mask.mean())
        good.append(np.fmax(*triplet_errors(T, *x)))
        perm = _derangement(rng, len(x[0]))
        s = np.fmax(*triplet_errors(T, x[0], x[1], x[2][perm]))
        far.append(s[np.linalg.norm(x[2][perm] - x[2], axis=1) > 10])
    cat = np.concatenate
    return {
        "triples": len(starts),
        "inlier_share": float(np.median(inl)),
        "median": float(np.nanmedian(cat(good))),
        "rejected_far_swaps": float(np.mean(cat(far) > TrifocalCheckParams().threshold_px)),
    }


def test_corridor_tracks_fit_an_estimated_tensor_and_swaps_do_not():
    f = corridor_figures()
    # Measured 2026-12-13 (14 triples of 320x240 upsampled fisheye frames, no undistortion): median
    # share of RANSAC inliers at 1.5 px 0.72, median error of all tracks 0.82 px, 100 % of the swaps
    # more than 10 px off rejected at 3 px.  The pinhole tensor only approximates fisheye frames,
    # hence the lower inlier share.  Floors: 0.55, 1.5 px, 97 %.
    assert f["inlier_share"] >= 0.55
    assert f["median"] < 1.5
    assert f["rejected_far_swaps"] >= 0.97


if __name__ == "__main__":
    print("euroc", euroc_figures())
    for step in (5, 15, 30):
        print(f"euroc, frames {step} apart", euroc_figures(range(0, 95 - 2 * step, max(step, 8)), step=step))
    print("corridor", corridor_figures())
