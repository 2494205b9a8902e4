"""Visual odometry from a sequence's own cameras: ms a frame and accuracy, against Open3D's dense one.

On the TUM RGB-D piece (``rgbd_dataset_freiburg1_rpy-start``, 150 frames at 640x480) the
feature-based ``--odometry rgbd`` (``slam.visual_odometry``: KLT corners from a VO keyframe, 3D
from depth, PnP RANSAC, motion-only refinement) is timed beside ``--odometry rgbd-dense``
(Open3D's ``compute_rgbd_odometry``, hybrid Jacobian) on the same frames in the same run; on the
EuRoC piece (``euroc-v1-01-start``, 95 stereo pairs at 752x480) ``--odometry stereo``.  The frames
are read and undistorted once, before any timing (reading is not odometry: its ms a frame is
printed apart); each odometry then runs through ``slam.io.odometry.with_odometry`` on the frames
in memory, so what is timed is what ``slam run`` adds.  The right images of the stereo pairs are
read by the odometry (only at its keyframes), so their reading is in its time.

Accuracy against the ground truth, both trajectories started at the first true pose: ATE (evo,
SE(3)-aligned, ``slam.evaluation.trajectory.ate_rmse``), evo's RPE over 1 s (translation and
rotation, the delta counted in frames: 1 s of them), and the rotation RMSE from the first true
pose without alignment (the TUM piece mostly turns: a constant pose scores 0.079 m of ATE but 49
degrees).  OpenCV runs on one thread (``--threads``), BLAS on one.

    python benchmarks/speed/bench_odometry.py [--repeats 3] [--dense-repeats 1] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

from _common import REPO_ROOT, SHARED_DATA, environment, median, table

sys.path.insert(0, str(REPO_ROOT))

TUM = SHARED_DATA / "rgbd_dataset_freiburg1_rpy-start"
EUROC = SHARED_DATA / "euroc-v1-01-start"


def in_memory(path: Path):
    """The sequence at ``path`` with its frames read once; the seconds a frame reading took."""
    from slam.io import open_sequence

    seq = open_sequence(str(path), need_odometry=False)
    t0 = time.perf_counter()
    frames = list(seq)
    read_s = (time.perf_counter() - t0) / len(frames)
    return dataclasses.replace(seq, frames=lambda: iter(frames)), read_s


def run(seq, source: str, repeats: int) -> tuple[float, list]:
    """Median seconds a frame of ``--odometry source`` on ``seq``, and the last run's frames."""
    from slam.io.odometry import with_odometry

    times, frames = [], []
    for _ in range(max(1, repeats)):
        derived = with_odometry(seq, source)
        t0 = time.perf_counter()
        frames = list(derived)
        times.append((time.perf_counter() - t0) / len(frames))
    return median(times), frames


def accuracy(frames) -> dict:
    """ATE, RPE over 1 s (translation, rotation) and the unaligned rotation RMSE, as table text."""
    import numpy as np
    from evo.core import metrics
    from evo.main_rpe import rpe

    from geometry.se3 import rotation_angle
    from slam.evaluation.trajectory import ate_rmse, evo_trajectory

    gt = [f.gt_pose for f in frames]
    est = [f.odometry_pose for f in frames]
    ts = [f.timestamp for f in frames]
    delta = round(1.0 / np.median(np.diff(ts)))
    rpe_t, rpe_r = (
        rpe(evo_trajectory(gt, ts), evo_trajectory(est, ts), relation, delta=delta,
            delta_unit=metrics.Unit.frames, all_pairs=False).stats["rmse"]
        for relation in (metrics.PoseRelation.translation_part, metrics.PoseRelation.rotation_angle_deg)
    )  # fmt: skip
    angles = [rotation_angle(np.linalg.inv(a) @ b) for a, b in zip(gt, est, strict=True)]
    return {
        "ate_m": f"{ate_rmse(gt, est, ts):.4f}",
        "rpe1s_m": f"{rpe_t:.4f}",
        "rpe1s_deg": f"{rpe_r:.2f}",
        "rot_deg": f"{np.degrees(np.sqrt(np.mean(np.square(angles)))):.2f}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs of each feature odometry (median)")
    parser.add_argument("--dense-repeats", type=int, default=1, help="runs of rgbd-dense (~2 min each)")
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (cv2.setNumThreads)")
    args = parser.parse_args()
    import cv2

    cv2.setNumThreads(args.threads)
    print(environment())
    print(f"OpenCV threads: {cv2.getNumThreads()}\n")
    rows = []
    if TUM.is_dir():
        seq, read_s = in_memory(TUM)
        print(f"{TUM.name}: {len(seq)} frames {seq.camera.width}x{seq.camera.height}, "
              f"reading {1000 * read_s:.1f} ms a frame (not timed below)")  # fmt: skip
        for source, repeats in (("rgbd", args.repeats), ("rgbd-dense", args.dense_repeats)):
            s, frames = run(seq, source, repeats)
            rows.append([TUM.name, source, round(1000 * s, 1), *accuracy(frames).values()])
        ratio = rows[-1][2] / rows[-2][2]
        print(f"rgbd-dense / rgbd, ms a frame: {ratio:.1f}x")
    else:
        print(f"{TUM}: missing, skipped")
    if EUROC.is_dir():
        seq, read_s = in_memory(EUROC)
        print(f"{EUROC.name}: {len(seq)} frames {seq.camera.width}x{seq.camera.height}, "
              f"reading {1000 * read_s:.1f} ms a frame (not timed below)")  # fmt: skip
        s, frames = run(seq, "stereo", args.repeats)
        rows.append([EUROC.name, "stereo", round(1000 * s, 1), *accuracy(frames).values()])
    else:
        print(f"{EUROC}: missing, skipped")
    print()
    header = ["data", "--odometry", "ms a frame", "ATE m", "RPE 1 s m", "RPE 1 s deg", "rotation RMSE deg"]
    print(table(header, rows))


if __name__ == "__main__":
    main()
