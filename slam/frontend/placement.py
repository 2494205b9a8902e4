"""Where a learned landmark's points are in 3D: from the anchor view's depth, or by triangulation.

A landmark's verified interior points are stored in its anchor keyframe's camera frame.  They are
placed, in the front end's order of preference (``[frontend] landmark_depth``):

- **from depth** (``"depth"``): the anchor keyframe's depth image (RGB-D) or its stereo pair
  (EuRoC, KITTI) gives each point's depth directly, so no baseline is needed (a hand-held camera
  that mostly turns); the points are then reprojected into every view they were verified in,
  through the odometry, and must land within ``max_reprojection_px`` of where the view's common
  misfit (at most ``max_depth_misfit_deg``) puts them, so that a point whose depth belongs to the
  background behind a silhouette, or a track the odometry contradicts, is dropped
  (:func:`depth_placed`);
- **by triangulation** (``"triangulate"``, and for monocular sequences): the views' odometry poses
  and the DLT, with the reprojection and parallax bounds of
  :class:`slam.config.FrontendConfig`.

``"auto"`` chooses depth when the sequence measures it (a depth image, or a second camera) and
triangulation otherwise; a candidate whose anchor view has no sound depth at all is triangulated.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as Seq

import numpy as np

from geometry.camera import PinholeCamera
from geometry.triangulation import projection_matrix, triangulate_points
from slam.config import CHOICES
from slam.io.sequence import Frame, Sequence

#: Metric 3D points of pixels (n, 2) of a frame, in its camera frame; NaN where unknown.
PointSource = Callable[[Frame, np.ndarray], np.ndarray]

LANDMARK_DEPTH = CHOICES[("frontend", "landmark_depth")]  # "auto", "depth", "triangulate"


def landmark_point_source(sequence: Sequence, mode: str) -> PointSource | None:
    """What places landmark points from depth in ``sequence``, or None to triangulate.

    ``mode``: "auto" (depth images where frames have them, else the stereo pair if the sequence
    has a second camera, else None), "depth" (the same, an error when the sequence has neither)
    or "triangulate" (None).
    """
    if mode not in LANDMARK_DEPTH:
        raise ValueError(f"unknown [frontend] landmark_depth {mode!r}; choose one of {LANDMARK_DEPTH}")
    if mode == "triangulate":
        return None
    from slam.visual_odometry.rgbd import depth_points

    stereo: list = []  # built on the first frame without depth: reads the second camera's calibration

    def points(frame: Frame, pixels: np.ndarray) -> np.ndarray:
        if frame.depth is not None:
            return depth_points(frame, pixels)
        if sequence.stereo is None:
            return np.full((len(pixels), 3), np.nan)
        if not stereo:
            from slam.visual_odometry.stereo import StereoPoints
            from slam.visual_odometry.tracking import TrackerConfig

            stereo.append(StereoPoints(sequence.stereo(), frame.camera, TrackerConfig()))
        return stereo[0](frame, pixels)

    has_depth = sequence.metadata.get("has_depth")
    if has_depth is False and sequence.stereo is None:
        if mode == "depth":
            raise ValueError(
                f"{sequence.source}: [frontend] landmark_depth = 'depth' needs depth images or a second "
                "camera; the sequence has neither (use 'triangulate' or 'auto')"
            )
        return None
    return points


def depth_placed(
    anchor_points: np.ndarray,
    anchor_T_views: Seq[np.ndarray],
    observed: np.ndarray,
    camera: PinholeCamera,
    max_reprojection_px: float,
    max_misfit_deg: float,
    min_views: int,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Points placed from the anchor view's depth: ``(X, good, misfit_deg)``.

    ``anchor_points`` (m, 3): the anchor camera's back-projected points (NaN without sound depth).
    In each view the points are reprojected through the odometry; the median residual vector is
    the odometry's misfit there, common to all points of a patch a few degrees wide, and
    ``misfit_deg`` is the largest over the views (as an angle, ``atan(px / f)``).  A point is good
    when it has depth, lies in front of the camera, is observed in ``min_views`` views and, in
    each, sits within ``max_reprojection_px`` of where the misfit puts it: a point whose depth
    belongs to the background behind a silhouette, or that slid along an edge, is dropped.  When
    the misfit exceeds ``max_misfit_deg`` the track contradicts the odometry (a jump to a
    look-alike, or odometry lost) and no point is good.  This is the three-view check of seed
    000's future work with the depth known: a point transferred by the trifocal tensor is the
    point triangulated from two views and reprojected into the third.
    """
    seen = np.isfinite(observed[..., 0])
    errors = np.full(seen.shape, np.nan)
    misfit = 0.0
    f = 0.5 * (camera.fx + camera.fy)
    with np.errstate(invalid="ignore"):
        in_front = anchor_points[:, 2] > 0
    for v, T in enumerate(anchor_T_views):
        view_T_anchor = np.linalg.inv(T)
        pc = anchor_points @ view_T_anchor[:3, :3].T + view_T_anchor[:3, 3]
        uv, z = camera.project(pc)
        with np.errstate(invalid="ignore"):
            use = seen[v] & np.isfinite(z) & (z > 0)
        if not use.any():
            continue
        residual = observed[v] - uv
        common = np.median(residual[use], axis=0)
        misfit = max(misfit, float(np.degrees(np.arctan(np.linalg.norm(common) / f))))
        errors[v, use] = np.linalg.norm(residual[use] - common, axis=1)
        errors[v, seen[v] & ~use] = np.inf
    with np.errstate(invalid="ignore"):
        fits = np.where(seen, errors <= max_reprojection_px, True).all(axis=0)
    good = fits & (seen.sum(axis=0) >= min_views) & in_front
    if misfit > max_misfit_deg:
        good[:] = False
    return anchor_points, good, misfit


def triangulated(
    anchor_T_views: Seq[np.ndarray],
    observed: np.ndarray,
    camera: PinholeCamera,
    max_reprojection_px: float,
    min_parallax_deg: float,
    min_views: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Points triangulated over their views (DLT): ``(X, good)`` in the anchor frame.

    Points seen in the same views are triangulated together; a point is good when it reprojects
    within ``max_reprojection_px`` in all its views, with at least ``min_parallax_deg`` between
    its first and last view's rays, in front of the anchor camera.
    """
    seen = np.isfinite(observed[..., 0])  # (n_views, m)
    Ps = [projection_matrix(camera.K, T) for T in anchor_T_views]
    X = np.full((observed.shape[1], 3), np.nan)
    good = np.zeros(observed.shape[1], bool)
    for pattern in {tuple(col) for col in seen.T if col.sum() >= min_views}:
        mask = np.array(pattern)
        pts = np.flatnonzero((seen.T == mask).all(axis=1))
        vi = np.flatnonzero(mask)
        Xp, err = triangulate_points([Ps[v] for v in vi], [observed[v, pts] for v in vi])
        a = Xp - anchor_T_views[vi[0]][:3, 3]
        b = Xp - anchor_T_views[vi[-1]][:3, 3]
        with np.errstate(invalid="ignore"):
            cosang = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        parallax = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        ok = (err.max(axis=1) <= max_reprojection_px) & (parallax >= min_parallax_deg) & (Xp[:, 2] > 0)
        X[pts] = Xp
        good[pts] = ok
    return X, good
