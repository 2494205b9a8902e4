"""Walls estimated from depth: plane observations, walls as ``OrientedPlane3`` variables, the graph.

Each keyframe carries the vertical planes segmented in its depth image (camera frame,
``geometry.wall_planes.segment_planes``).  Keyframes are visited in order as for the wall lines
(``slam.walls.tracking``): the pose is predicted from the previous keyframe's *tracked* pose and
the odometry step, each plane is moved into the world frame by it and associated with the
nearest wall of the same orientation (normal angle and offset gates), the pose is refined alone
against the associated walls, and the planes associated again; a plane that matches no wall
starts a new one, initialized from this first observation.  The batch graph is then, in the
spirit of Kaess's *Simultaneous localization and mapping with infinite planes* (ICRA 2015)::

    X(i) --- odometry --- X(i+1)          poses (the usual pose graph, with loop closures)
      \\                    /
       OrientedPlane3Factor              one per plane observation: the wall seen from X(i)
              |
             L(j)                          walls, gtsam.OrientedPlane3 variables

A wall constrains the two rotation directions about its face and the distance to it; the
odometry carries the motion along it.  Walls shared between laps tie the laps together without a
loop closure.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from geometry.compat import renamed_attributes
from geometry.se3 import relative
from geometry.wall_planes import Plane, plane_difference, plane_to_world
from slam.backend.graph import OptimizationResult, optimize
from slam.config import GraphConfig, WallConfig
from slam.types import Factor


@dataclass
class PlaneObservation:
    """A keyframe's plane associated with wall ``wall``: camera-frame ``(n, d)`` and its sigmas."""

    keyframe: int
    wall: int
    plane: np.ndarray  # (4,)
    sigmas: np.ndarray  # (3,) normal (2, radians) and offset (metres), as OrientedPlane3Factor's error


def observation_sigmas(plane: Plane, cfg: WallConfig) -> np.ndarray:
    """The fit's sigmas inflated by ``plane_sigma_scale`` and floored."""
    floor = np.array([np.radians(cfg.plane_min_sigma_deg)] * 2 + [cfg.plane_min_sigma_m])
    return np.maximum(cfg.plane_sigma_scale * plane.sigmas, floor)


def plane_factor(pose_key: int, wall_key: int, obs: PlaneObservation) -> gtsam.NonlinearFactor:
    """``gtsam.OrientedPlane3Factor`` of one observation.

    Gaussian: the python wrapper's constructor takes no robust noise model; wrong associations
    are kept out by the gates of :func:`track_planes` instead.
    """
    return gtsam.OrientedPlane3Factor(
        obs.plane, gtsam.noiseModel.Diagonal.Sigmas(obs.sigmas), pose_key, wall_key
    )


def track_planes(
    planes: list[list[Plane]],
    odometry_poses: list[np.ndarray],
    odometry_covariances: list[np.ndarray],
    cfg: WallConfig,
    smoothing: bool = True,
) -> tuple[list[PlaneObservation], list[np.ndarray], list[np.ndarray]]:
    """Associate every keyframe's ``planes`` with walls, creating walls as they are first seen.

    ``odometry_covariances[i]`` is that of the step ``i - 1 -> i`` (6x6, rotation first); the first
    keyframe starts at its odometry pose.  With ``smoothing`` (default) the poses and walls seen
    so far are kept in ``gtsam.ISAM2`` (odometry and plane factors), so each keyframe is
    predicted from, and associated with, the current smoothed estimate, and every wall improves
    as it is seen again; without it, each wall stays at its first observation and each pose at
    its pose-only refinement (a chain that drifts with the plane errors, until noisy depth makes
    it duplicate walls: docs/results/wall_planes.md).

    Returns
    -------
    observations : list of PlaneObservation
    walls : list of ndarray, shape (4,)
        World ``(n, d)`` of each wall at the end of the tracking (the initial estimate).
    tracked : list of ndarray, shape (4, 4)
        The tracked keyframe poses (the batch optimizer's start).
    """
    observations: list[PlaneObservation] = []
    walls: list[np.ndarray] = []
    tracked: list[np.ndarray] = []
    isam = gtsam.ISAM2() if smoothing else None
    for i, seen in enumerate(planes):
        new, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if i == 0:
            pose, cov = odometry_poses[0], np.diag([1e-6] * 6)
            new.add(
                gtsam.PriorFactorPose3(X(0), gtsam.Pose3(pose), gtsam.noiseModel.Gaussian.Covariance(cov))
            )
        else:
            step = relative(odometry_poses[i - 1], odometry_poses[i])
            pose, cov = tracked[-1] @ step, odometry_covariances[i]
            new.add(
                gtsam.BetweenFactorPose3(
                    X(i - 1), X(i), gtsam.Pose3(step), gtsam.noiseModel.Gaussian.Covariance(cov)
                )
            )
        predicted = pose
        matches = _associate(seen, pose, walls, cfg)
        if matches:
            pose = _refine(predicted, cov, seen, matches, walls, cfg)
            matches = _associate(seen, pose, walls, cfg)
        values.insert(X(i), gtsam.Pose3(pose))
        for k, plane in enumerate(seen):
            if k not in matches:
                matches[k] = len(walls)
                walls.append(plane_to_world(plane.coefficients, pose))
                values.insert(L(matches[k]), gtsam.OrientedPlane3(walls[-1]))
            obs = PlaneObservation(i, matches[k], plane.coefficients, observation_sigmas(plane, cfg))
            observations.append(obs)
            new.add(plane_factor(X(i), L(obs.wall), obs))
        tracked.append(pose)
        if isam is not None:
            isam.update(new, values)
            estimate = isam.calculateEstimate()
            tracked = [estimate.atPose3(X(j)).matrix() for j in range(i + 1)]
            walls = [estimate.atOrientedPlane3(L(j)).planeCoefficients() for j in range(len(walls))]
    return observations, walls, tracked


