"""Evaluation against ground truth: ATE and RPE (through evo, never re-implemented) and
loop-closure correctness."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from geometry.se3 import pose_distance
from slam.loops.revisits import first_look_away

if TYPE_CHECKING:
    from evo.core.trajectory import PoseTrajectory3D


ALIGNMENTS = ("se3", "sim3", "none")


def evo_trajectory(poses: list[np.ndarray], timestamps) -> PoseTrajectory3D:
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(
        poses_se3=[np.asarray(T, float) for T in poses], timestamps=np.asarray(timestamps, float)
    )


def _align(est, ref, align: str) -> str:
    """Align ``est`` to ``ref`` in place as evo does (Umeyama); returns the alignment applied.

    Fewer than three poses, or all on one line, leave Umeyama without a unique answer (evo
    raises): the trajectories are then aligned at their first poses (``evo_ape --align_origin``).
    """
    from evo.core.geometry import GeometryException

    if align == "none":
        return "none"
    try:
        est.align(ref, correct_scale=align == "sim3")
        return align
    except GeometryException:
        est.align_origin(ref)
        return "origin"


def ate_rmse(gt_poses: list[np.ndarray], est_poses: list[np.ndarray], timestamps: list[float]) -> float:
    """Absolute trajectory error: translation RMSE (metres) after SE(3) (Umeyama) alignment, by evo.

    Degenerate trajectories (under three poses, or collinear) are aligned at their first pose.
    """
    from evo.core import metrics

    ref = evo_trajectory(gt_poses, timestamps)
    est = copy.deepcopy(evo_trajectory(est_poses, timestamps))
    _align(est, ref, "se3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


@dataclass
class TrajectoryErrors:
    """ATE and RPE of an estimate against a reference, as evo computes them.

    Attributes
    ----------
    ate_m : dict
        APE of the translation part (metres) after alignment: ``rmse``, ``mean``, ``median``,
        ``max`` (also ``min``, ``std``).
    rpe_trans_m, rpe_rot_deg : dict
        RPE between consecutive matched poses (evo_rpe's default ``--delta 1 --delta_unit f``):
        translation part (metres) and rotation angle (degrees), same statistics.
    alignment : str
        ``se3``, ``sim3``, ``none``, or ``origin`` when Umeyama was degenerate.
    matched : int
        Poses matched by timestamp (evo's nearest-time association within ``max_diff``).
    scale : float
        The Sim(3) scale applied (1 otherwise).
    """

    ate_m: dict
    rpe_trans_m: dict
    rpe_rot_deg: dict
    alignment: str
    matched: int
    scale: float = 1.0

    def to_json(self) -> dict:
        """Flat JSON figures: ``ate_rmse_m``, ``rpe_trans_rmse_m``, ``rpe_rot_rmse_deg``, ..."""
        out: dict = {"alignment": self.alignment, "matched_poses": self.matched, "scale": self.scale}
        parts = (("ate", "m", self.ate_m), ("rpe_trans", "m", self.rpe_trans_m))
        for prefix, unit, stats in (*parts, ("rpe_rot", "deg", self.rpe_rot_deg)):
            for key, value in stats.items():
                out[f"{prefix}_{key}_{unit}"] = value
        return out


def trajectory_errors(
    ref: PoseTrajectory3D, est: PoseTrajectory3D, align: str = "se3", max_diff: float = 0.01
) -> TrajectoryErrors:
    """ATE and RPE through evo's own API (``evo.main_ape.ape``, ``evo.main_rpe.rpe``), with the
    command-line tools' defaults: nearest-time association within ``max_diff`` seconds
    (``--t_max_diff``), Umeyama alignment (``-a``; ``sim3``: ``-as``), RPE over one frame.

    Raises
    ------
    ValueError
        When fewer than two poses match by timestamp.
    """
    from evo.core import metrics
    from evo.core.sync import SyncException
    from evo.main_ape import ape
    from evo.main_rpe import rpe

    if align not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {align!r}; choose one of {', '.join(ALIGNMENTS)}")
    try:
        ref, est = copy.deepcopy(ref).sync_with(copy.deepcopy(est), max_diff=max_diff)
    except SyncException as exc:
        raise ValueError(f"no poses match by timestamp within {max_diff} s ({exc})") from exc
    if ref.num_poses < 2:
        raise ValueError(f"only {ref.num_poses} pose(s) match by timestamp within {max_diff} s; need 2")
    # Align once (degenerate cases fall back to the origin), then let evo compute unaligned
    # errors of the aligned copy: the same numbers as evo_ape -a where Umeyama is defined.
    aligned = copy.deepcopy(est)
    scale = 1.0
    used = align
    if align in ("se3", "sim3"):
        from evo.core.geometry import GeometryException

        try:
            _, _, scale = aligned.align(ref, correct_scale=align == "sim3")
        except GeometryException:
            aligned.align_origin(ref)
            used = "origin"
    a = ape(ref, aligned, metrics.PoseRelation.translation_part)
    kw = {"delta": 1, "delta_unit": metrics.Unit.frames}
    # RPE is invariant to a rigid alignment but not to scale: evo aligns before it, so do we.
    rt = rpe(ref, aligned, metrics.PoseRelation.translation_part, **kw)
    rr = rpe(ref, aligned, metrics.PoseRelation.rotation_angle_deg, **kw)

    def stats(result) -> dict:
        return {k: float(v) for k, v in result.stats.items()}

    return TrajectoryErrors(stats(a), stats(rt), stats(rr), used, ref.num_poses, float(scale))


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
    look_away_deg: float = 0.0,
) -> list[list[int]]:
    """Keyframes that revisit an earlier place, grouped into stretches of about ``stretch_length_m``.

    A keyframe revisits a place when an earlier keyframe at least ``min_separation_m`` back along
    the path, or one the camera looked away from since (its optical axis turned by
    ``look_away_deg``, :func:`slam.loops.revisits.first_look_away`), is a true loop partner.
    Revisiting keyframes at most ``max_gap`` keyframes apart
    form a run; a run of path length L is cut into ``max(1, round(L / stretch_length_m))``
    stretches of equal length.
    """
    pos = np.array([T[:3, 3] for T in gt_poses])
    path = np.asarray(path_lengths, dtype=float)
    revisits = []
    looked_away = first_look_away(gt_poses, look_away_deg)
    for i in range(len(gt_poses)):
        earlier = np.flatnonzero((path[i] - path >= min_separation_m) | (looked_away <= i))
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
