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
    max_gap: int = 3,
) -> list[list[int]]:
    """Keyframes that revisit an earlier place, grouped into stretches of about ``stretch_length_m``.

    A keyframe revisits a place when an earlier keyframe at least ``min_separation_m`` back along
    the path is a true loop partner.  Revisiting keyframes at most ``max_gap`` keyframes apart
    form a run; a run of path length L is cut into ``max(1, round(L / stretch_length_m))``
    stretches of equal length.
    """
    pos = np.array([T[:3, 3] for T in gt_poses])
    path = np.asarray(path_lengths, dtype=float)
    revisits = []
    for i in range(len(gt_poses)):
        earlier = np.flatnonzero(path[i] - path >= min_separation_m)
        near = earlier[np.linalg.norm(pos[earlier] - pos[i], axis=1) <= truth.max_distance_m]
        if any(truth.is_true(gt_poses[i], gt_poses[j]) for j in near):
            revisits.append(i)
    runs: list[list[int]] = []
    for i in revisits:
        if runs and i - runs[-1][-1] <= max_gap:
            runs[-1].append(i)
        else:
            runs.append([i])
    stretches = []
    for run in runs:
        start, length = path[run[0]], path[run[-1]] - path[run[0]]
        n = max(1, round(length / stretch_length_m))
        part = np.minimum(((path[run] - start) / max(length, 1e-9) * n).astype(int), n - 1)
        stretches.extend([[i for i, p in zip(run, part, strict=True) if p == k] for k in range(n)])
    return [s for s in stretches if s]
