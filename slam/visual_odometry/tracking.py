"""The keyframe-based feature tracker shared by ``--odometry rgbd`` and ``--odometry stereo``.

A *VO keyframe* (not the SLAM front end's keyframe) holds corners with metric 3D points in its
camera frame (from depth or from stereo: the caller's ``points_3d``).  Every later frame follows
those corners with pyramidal Lucas–Kanade (Bouguet's KLT, ``cv2.calcOpticalFlowPyrLK``), checked
forward and backward, and solves its pose against the keyframe's 3D points: PnP inside RANSAC
(``cv2.solvePnPRansac``, Fischler & Bolles 1981) started from a constant-velocity guess, then a
motion-only Gauss–Newton refinement of the inliers with Huber weights (:func:`refine_pose`; with
depth, also the tracked corners' measured depth).  Measuring each frame against the keyframe
rather than the previous frame keeps the error from growing frame by frame while the camera sees
the same corners; a new keyframe is made when too few corners are still tracked or the camera
has moved too far from the keyframe, and it keeps the corners still tracked with the 3D points
they were first given (a point's position is measured once, so the next keyframe does not inherit
a new error for it).  Too few PnP inliers: the previous motion is assumed, with a warning, and the
next keyframe starts afresh.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from geometry.camera import PinholeCamera
from geometry.se3 import invert, make_pose, pose_distance
from slam.io.sequence import Frame

log = logging.getLogger("slam.visual_odometry")

#: ``points_3d(frame, pixels)``: (n, 3) points in ``frame``'s camera frame, NaN where unknown.
PointSource = Callable[[Frame, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`KeyframeTracker` (also ``--odometry rgbd?key=value``, ``stereo?...``).

    Attributes
    ----------
    max_corners, corner_quality, corner_distance : int, float, float
        Shi–Tomasi corners of a new keyframe (``cv2.goodFeaturesToTrack``): at most this many,
        quality relative to the best corner, minimum spacing in pixels.
    klt_window, klt_levels : int
        KLT window side (pixels) and pyramid levels above the image.
    fb_max_px : float
        Largest forward-backward KLT error (pixels) of a kept track.
    ransac_px, ransac_iterations : float, int
        PnP RANSAC inlier threshold (pixels) and iterations.
    min_inliers : int
        Fewer PnP inliers than this is a failure: the previous motion is assumed, with a warning.
    keyframe_fraction : float
        A new keyframe when fewer than this fraction of the points the keyframe had are still
        tracked (inliers).  High (0.8): the image is refilled with corners often, while the
        points still tracked keep their first 3D position (measured on 150 TUM frames: 0.5 gave
        7 cm of ATE, 0.8 4.8 cm).
    keyframe_max_m, keyframe_max_deg : float
        A new keyframe when the camera is this far (metres, degrees) from the keyframe.
    depth_min, depth_max : float
        Depth range (metres) of a keyframe's points.
    depth_bf : float
        Weight of a tracked point's measured depth in the refinement (RGB-D only): the
        ``baseline x focal`` (pixel metres) of the virtual stereo camera of :func:`refine_pose`.
        400 weighs a depth error as a pixel when its sigma is ``z^2 / 400`` m (2.5 mm at 1 m,
        4 cm at 4 m: a Kinect-class sensor, Khoshelham & Elberink 2012).
    huber_px : float
        Huber threshold of the refinement (pixels).
    """

    max_corners: int = 400
    corner_quality: float = 0.01
    corner_distance: float = 12.0
    klt_window: int = 15
    klt_levels: int = 3
    fb_max_px: float = 1.0
    ransac_px: float = 2.0
    ransac_iterations: int = 100
    min_inliers: int = 15
    keyframe_fraction: float = 0.8
    keyframe_max_m: float = 0.25
    keyframe_max_deg: float = 15.0
    depth_min: float = 0.1
    depth_max: float = 8.0
    depth_bf: float = 400.0
    huber_px: float = 2.0


def rvec_tvec(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's rotation vector and translation of a 4x4 ``cam_T_points``."""
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0], T[:3, 3].reshape(3, 1).copy()


