"""Evaluation against ground truth: ATE (via evo) and loop-closure correctness."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from geometry.se3 import pose_distance


def ate_rmse(gt_poses: list[np.ndarray], est_poses: list[np.ndarray], timestamps: list[float]) -> float:
    """Absolute trajectory error: translation RMSE (metres) after SE(3) (Umeyama) alignment, by evo."""
    from evo.core import metrics, sync  # noqa: F401  (evo is imported lazily: it pulls in matplotlib)
    from evo.core.trajectory import PoseTrajectory3D

    t = np.asarray(timestamps, dtype=float)
    ref = PoseTrajectory3D(poses_se3=[np.asarray(T) for T in gt_poses], timestamps=t)
    est = PoseTrajectory3D(poses_se3=[np.asarray(T) for T in est_poses], timestamps=t)
    est = copy.deepcopy(est)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


@dataclass(frozen=True)
class LoopTruth:
    """When a loop closure counts as true: its keyframes' ground-truth poses are this close."""

    max_distance_m: float = 0.5
    max_angle_deg: float = 30.0

    def is_true(self, gt_a: np.ndarray, gt_b: np.ndarray) -> bool:
        d, a = pose_distance(gt_a, gt_b)
        return d <= self.max_distance_m and a <= self.max_angle_deg


def revisited_stretches(
    gt_poses: list[np.ndarray],
    path_lengths: list[float],
    min_separation_m: float,
    stretch_length_m: float = 10.0,
    truth: LoopTruth = LoopTruth(),
) -> list[list[int]]:
    """Keyframes that revisit an earlier place, cut into stretches of at most ``stretch_length_m``.

    A keyframe revisits a place when an earlier keyframe at least ``min_separation_m`` back along
    the path is a true loop partner.  Consecutive revisiting keyframes form a stretch; a stretch
    is cut every ``stretch_length_m`` metres of path.
    """
    pos = np.array([T[:3, 3] for T in gt_poses])
    path = np.asarray(path_lengths)
    stretches: list[list[int]] = []
    current: list[int] = []
    for i in range(len(gt_poses)):
        earlier = np.flatnonzero(path[i] - path >= min_separation_m)
        near = earlier[np.linalg.norm(pos[earlier] - pos[i], axis=1) <= truth.max_distance_m]
        revisit = any(truth.is_true(gt_poses[i], gt_poses[j]) for j in near)
        if revisit and current and (i - current[-1] > 3 or path[i] - path[current[0]] > stretch_length_m):
            stretches.append(current)
            current = []
        if revisit:
            current.append(i)
    if current:
        stretches.append(current)
    return stretches
