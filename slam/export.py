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


def write_kitti(path: Path, poses: list[np.ndarray]) -> Path:
    """Write ``world_T_camera`` poses as a KITTI odometry pose file (12 numbers per line: the
    row-major top 3x4 of each pose; no timestamps)."""
    from evo.core.trajectory import PosePath3D
    from evo.tools import file_interface

    file_interface.write_kitti_poses_file(str(path), PosePath3D(poses_se3=[np.asarray(T) for T in poses]))
    return path


# PLY colours (RGB in [0, 1]): what a point is, readable in any viewer without a legend
LANDMARK_COLOUR = (0.85, 0.1, 0.1)  # distinctive landmark points
LOOK_ALIKE_COLOUR = (1.0, 0.6, 0.0)  # points of landmarks with a look-alike elsewhere
WALL_COLOUR = (0.6, 0.6, 0.6)
TRAJECTORY_COLOUR = (0.1, 0.3, 0.9)


def map_points(data, wall_step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """The 3D map as coloured points: landmarks' triangulated points (world frame, through the
    optimised pose of their anchor keyframe), wall surfaces sampled every ``wall_step_m`` (from
    the floor, z = 0, to their height) and the optimised keyframe positions.

    Returns points (n, 3), colours (n, 3) and how many points of each kind.
    """
    poses = (
        data.optimized_poses
        if data.optimized_poses is not None
        else [k.odometry_pose for k in data.keyframes]
    )
    pts, cols, counts = [], [], {"landmark_points": 0, "wall_points": 0, "trajectory_points": 0}
    for lm in data.landmarks:
        p = np.asarray(lm.points_3d, float).reshape(-1, 3)
        if not len(p):
            continue
        T = poses[lm.keyframe]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        cols.append(np.tile(LANDMARK_COLOUR if lm.distinctive else LOOK_ALIKE_COLOUR, (len(p), 1)))
        counts["landmark_points"] += len(p)
    for w in data.walls.walls if data.walls else []:
        a, b = np.asarray(w.start, float), np.asarray(w.end, float)
        n_len = max(2, int(np.ceil(np.linalg.norm(b - a) / wall_step_m)) + 1)
        n_up = max(2, int(np.ceil(w.height / wall_step_m)) + 1)
        s, z = np.meshgrid(np.linspace(0, 1, n_len), np.linspace(0, w.height, n_up))
        xy = a + s.reshape(-1, 1) * (b - a)
        pts.append(np.column_stack([xy, z.reshape(-1)]))
        cols.append(np.tile(WALL_COLOUR, (len(xy), 1)))
        counts["wall_points"] += len(xy)
    if len(poses):
        pts.append(np.array([T[:3, 3] for T in poses]))
        cols.append(np.tile(TRAJECTORY_COLOUR, (len(poses), 1)))
        counts["trajectory_points"] = len(poses)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), counts
    return np.vstack(pts), np.vstack(cols), counts


def write_ply(path: Path, data) -> dict[str, int]:
    """Write the map's points (:func:`map_points`) as a coloured PLY point cloud through Open3D.

    Returns the counts of each kind of point.

    Raises
    ------
    OSError
        When Open3D cannot write the file.
    """
    import open3d as o3d

    points, colours, counts = map_points(data)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    cloud.colors = o3d.utility.Vector3dVector(colours)
    # Open3D reports failure by its return value (and a log line), not by raising
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"{path}: Open3D could not write the PLY file")
    return counts