def refine_pose(
    cur_T_obj: np.ndarray,
    obj: np.ndarray,
    img: np.ndarray,
    camera: PinholeCamera,
    depth: np.ndarray | None = None,
    bf: float = 40.0,
    huber_px: float = 2.0,
    iterations: int = 6,
) -> np.ndarray:
    """Motion-only Gauss–Newton refinement of ``cur_T_obj`` on 2D-3D (and depth) matches.

    Residuals: the reprojection error of ``obj`` (n, 3) against ``img`` (n, 2) in pixels and,
    where ``depth`` (n,, NaN where none) measures the point's depth in the current frame, the
    disparity error ``bf (1/z - 1/depth)`` of a virtual stereo camera with ``bf`` pixel metres
    (the RGB-D residual of ORB-SLAM2's motion-only bundle adjustment, Mur-Artal & Tardós 2017).
    The depth term pins translation down, which reprojection alone confuses with rotation when
    a hand-held camera turns fast (on the TUM piece it took ATE from 0.11 m to 0.06 m before the
    points were kept across keyframes).  Huber weights (IRLS) at ``huber_px``; the update is a
    left perturbation ``Exp(xi) T`` with the analytic Jacobian.

    Parameters
    ----------
    cur_T_obj : np.ndarray
        4x4 start: the points' frame in the current camera's.
    obj, img : np.ndarray
        (n, 3) points and (n, 2) pixels they are seen at.
    camera : PinholeCamera
        The current (undistorted) camera.
    depth : np.ndarray, optional
        (n,) measured depth of each point in the current frame, NaN where none.
    bf, huber_px : float
        The virtual stereo camera's baseline x focal (pixel metres) and the Huber threshold.
    iterations : int
        Gauss–Newton steps at most (it stops when a step is below 1e-8).

    Returns
    -------
    np.ndarray
        The refined 4x4 ``cur_T_obj``.
    """
    T = np.asarray(cur_T_obj, float).copy()
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    depth = np.full(len(obj), np.nan) if depth is None else np.asarray(depth, float)
    has_d = np.isfinite(depth) & (depth > 0)
    inv_d = np.where(has_d, 1.0 / np.where(has_d, depth, 1.0), 0.0)
    for _ in range(iterations):
        X = obj @ T[:3, :3].T + T[:3, 3]
        x, y, z = X[:, 0], X[:, 1], np.maximum(X[:, 2], 1e-6)
        r = np.stack([fx * x / z + cx - img[:, 0], fy * y / z + cy - img[:, 1],
                      np.where(has_d, bf * (1.0 / z - inv_d), 0.0)], axis=1)  # fmt: skip
        # d(pixel, disparity)/dX (n, 3, 3), dX/dxi = [-[X]x | I] (n, 3, 6)
        dp = np.zeros((len(X), 3, 3))
        dp[:, 0, 0], dp[:, 0, 2] = fx / z, -fx * x / z**2
        dp[:, 1, 1], dp[:, 1, 2] = fy / z, -fy * y / z**2
        dp[:, 2, 2] = np.where(has_d, -bf / z**2, 0.0)
        dX = np.zeros((len(X), 3, 6))
        dX[:, 0, 1], dX[:, 0, 2], dX[:, 1, 0] = z, -y, -z
        dX[:, 1, 2], dX[:, 2, 0], dX[:, 2, 1] = x, y, -x
        dX[:, :, 3:] = np.eye(3)
        J = (dp @ dX).reshape(-1, 6)  # (3n, 6), rows u, v, disparity of each point
        norm = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2 + r[:, 2] ** 2)
        w = np.repeat(np.where(norm <= huber_px, 1.0, huber_px / np.maximum(norm, 1e-12)), 3)
        Jw = J * w[:, None]
        H, g = Jw.T @ J, Jw.T @ r.ravel()
        try:
            xi = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        T = exp_se3(xi) @ T
        if np.abs(xi).max() < 1e-8:
            break
    return T


