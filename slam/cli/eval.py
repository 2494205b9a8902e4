"""``slam eval map.db --gt FILE``: a run's trajectory against a ground-truth file, through evo.

The figures are evo's (``evo.main_ape.ape`` / ``evo.main_rpe.rpe``, the functions behind
``evo_ape`` and ``evo_rpe``) with their command-line defaults, so ``slam eval map.db --gt gt.txt``
and ``evo_ape tum gt.txt est.tum -a`` on ``slam export map.db --tum est.tum`` agree.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geometry.compat import renamed_attributes
from slam.cli._common import add_logging_options, read_map
from slam.errors import UsageError

# slam.evaluation.trajectory.ALIGNMENTS (a test checks they agree), without importing evo for --help
ALIGNMENTS = ("se3", "sim3", "none")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="ATE and RPE of a map's trajectory against a ground-truth file (evo's figures)",
        description="ATE and RPE (RMSE, mean, median, max) of the optimized keyframe trajectory against "
        "a ground-truth trajectory, computed by evo with evo_ape's and evo_rpe's defaults.",
    )
    p.add_argument("map", help="map file (map.db)")
    p.add_argument(
        "--gt", required=True, help="ground truth: TUM text (t tx ty tz qx qy qz qw) or EuRoC CSV (.csv)"
    )
    p.add_argument(
        "--align",
        choices=ALIGNMENTS,
        default="se3",
        help="se3 (evo -a, default), sim3 (evo -as: also scale, for monocular) or none",
    )
    p.add_argument(
        "--gt-frame",
        choices=["auto", "camera", "body"],
        default="auto",
        help="the frame the ground truth poses are of: body (composed with the sequence's body_T_camera, "
        "e.g. EuRoC's T_BS, stored in the map), camera, or auto (body when the map stores body_T_camera)",
    )
    p.add_argument(
        "--trajectory",
        choices=["optimized", "odometry"],
        default="optimized",
        help="which of the map's keyframe trajectories to evaluate (default optimized)",
    )
    p.add_argument(
        "--max-diff", type=float, default=0.01, help="timestamp association window in s (evo's default 0.01)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    add_logging_options(p)
    p.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> int:
    data = read_map(args.map)
    from slam.evaluation.trajectory import evo_trajectory, trajectory_errors
    from slam.io.common import SequenceError
    from slam.io.euroc import read_euroc_groundtruth

    if args.trajectory == "optimized" and data.optimized_poses is None:
        raise UsageError(f"{args.map}: the run stopped before optimization; try --trajectory odometry")
    poses = (
        data.optimized_poses if args.trajectory == "optimized" else [k.odometry_pose for k in data.keyframes]
    )
    gt_path = Path(args.gt)
    if not gt_path.is_file():
        raise UsageError(f"{gt_path}: no such ground-truth file")
    try:
        gt = read_euroc_groundtruth(gt_path)
    except SequenceError as exc:
        raise UsageError(str(exc)) from exc
    body_T_camera = data.metadata.get("body_T_camera")
    frame = args.gt_frame
    if frame == "auto":
        frame = "body" if body_T_camera is not None else "camera"
    gt_poses = gt.poses
    if frame == "body":
        if body_T_camera is None:
            raise UsageError(f"{args.map}: --gt-frame body, but the map stores no body_T_camera")
        import numpy as np

        gt_poses = [T @ np.asarray(body_T_camera) for T in gt.poses]
    est = evo_trajectory(poses, [k.timestamp for k in data.keyframes])
    try:
        errors = trajectory_errors(evo_trajectory(gt_poses, gt.timestamps), est, args.align, args.max_diff)
    except ValueError as exc:
        raise UsageError(f"{args.map} against {gt_path}: {exc}") from exc
    figures = {
        "map": args.map,
        "gt": str(gt_path),
        "gt_frame": frame,
        "trajectory": args.trajectory,
        "keyframes": len(data.keyframes),
        **errors.to_json(),
    }
    if args.json:
        print(json.dumps(figures))
        return 0
    print(f"map {args.map}  against {gt_path} ({frame} frame)")
    print(f"  matched poses   {errors.matched} of {len(data.keyframes)} keyframes")
    print(
        f"  alignment       {errors.alignment}"
        + (f" (scale {errors.scale:.4f})" if args.align == "sim3" else "")
    )
    rows = [("ATE", "m", errors.ate_m), ("RPE trans", "m", errors.rpe_trans_m)]
    for name, unit, stats in [*rows, ("RPE rot", "deg", errors.rpe_rot_deg)]:
        print(
            f"  {name:15s} rmse {stats['rmse']:.4f}  mean {stats['mean']:.4f}  "
            f"median {stats['median']:.4f}  max {stats['max']:.4f} {unit}"
        )
    return 0


__getattr__ = renamed_attributes(__name__, {"add_eval_parser": "add_parser"})
