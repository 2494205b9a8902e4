"""Wall-line observations of the keyframes: model-based tracking, then factors for the batch graph.

The association of detected segments with the wall model's lines needs a pose within a few
pixels' worth of the truth, which drifted odometry is not after a few metres.  So keyframes are
visited in order: each one's pose is predicted from the previous keyframe's *tracked* pose and the
odometry step, refined alone against the wall lines it sees (a pose-only Levenberg-Marquardt with
the odometry step as a prior), and its associations kept.  The batch graph then gets one
:func:`slam.walls.line_factors.wall_line_factor` per association.

Doors and corridors look alike, and lines alone cannot tell one door from the next: a prediction
more than a door's width off associates with the neighbouring door's edges.  Tracking keeps the
prediction close; loop closures from the salient patches are what fix the places.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from geometry.camera import PinholeCamera
from geometry.se3 import relative
from geometry.wall_lines import ModelLines, associate, project_lines
from geometry.walls import WallModel
from slam.config import WallConfig
from slam.walls.line_factors import wall_line_factor


@dataclass
class WallObservation:
    """A detected segment associated with a model line; ``points3d``: the visible part's ends."""

    keyframe: int
    line: int  # index into the ModelLines
    points3d: np.ndarray  # (2, 3) world, in front of the camera (the factor projects these)
    segment: np.ndarray  # (2, 2) pixels
    residual_px: float


def track_walls(
    segments: list[np.ndarray],
    odometry_poses: list[np.ndarray],
    odometry_covariances: list[np.ndarray],
    camera: PinholeCamera,
    walls: WallModel,
    lines: ModelLines,
    cfg: WallConfig,
) -> tuple[list[WallObservation], list[np.ndarray]]:
    """Associations of every keyframe's ``segments`` with ``lines``, and the tracked poses.

    ``odometry_covariances[i]`` is that of the step ``i - 1 -> i`` (6x6, rotation first); the first
    keyframe starts at its odometry pose.
    """
    observations: list[WallObservation] = []
    tracked: list[np.ndarray] = []
    for i, found in enumerate(segments):
        if i == 0:
            predicted, cov = odometry_poses[0], np.diag([1e-6] * 6)
        else:
            predicted = tracked[-1] @ relative(odometry_poses[i - 1], odometry_poses[i])
            cov = odometry_covariances[i]
        # Wide gate from the prediction, then refine and re-associate with the tight one.
        matches = observe_lines(i, predicted, found, camera, walls, lines, cfg, cfg.predict_distance_px)
        pose = predicted
        for gate in (cfg.max_distance_px, cfg.max_distance_px):
            if len(matches) < cfg.min_matches:
                break
            pose = refine_pose(predicted, cov, matches, camera, cfg)
            matches = observe_lines(i, pose, found, camera, walls, lines, cfg, gate)
        if len(matches) >= cfg.min_matches:
            observations += matches
        tracked.append(pose)
    return observations, tracked


def wall_line_graph(
    observations: list[WallObservation], camera: PinholeCamera, cfg: WallConfig, key
) -> gtsam.NonlinearFactorGraph:
    """One wall-line factor per observation on pose ``key(keyframe)``."""
    graph = gtsam.NonlinearFactorGraph()
    for o in observations:
        graph.add(
            wall_line_factor(key(o.keyframe), camera.K, o.points3d, o.segment, cfg.sigma_px, cfg.huber_px)
        )
    return graph


def observe_lines(i, pose, segments, camera, walls, lines, cfg, gate_px) -> list[WallObservation]:
    if not len(segments):
        return []
    projected = project_lines(lines, camera, pose, walls)
    out = []
    for m in associate(projected, segments, cfg.max_angle_deg, gate_px):
        pieces = np.flatnonzero(projected.line_index == m.line)
        mid = segments[m.segment].mean(axis=0)
        # the visible piece of that line nearest to the segment
        piece = pieces[np.argmin([np.linalg.norm(projected.endpoints[k].mean(axis=0) - mid) for k in pieces])]
        out.append(WallObservation(i, m.line, projected.points3d[piece], segments[m.segment], m.residual))
    return out


def refine_pose(predicted, cov, matches, camera, cfg) -> np.ndarray:
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(predicted), gtsam.noiseModel.Gaussian.Covariance(cov)))
    graph.push_back(wall_line_graph(matches, camera, cfg, lambda _: 0))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(predicted))
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    except (RuntimeError, ValueError):  # a line end point behind the camera during the iterations
        return predicted
    return result.atPose3(0).matrix()
