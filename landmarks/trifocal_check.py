"""Trifocal check of landmark candidates seen in three consecutive keyframes.

The future work of seed 000 (Kadir–Brady salient regions with Gabor descriptors): "estimate the
trifocal geometry of three subsequent views and check if landmark candidates fulfill the trifocal
constraints".  A candidate followed through keyframes k, k+1, k+2 has, in each of them, the
positions of its verified interior points (NaN where a point was lost).  If it is one physical
surface patch and the tracking is right, every point seen in all three keyframes satisfies the
trifocal transfer (H&Z Sec. 15.3): transferred from views 1 and 2, it lands where it was found in
view 3; and its views 1 and 2 satisfy the epipolar constraint of the tensor's ``F21``.  A candidate
whose track jumped to another region (a look-alike door panel, a region on a moving person, the flow
slipping along an edge) fails that test and is not learned.

The tensor comes either from the keyframes' current pose estimates and the intrinsics (mode
``"poses"``: :func:`geometry.trifocal.tensor_from_cameras`), or, when those poses are not
trusted, from the point tracks of the frames (mode ``"tracks"``: RANSAC over all tracked
triplets of the three keyframes, :func:`geometry.trifocal.estimate_trifocal`; the candidate's
own points may be among them, RANSAC gives them no special weight).

When the three centres are too close together for the scene to show parallax, there is no usable
tensor (it vanishes when the centres coincide, H&Z Sec. 15.1, and near that its transfer amplifies
the tracking error by the ratio of the baselines); mode ``"poses"`` then checks the points by the
rotation's infinite homographies instead (:func:`rotation_only_homographies`, derivation there).

The candidate is judged by the median of its per-point errors, so that one badly tracked corner
does not condemn a good patch while a patch whose points are mostly off is rejected; the region
centre (the mean of the points seen in all three views, which is the projection of their 3D
centroid up to second-order perspective effects on a small patch) is one more point.

Everything is a plain function over arrays: :func:`check_candidate` for one keyframe triple,
:func:`check_views` for a candidate followed through n >= 3 keyframes (what the front end's
reliability step calls, recording ``accepted``, ``median_error`` and ``reason``), and
:func:`centre_check`, the callable ``landmarks.analysis.reliability.reliable_tracks`` takes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from geometry.trifocal import MIN_TRIPLETS, estimate_trifocal, tensor_from_cameras, triplet_errors

MODES = ("poses", "tracks")


@dataclass(frozen=True)
class TrifocalCheckParams:
    """Parameters of the trifocal landmark check.

    Attributes
    ----------
    mode : {"poses", "tracks"}
        Where the tensor comes from: the keyframes' pose estimates with the intrinsics, or
        RANSAC over the frames' point tracks.
    threshold_px : float
        Largest median per-point error (pixels) of an accepted candidate.  3 px: correct tracks
        err by well under a pixel, with ground-truth or odometry poses or a tensor from tracks,
        while candidates whose track jumped to another region miss by several pixels to
        hundreds (docs/results/trifocal.md); and a 0.3 deg error of one pose moves a point by
        about 3 px at f = 458 px, so 3 px tolerates odometry's relative rotation error over two
        keyframe steps.
    min_points : int
        Points (centre included) seen in all three views needed to judge a candidate; with
        fewer the candidate is rejected (there is nothing to vouch for it).
    ransac_threshold_px : float
        Inlier threshold of the tensor estimated from tracks (mode ``"tracks"``).
    min_track_triplets : int
        Track triplets needed to estimate a tensor in mode ``"tracks"`` (RANSAC on too few
        triplets fits noise).
    seed : int
        RANSAC seed (mode ``"tracks"``), so that runs are reproducible.
    accept_unverifiable : bool
        What to do with a candidate the check cannot judge (too few points seen in all three
        views, no tensor from too few tracks): rejected by default, since only a verified
        candidate is "accepted"; True lets such candidates through (the reason says why).
    min_depth_m : float
        Nearest scene depth (metres, along camera 1's axis) assumed when bounding the parallax
        the baselines can produce (mode ``"poses"``, :func:`rotation_only_homographies`).
        0.5 m: indoors, the textured surfaces a hand-held or robot camera tracks are rarely
        nearer, and RGB-D sensors of the Kinect kind measure nothing nearer than about that.  A
        nearer point gets more parallax than assumed, which only makes the check stricter on it.
    rotation_parallax_px : float
        Below this bound on the parallax (pixels, the largest over the candidate's points and
        views 2, 3, for depths >= ``min_depth_m``) the three views are, for the check, a rotation
        about one centre and are checked by the homographies; above it, by the tensor.  1 px:
        about the error of correct tracks themselves (0.06-0.85 px, docs/results/trifocal.md),
        so the rotation model is then as exact as the tracks, while each point is still allowed
        its own parallax bound on top of ``threshold_px``.
    """

    mode: str = "poses"
    threshold_px: float = 3.0
    min_points: int = 4
    ransac_threshold_px: float = 1.5
    min_track_triplets: int = 20
    seed: int = 0
    accept_unverifiable: bool = False
    min_depth_m: float = 0.5
    rotation_parallax_px: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"trifocal check mode must be one of {list(MODES)}, got {self.mode!r}")
        if not self.threshold_px > 0 or not self.ransac_threshold_px > 0:
            raise ValueError("trifocal check thresholds must be positive")
        if not self.min_depth_m > 0 or not np.isfinite(self.min_depth_m):
            raise ValueError(f"min_depth_m must be positive and finite, got {self.min_depth_m}")
        if not self.rotation_parallax_px >= 0:
            raise ValueError(f"rotation_parallax_px must be >= 0, got {self.rotation_parallax_px}")
        if self.min_points < 1:
            raise ValueError(f"min_points must be at least 1, got {self.min_points}")
        if self.min_track_triplets < MIN_TRIPLETS:
            raise ValueError(
                f"min_track_triplets must be at least {MIN_TRIPLETS}, got {self.min_track_triplets}"
            )


@dataclass
class TrifocalCheckResult:
    """Outcome of checking one candidate.

    Attributes
    ----------
    accepted : bool
    errors : ndarray, shape (m + 1,)
        Per-point error in pixels: the larger of the transfer error in view 3 and the epipolar
        (Sampson) distance of views 1-2; the last entry is the region centre (no extra entry
        when m = 1: the one point is the centre); NaN for points not seen in all three views or
        where the transfer is undefined.
    transfer_errors, epipolar_errors : ndarray, shape (m + 1,)
        The two parts of ``errors``.  For views from (nearly) one centre (the reason says
        "rotation-only"): the homography transfer errors into views 3 and 2, each less the
        point's parallax bound (:func:`rotation_only_homographies`).
    median_error : float
        Median of the finite ``errors`` (NaN when there are none).
    num_points : int
        Finite entries of ``errors``.
    reason : str
        Why it was accepted or rejected, with the numbers, for the run's record.
    tensor : ndarray, shape (3, 3, 3) or None
        The tensor used (to reuse for other candidates of the same keyframes).
    """

    accepted: bool
    errors: np.ndarray
    transfer_errors: np.ndarray
    epipolar_errors: np.ndarray
    median_error: float
    num_points: int
    reason: str
    tensor: np.ndarray | None = field(default=None, repr=False)


def tensor_from_poses(K: np.ndarray, poses: Sequence[np.ndarray]) -> np.ndarray:
    """Tensor of three calibrated views at ``world_T_camera`` poses (H&Z eq. 15.1 via the cameras).

    The cameras are ``K [R^T | -R^T c]`` relative to the first pose (better conditioned than in
    world coordinates far from the origin).
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got shape {K.shape}")
    if len(poses) != 3:
        raise ValueError(f"need three poses, got {len(poses)}")
    T0 = np.asarray(poses[0], dtype=float)
    Ps = []
    for k, pose in enumerate(poses):
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError(f"pose {k} must be a finite 4x4 world_T_camera matrix")
        rel = np.linalg.solve(T0, pose)  # first_T_k
        R, c = rel[:3, :3], rel[:3, 3]
        Ps.append(K @ np.c_[R.T, -R.T @ c])
    return tensor_from_cameras(*Ps)


def tensor_from_tracks(
    tracks: Sequence[np.ndarray], params: TrifocalCheckParams = TrifocalCheckParams()
) -> tuple[np.ndarray | None, str]:
    """RANSAC tensor from the frames' point tracks (three (n, 2) arrays, NaN where lost).

    Returns the tensor (None when it cannot be estimated) and a note on how it was obtained.
    """
    x = _three(tracks, "tracks")
    seen = np.isfinite(x).all(axis=(0, 2))
    n = int(seen.sum())
    if n < params.min_track_triplets:
        return None, f"only {n} track triplets in the three keyframes (need {params.min_track_triplets})"
    try:
        T, inl = estimate_trifocal(
            *(v[seen] for v in x), threshold=params.ransac_threshold_px, seed=params.seed
        )
    except ValueError as exc:
        return None, f"no tensor from {n} track triplets: {exc}"
    return T, f"tensor from {int(inl.sum())} of {n} track triplets"


def track_points(
    images: Sequence[np.ndarray],
    max_points: int = 500,
    min_distance: int = 7,
    fb_px: float = 0.5,
    mask: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Point tracks of three frames for mode ``"tracks"``: Shi-Tomasi corners of the first,
    followed by pyramidal Lucas-Kanade into the next two.

    A track is kept only where the backward flow returns within ``fb_px`` pixels of where it
    started (forward-backward check), in both steps.

    Parameters
    ----------
    images : sequence of three grey uint8 images
    max_points, min_distance : int
        ``cv2.goodFeaturesToTrack`` settings.
    fb_px : float
        Forward-backward tolerance, pixels.
    mask : ndarray, optional
        Where corners may be taken in the first image (e.g. inside a fisheye circle).

    Returns
    -------
    list of three ndarray, shape (n, 2)
    """
    if len(images) != 3:
        raise ValueError(f"need three images, got {len(images)}")
    grey = [np.asarray(im) for im in images]
    if any(g.ndim != 2 or g.dtype != np.uint8 for g in grey):
        raise ValueError("track_points needs grey uint8 images")
    p = cv2.goodFeaturesToTrack(grey[0], max_points, 0.01, min_distance, mask=mask)
    if p is None:
        return [np.zeros((0, 2))] * 3
    pts = [p.reshape(-1, 2).astype(np.float32)]
    keep = np.ones(len(pts[0]), bool)
    lk = {"winSize": (21, 21), "maxLevel": 3}
    for a, b in ((grey[0], grey[1]), (grey[1], grey[2])):
        q, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts[-1].reshape(-1, 1, 2), None, **lk)
        r, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, q, None, **lk)
        fb = np.linalg.norm(r.reshape(-1, 2) - pts[-1], axis=1)
        keep &= (st.ravel() == 1) & (st2.ravel() == 1) & (fb <= fb_px)
        pts.append(q.reshape(-1, 2))
    return [x[keep].astype(float) for x in pts]


def _three(arrays: Sequence[np.ndarray], what: str) -> np.ndarray:
    if len(arrays) != 3:
        raise ValueError(f"{what}: need three views, got {len(arrays)}")
    x = [np.asarray(a, dtype=float) for a in arrays]
    for k, a in enumerate(x):
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(f"{what}: view {k} must be pixel coordinates of shape (n, 2), got {a.shape}")
    if not len(x[0]) == len(x[1]) == len(x[2]):
        raise ValueError(f"{what}: the three views hold {len(x[0])}, {len(x[1])}, {len(x[2])} points")
    if np.isinf(np.stack(x)).any():
        raise ValueError(f"{what}: infinite coordinates (use NaN for points not seen)")
    return np.stack(x)


def rotation_only_homographies(
    K: np.ndarray, poses: Sequence[np.ndarray], x1: np.ndarray, min_depth_m: float = 0.5
) -> tuple[list[np.ndarray], np.ndarray]:
    """The rotations' infinite homographies of views 2 and 3, and how far from them a point can be.

    Derivation.  Let ``first_T_k = (R_k, c_k)`` be camera k's rotation and centre in camera 1's
    frame.  A point seen at pixel ``x1`` (homogeneous, third coordinate 1) at depth ``Z`` along
    camera 1's axis is ``X = Z K^-1 x1`` and projects into view k at::

        x_k ~ K R_k^T (X - c_k) ~ H_k x1 + s v_k,   H_k = K R_k^T K^-1,  v_k = -K R_k^T c_k,  s = 1/Z

    (in world terms ``H_k = K R_k^T R_1 K^-1``, with ``R_k`` the world rotations).  With
    ``a = H_k x1``, the distance of ``pi(a + s v_k)`` (``pi``: dehomogenize) from the
    homography's prediction ``pi(a)`` is ``s |a_z v_xy - v_z a_xy| / (a_z (a_z + s v_z))``, which
    grows monotonically with ``s`` (its derivative is ``|a_z v_xy - v_z a_xy| / (a_z + s v_z)^2``)
    while the point is in front of camera k: the point slides along its epipolar line from
    ``pi(a)`` (``s = 0``, the point at infinity) towards the epipole.  So every depth
    ``Z >= min_depth_m`` puts it within::

        p_k(x1) = | pi(H_k x1 + v_k / min_depth_m) - pi(H_k x1) |

    of the homography's prediction: the parallax bound, to first order ``f |c_k,perp| / Z_min``
    (the baseline across the ray).  Infinite where the direction ``x1`` or its point at
    ``min_depth_m`` is not in front of camera k.  When the centres coincide ``p_k = 0`` and
    ``H_k`` is the exact map between the views (the tensor is then zero, H&Z Sec. 15.1).

    Parameters
    ----------
    K : ndarray, shape (3, 3)
    poses : sequence of three ndarray, shape (4, 4)
        ``world_T_camera`` of the three views.
    x1 : ndarray, shape (n, 2)
        Pixels of view 1 (finite).
    min_depth_m : float
        Nearest depth assumed (:class:`TrifocalCheckParams`).

    Returns
    -------
    homographies : list of two ndarray, shape (3, 3)
        ``H_2``, ``H_3``: view 1 to views 2 and 3.
    parallax : ndarray, shape (2, n)
        ``p_2``, ``p_3`` of every point, pixels.
    """
    K = np.asarray(K, dtype=float)
    if len(poses) != 3:
        raise ValueError(f"need three poses, got {len(poses)}")
    T0 = np.asarray(poses[0], dtype=float)
    Kinv = np.linalg.inv(K)
    h1 = np.c_[np.asarray(x1, dtype=float).reshape(-1, 2), np.ones(len(x1))]
    Hs, bounds = [], []
    for pose in poses[1:]:
        rel = np.linalg.solve(T0, np.asarray(pose, dtype=float))  # first_T_k
        R, c = rel[:3, :3], rel[:3, 3]
        H = K @ R.T @ Kinv
        a = h1 @ H.T
        b = a + (K @ R.T @ -c) / min_depth_m
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.linalg.norm(b[:, :2] / b[:, 2:] - a[:, :2] / a[:, 2:], axis=1)
        p[(a[:, 2] <= 0) | (b[:, 2] <= 0) | ~np.isfinite(p)] = np.inf
        Hs.append(H)
        bounds.append(p)
    return Hs, np.stack(bounds) if bounds else np.zeros((2, 0))


def _centres_coincide(poses: Sequence[np.ndarray]) -> bool:
    c = np.stack([np.asarray(p, dtype=float)[:3, 3] for p in poses])
    return bool(np.abs(c - c[0]).max() <= 1e-12)


def check_candidate(
    views: Sequence[np.ndarray],
    params: TrifocalCheckParams = TrifocalCheckParams(),
    *,
    K: np.ndarray | None = None,
    poses: Sequence[np.ndarray] | None = None,
    tracks: Sequence[np.ndarray] | None = None,
    tensor: np.ndarray | None = None,
) -> TrifocalCheckResult:
    """Accept or reject a landmark candidate by the trifocal transfer of its points.

    Parameters
    ----------
    views : sequence of three ndarray, shape (m, 2)
        The candidate's points in keyframes k, k+1, k+2 (the same m points in each, NaN where
        lost), e.g. ``[track.views[k] for k in three consecutive keyframes]``.
    params : TrifocalCheckParams
    K : ndarray, shape (3, 3), optional
        Intrinsics (mode ``"poses"``).
    poses : sequence of three ndarray, shape (4, 4), optional
        ``world_T_camera`` pose estimates of the three keyframes (mode ``"poses"``).
    tracks : sequence of three ndarray, shape (n, 2), optional
        Point tracks of the three keyframes, NaN where lost (mode ``"tracks"``): e.g. the points
        of every candidate followed through them.
    tensor : ndarray, shape (3, 3, 3), optional
        A tensor already computed for these keyframes (from an earlier result's ``tensor``);
        it overrides ``poses`` and ``tracks``.

    Returns
    -------
    TrifocalCheckResult

    Raises
    ------
    ValueError
        Malformed inputs, or the inputs the mode needs are missing.
    """
    x = _three(views, "views")
    seen = np.isfinite(x).all(axis=(0, 2))
    if x.shape[1] > 1:
        centre = x[:, seen].mean(axis=1) if seen.any() else np.full((3, 2), np.nan)
        pts = np.concatenate([x, centre[:, None]], axis=1)  # (3, m + 1, 2)
        ok = np.r_[seen, seen.any()]
    else:  # a region known by its centre only: that is the one point
        pts, ok = x, seen
    nan = np.full(pts.shape[1], np.nan)
    transfer, epipolar = nan.copy(), nan.copy()

    def unverifiable(why: str, T: np.ndarray | None) -> TrifocalCheckResult:
        verdict = "accepted unverified" if params.accept_unverifiable else "rejected"
        return result(params.accept_unverifiable, f"{verdict}: {why}", T)

    def result(accepted: bool, reason: str, T: np.ndarray | None) -> TrifocalCheckResult:
        err = np.fmax(transfer, epipolar)
        err[np.isnan(transfer) | np.isnan(epipolar)] = np.nan
        fin = err[np.isfinite(err)]
        med = float(np.median(fin)) if len(fin) else float("nan")
        return TrifocalCheckResult(accepted, err, transfer, epipolar, med, len(fin), reason, T)

    homographies = None
    if tensor is None and params.mode == "poses":
        if K is None or poses is None:
            raise ValueError('mode "poses" needs K and the three keyframe poses')
        K = np.asarray(K, dtype=float)
        Hs, parallax = rotation_only_homographies(K, poses, pts[0, ok], params.min_depth_m)
        bound = float(parallax.max()) if ok.any() else float("nan")
        # Too little baseline for any parallax: a rotation about one centre, for the check (see
        # rotation_only_homographies; with no point to bound, only coincident centres are).
        rotation = bound <= params.rotation_parallax_px if ok.any() else _centres_coincide(poses)
        homographies = Hs if rotation else None
        T = None if rotation else tensor_from_poses(K, poses)
        how = "poses"
    elif tensor is None:
        if tracks is None:
            raise ValueError('mode "tracks" needs the point tracks of the three keyframes')
        T, how = tensor_from_tracks(tracks, params)
        if T is None:
            return unverifiable(how, None)
    else:
        T, how = np.asarray(tensor, dtype=float), "given tensor"
    if ok.sum() < params.min_points:
        return unverifiable(f"{int(ok.sum())} points seen in all three views (need {params.min_points})", T)
    what = "trifocal error"
    if homographies is not None:
        # Three views from (nearly) one centre: each point must map by the rotation homographies
        # to within its parallax bound; the error is the distance beyond it.  View 2's error takes
        # the place of the epipolar distance, view 3's that of the transfer error.
        h1 = np.c_[pts[0, ok], np.ones(int(ok.sum()))]
        for H, p, target, out in (
            (homographies[0], parallax[0], pts[1, ok], epipolar),
            (homographies[1], parallax[1], pts[2, ok], transfer),
        ):
            m = h1 @ H.T
            out[ok] = np.maximum(np.linalg.norm(m[:, :2] / m[:, 2:] - target, axis=1) - p, 0.0)
        what = "homography transfer error"
        how = (
            f"rotation-only poses: parallax <= {bound:.2f} px at depth >= {params.min_depth_m:g} m, "
            f"checked by the rotation's homographies"
        )
    else:
        transfer[ok], epipolar[ok] = triplet_errors(T, pts[0, ok], pts[1, ok], pts[2, ok])
    res = result(False, "", T)
    if res.num_points < params.min_points:
        return unverifiable(
            f"transfer undefined for all but {res.num_points} points (need {params.min_points}; "
            f"points at the epipoles), {how}",
            T,
        )
    if res.median_error > params.threshold_px:
        res.reason = f"rejected: median {what} {res.median_error:.2f} px > {params.threshold_px} px ({how})"
    else:
        res.accepted = True
        res.reason = f"accepted: median {what} {res.median_error:.2f} px <= {params.threshold_px} px ({how})"
    return res


def check_views(
    views: Sequence[np.ndarray],
    params: TrifocalCheckParams = TrifocalCheckParams(),
    *,
    K: np.ndarray | None = None,
    poses: Sequence[np.ndarray] | None = None,
    tracks: Sequence[np.ndarray] | None = None,
    keyframes: Sequence[int] | None = None,
    cache: dict[tuple[int, ...], np.ndarray] | None = None,
) -> TrifocalCheckResult:
    """Check a candidate followed through n >= 3 consecutive keyframes, triple by triple.

    Every consecutive triple (k, k+1, k+2) must pass :func:`check_candidate`; the first failing
    triple's result is returned (its reason names the triple), else that of the triple with the
    largest median error.

    Parameters
    ----------
    views : sequence of n ndarray, shape (m, 2)
        The candidate's points in its n keyframes, in order, NaN where lost.
    params, K : as for :func:`check_candidate`
    poses : sequence of n ndarray, shape (4, 4), optional
        Mode ``"poses"``: the keyframes' ``world_T_camera`` estimates.
    tracks : sequence of n ndarray, shape (N, 2), optional
        Mode ``"tracks"``: point tracks of the n keyframes (the same N tracks in each, NaN where
        lost).
    keyframes, cache : optional
        The n keyframe ids and a dict kept by the caller: the tensor of each keyframe triple is
        then computed once and reused for every candidate through it (in mode ``"tracks"``
        each tensor is a RANSAC).  Clear the cache if the poses change.
    """
    n = len(views)
    if n < 3:
        raise ValueError(f"need at least three views, got {n}")
    for what, arr in (("poses", poses), ("tracks", tracks), ("keyframes", keyframes)):
        if arr is not None and len(arr) != n:
            raise ValueError(f"{what}: need one per view ({n}), got {len(arr)}")
    worst: TrifocalCheckResult | None = None
    for s in range(n - 2):
        key = None if keyframes is None or cache is None else tuple(int(k) for k in keyframes[s : s + 3])
        r = check_candidate(
            views[s : s + 3],
            params,
            K=K,
            poses=None if poses is None else poses[s : s + 3],
            tracks=None if tracks is None else tracks[s : s + 3],
            tensor=None if key is None else cache.get(key),
        )
        if key is not None and r.tensor is not None:
            cache[key] = r.tensor
        if n > 3:
            r.reason = f"views {s + 1}-{s + 3} of {n}, {r.reason}"
        if not r.accepted:
            return r
        if worst is None or r.median_error > worst.median_error:
            worst = r
    assert worst is not None
    return worst


@dataclass
class TrifocalRecord:
    """One checked candidate of :func:`centre_check`: where, its error and the verdict."""

    first_view: int
    regions: tuple[int, int, int]
    error: float
    accepted: bool
    reason: str


def centre_check(
    centres: Sequence[np.ndarray],
    params: TrifocalCheckParams = TrifocalCheckParams(),
    *,
    K: np.ndarray | None = None,
    poses: Sequence[np.ndarray] | None = None,
    tracks: Sequence[np.ndarray] | None = None,
    records: list[TrifocalRecord] | None = None,
) -> Callable[[int, np.ndarray], np.ndarray]:
    """The check as a ``landmarks.analysis.reliability.TrifocalCheck`` callable, on region centres.

    For region tracks known by their centres only (seed 000's Kadir-Brady regions), each
    candidate is one point triplet: ``check(first_view, regions)`` gets the ``(n, 3)`` region
    indices of the n candidates through views ``first_view .. first_view + 2`` and returns
    whether each one's centre satisfies the tensor of those views within ``threshold_px``.

    Parameters
    ----------
    centres : sequence of ndarray, shape (n_v, 2)
        Region centres of every view of the sequence.
    params : TrifocalCheckParams
        ``min_points`` is ignored (one point per candidate).
    K, poses : mode ``"poses"``
        Intrinsics and one ``world_T_camera`` pose per view.
    tracks : sequence of ndarray, shape (N, 2), optional
        Mode ``"tracks"``: point tracks of every view (the same N tracks in each, NaN where
        lost).  Without them the tensor of a triple is estimated from the centres of all the
        candidates through it (RANSAC), when there are ``min_track_triplets`` of them.
    records : list, optional
        Every verdict is appended here as a :class:`TrifocalRecord` (rejections with their error).

    Returns
    -------
    callable ``(first_view, regions) -> ndarray of bool``
    """
    one = replace(params, min_points=1)
    if params.mode == "poses" and (K is None or poses is None):
        raise ValueError('mode "poses" needs K and one pose per view')

    def check(first_view: int, regions: np.ndarray) -> np.ndarray:
        regions = np.asarray(regions, dtype=np.int64).reshape(-1, 3)
        v = range(first_view, first_view + 3)
        c = [np.asarray(centres[first_view + o], dtype=float)[regions[:, o]] for o in range(3)]
        kw: dict = {}
        if params.mode == "poses":
            kw = {"K": K, "poses": [poses[i] for i in v]}
        else:
            kw = {"tracks": [tracks[i] for i in v] if tracks is not None else c}
        out = np.zeros(len(regions), bool)
        T = None
        failed = None  # a tensor that could not be estimated: same verdict for all
        for n in range(len(regions)):
            r = failed or check_candidate([p[n : n + 1] for p in c], one, tensor=T, **kw)
            if params.mode == "tracks" and r.tensor is None:
                failed = r
            T = r.tensor if T is None else T  # one tensor per view triple
            out[n] = r.accepted
            if records is not None:
                records.append(
                    TrifocalRecord(
                        first_view, tuple(int(i) for i in regions[n]), r.median_error, r.accepted, r.reason
                    )
                )
        return out

    return check