def _associate(
    seen: list[Plane], pose: np.ndarray, walls: list[np.ndarray], cfg: WallConfig
) -> dict[int, int]:
    """Plane index -> wall index, one-to-one, nearest offset first within both gates."""
    pairs = []
    for k, plane in enumerate(seen):
        world = plane_to_world(plane.coefficients, pose)
        for j, wall in enumerate(walls):
            angle, offset = plane_difference(world, wall)
            if angle <= cfg.plane_max_angle_deg and offset <= cfg.plane_max_offset_m:
                pairs.append((offset, k, j))
    matches: dict[int, int] = {}
    for _, k, j in sorted(pairs):
        if k not in matches and j not in matches.values():
            matches[k] = j
    return matches


def _refine(predicted, cov, seen, matches, walls, cfg) -> np.ndarray:
    """Pose-only Levenberg-Marquardt: the odometry prediction as a prior, the matched walls fixed.

    The python wrapper has no prior factor on ``OrientedPlane3``; a wall is held fixed by an
    ``OrientedPlane3Factor`` from a pose clamped at the identity, where the plane's coordinates
    are the world's.
    """
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    origin = X(1)
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(predicted), gtsam.noiseModel.Gaussian.Covariance(cov)))
    graph.add(gtsam.PriorFactorPose3(origin, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-9)))
    fixed = gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)
    values.insert(X(0), gtsam.Pose3(predicted))
    values.insert(origin, gtsam.Pose3())
    for k, j in matches.items():
        graph.add(gtsam.OrientedPlane3Factor(walls[j], fixed, origin, L(j)))
        values.insert(L(j), gtsam.OrientedPlane3(walls[j]))
        obs = PlaneObservation(0, j, seen[k].coefficients, observation_sigmas(seen[k], cfg))
        graph.add(plane_factor(X(0), L(j), obs))
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    except (RuntimeError, ValueError):
        return predicted
    return result.atPose3(X(0)).matrix()


def wall_plane_graph(observations: list[PlaneObservation]) -> gtsam.NonlinearFactorGraph:
    """One ``OrientedPlane3Factor`` per observation, between ``X(keyframe)`` and ``L(wall)``."""
    graph = gtsam.NonlinearFactorGraph()
    for o in observations:
        graph.add(plane_factor(X(o.keyframe), L(o.wall), o))
    return graph


def wall_values(walls: list[np.ndarray]) -> gtsam.Values:
    """Initial ``OrientedPlane3`` values ``L(j)`` of the walls."""
    values = gtsam.Values()
    for j, w in enumerate(walls):
        values.insert(L(j), gtsam.OrientedPlane3(w))
    return values


def optimize_with_walls(
    factors: list[Factor],
    cfg: GraphConfig,
    extra: gtsam.NonlinearFactorGraph,
    start: list[np.ndarray],
    walls: gtsam.Values,
) -> tuple[OptimizationResult, list[np.ndarray]]:
    """Batch Levenberg-Marquardt over poses and walls, with the loop-closure outlier gate.

    :func:`slam.backend.graph.optimize` from the tracked poses, with the walls' initial values as extra
    variables (its loop-closure outlier gate included).  Returns the result and the optimized
    walls ``(n, d)``.
    """
    if cfg.optimizer != "batch":
        raise ValueError("walls from depth need the batch optimizer; use --optimizer batch")
    if cfg.robust_kernel == "gnc":
        raise ValueError("walls from depth are not combined with robust_kernel 'gnc' yet")
    res = optimize(factors, start, cfg, extra, start, extra_values=walls)
    planes = [res.values.atOrientedPlane3(L(j)).planeCoefficients() for j in range(walls.size())]
    return res, planes


def rigid_alignment(estimated: list[np.ndarray], truth: list[np.ndarray]) -> np.ndarray:
    """``truth_T_estimate``: the rotation and translation that best map the estimated positions
    onto the true ones: evo's Umeyama alignment without scale, the ATE's SE(3) alignment."""
    from evo.core.geometry import umeyama_alignment

    a = np.array([T[:3, 3] for T in estimated]).T
    b = np.array([T[:3, 3] for T in truth]).T
    r, t, _ = umeyama_alignment(a, b, with_scale=False)
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def true_wall_errors(
    walls: list[np.ndarray], true_walls: np.ndarray, truth_T_estimate: np.ndarray | None = None
) -> list[tuple[int, float, float]]:
    """Each estimated wall's nearest true wall: (index, angle deg, offset m); for evaluation.

    ``truth_T_estimate`` maps the estimate's frame into the truth's (:func:`rigid_alignment`).
    """
    out = []
    for w in walls:
        if truth_T_estimate is not None:
            w = plane_to_world(w, truth_T_estimate)
        diffs = [plane_difference(w, t) for t in true_walls]
        j = int(np.argmin([a + 10 * o for a, o in diffs]))
        out.append((j, *diffs[j]))
    return out


__getattr__ = renamed_attributes(__name__, {"optimise_with_walls": "optimize_with_walls"})
