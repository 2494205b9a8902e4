"""Trajectory files other tools read (written through evo's file interface)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_tum(path: Path, timestamps: list[float], poses: list[np.ndarray]) -> Path:
    """Write ``world_T_camera`` poses as a TUM trajectory (``t tx ty tz qx qy qz qw``)."""
    from evo.core.trajectory import PoseTrajectory3D
    from evo.tools import file_interface

    traj = PoseTrajectory3D(
        poses_se3=[np.asarray(T) for T in poses], timestamps=np.asarray(timestamps, float)
    )
    file_interface.write_tum_trajectory_file(str(path), traj)
    return path