def pose_of(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """The 4x4 transform of OpenCV's rotation vector and translation."""
    import cv2

    return make_pose(cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0], tvec)


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """The 4x4 transform of ``xi = (rotation vector, translation)`` (first-order translation)."""
    return pose_of(xi[:3], xi[3:])


class KeyframeTracker:
    """Frame-to-keyframe PnP tracking of KLT corners (see the module docstring).

    Parameters
    ----------
    camera : PinholeCamera
        The frames' (undistorted) camera.
    points_3d : PointSource
        Metric 3D points of pixels of a frame, in its camera frame (depth back-projection, stereo).
    config : TrackerConfig
    name : str
        The odometry's name in warnings.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        points_3d: PointSource,
        config: TrackerConfig,
        name: str,
        use_depth: bool = False,
    ):
        self.camera, self.points_3d, self.config, self.name = camera, points_3d, config, name
        self.use_depth = use_depth  # every frame's points_3d measures depth (RGB-D): refine with it
        self.K = camera.K
        self.pose: np.ndarray | None = None  # world_T_camera of the last frame
        self.velocity = np.eye(4)  # previous_T_current of the last step
        self.kf_pose: np.ndarray | None = None
        self.kf_points = np.zeros((0, 3))  # the keyframe's points (keyframe frame) still tracked
        self.kf_count = 0  # points the keyframe started with
        self.pixels = np.zeros((0, 2), np.float32)  # where they were in the last frame
        self.image = None  # the last frame's (KLT builds its pyramids: OpenCV 5's binding takes no pyramid)
        self.stats = {"frames": 0, "keyframes": 0, "failures": 0, "seconds": 0.0}

    def track(self, frame: Frame) -> np.ndarray:
        """``world_T_camera`` of ``frame`` (the first frame: its ground truth, else the identity)."""
        start = time.perf_counter()
        c = self.config
        if self.pose is None:
            self.pose = np.eye(4) if frame.gt_pose is None else np.asarray(frame.gt_pose, float).copy()
            self._new_keyframe(frame, self.pose)
        else:
            guess = self.pose @ self.velocity
            pose, ok = self._solve(frame, guess)
            if not ok:
                log.warning("frame %d (t=%.6f): %s odometry lost track; the previous motion is assumed",
                            frame.index, frame.timestamp, self.name)  # fmt: skip
                self.stats["failures"] += 1
                pose = guess
                self.kf_points, self.pixels = np.zeros((0, 3)), np.zeros((0, 2), np.float32)  # start afresh
            self.velocity = invert(self.pose) @ pose
            self.pose = pose
            moved_m, moved_deg = (
                (np.inf, np.inf) if self.kf_pose is None else pose_distance(self.kf_pose, pose)
            )
            if (
                not ok
                or len(self.kf_points) < c.keyframe_fraction * self.kf_count
                or moved_m > c.keyframe_max_m
                or moved_deg > c.keyframe_max_deg
            ):
                self._new_keyframe(frame, pose)
        self.image = frame.image
        self.stats["frames"] += 1
        self.stats["seconds"] += time.perf_counter() - start
        return self.pose.copy()

    def _solve(self, frame: Frame, guess: np.ndarray) -> tuple[np.ndarray, bool]:
        """KLT from the last frame, PnP RANSAC and LM against the keyframe; keeps the inliers."""
        import cv2

        c = self.config
        if len(self.kf_points) < c.min_inliers:
            return guess, False
        # the constant-velocity guess predicts where the corners are: KLT starts there
        cur_T_kf = invert(guess) @ self.kf_pose
        predicted, z = self.camera.project(self.kf_points @ cur_T_kf[:3, :3].T + cur_T_kf[:3, 3])
        start = np.where((z > 0)[:, None] & np.isfinite(predicted), predicted, self.pixels)
        start = np.ascontiguousarray(start, np.float32)
        win = (c.klt_window, c.klt_window)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        moved, st, _ = cv2.calcOpticalFlowPyrLK(self.image, frame.image, self.pixels, start.copy(),
                                                winSize=win, maxLevel=c.klt_levels, criteria=criteria,
                                                flags=flags)  # fmt: skip
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(frame.image, self.image, moved, self.pixels.copy(),
                                                 winSize=win, maxLevel=c.klt_levels, criteria=criteria,
                                                 flags=flags)  # fmt: skip
        good = (st.ravel() == 1) & (st_b.ravel() == 1)
        good &= np.linalg.norm(back - self.pixels, axis=1) < c.fb_max_px
        good &= self.camera.contains(moved, margin=1.0)
        if good.sum() < c.min_inliers:
            return guess, False
        obj = np.ascontiguousarray(self.kf_points[good], np.float64)
        img = np.ascontiguousarray(moved[good], np.float64)
        rvec, tvec = rvec_tvec(cur_T_kf)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj, img, self.K, None, rvec, tvec, useExtrinsicGuess=True, iterationsCount=c.ransac_iterations,
            reprojectionError=c.ransac_px, confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE,
        )  # fmt: skip
        if not ok or inliers is None or len(inliers) < c.min_inliers:
            return guess, False
        inl = inliers.ravel()
        depth = None if not self.use_depth else self.points_3d(frame, img[inl])[:, 2]
        found = refine_pose(
            pose_of(rvec, tvec), obj[inl], img[inl], self.camera, depth, c.depth_bf, c.huber_px
        )
        # inliers again under the refined pose: the tracks that survive
        proj, z = self.camera.project(obj @ found[:3, :3].T + found[:3, 3])
        keep = (np.linalg.norm(proj - img, axis=1) < c.ransac_px) & (z > 0)
        if keep.sum() < c.min_inliers:
            return guess, False
        idx = np.flatnonzero(good)[keep]
        self.kf_points, self.pixels = self.kf_points[idx], np.ascontiguousarray(moved[idx], np.float32)
        return self.kf_pose @ invert(found), True

    def _new_keyframe(self, frame: Frame, pose: np.ndarray) -> None:
        """Make ``frame`` the keyframe: the corners still tracked are kept (their 3D points moved
        into its frame, so they keep the position they were first measured at: less drift than
        measuring them again) and new corners with 3D points fill the image up to
        ``max_corners``.  Without enough points the old keyframe stays."""
        import cv2

        c = self.config
        kept = self.kf_points
        if len(kept):
            new_T_old = invert(pose) @ self.kf_pose
            kept = kept @ new_T_old[:3, :3].T + new_T_old[:3, 3]
        want = c.max_corners - len(kept)
        points, corners = np.zeros((0, 3)), np.zeros((0, 2), np.float32)
        if want > 0:
            mask = np.full(frame.image.shape, 255, np.uint8)
            for u, v in np.rint(self.pixels).astype(int):
                cv2.circle(mask, (int(u), int(v)), int(c.corner_distance), 0, -1)
            found = cv2.goodFeaturesToTrack(frame.image, want, c.corner_quality, c.corner_distance, mask=mask,
                                            blockSize=3)  # fmt: skip
            if found is not None:
                corners = found.reshape(-1, 2).astype(np.float32)
                points = self.points_3d(frame, corners)
                valid = np.isfinite(points).all(axis=1)
                valid &= (points[:, 2] >= c.depth_min) & (points[:, 2] <= c.depth_max)
                points, corners = points[valid], corners[valid]
        if len(kept) + len(points) < c.min_inliers:
            log.debug("frame %d: only %d corners with depth for a VO keyframe", frame.index, len(points))
            return
        self.kf_pose = pose.copy()
        self.kf_points = np.concatenate([kept, points])
        self.pixels = np.ascontiguousarray(np.concatenate([self.pixels, corners]), np.float32)
        self.kf_count = len(self.kf_points)
        self.stats["keyframes"] += 1


def tracked_frames(frames: Iterator[Frame], tracker: KeyframeTracker) -> Iterator[Frame]:
    """``frames`` with ``odometry_pose`` from ``tracker``."""
    for f in frames:
        yield dataclasses.replace(f, odometry_pose=tracker.track(f))
