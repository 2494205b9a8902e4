"""Files other tools read: trajectories (through evo's file interface), the map as a PLY point
cloud and, for RGB-D sequences, a TSDF mesh (through Open3D)."""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.io.common import SequenceError

log = logging.getLogger("slam.map.export")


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


MAX_WALL_POINTS = 250_000  # a 100 m x 5 m wall at 5 cm; a longer wall is sampled more coarsely


def map_points(data, wall_step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """The 3D map as coloured points: landmarks' triangulated points (world frame, through the
    optimized pose of their anchor keyframe), wall surfaces sampled every ``wall_step_m`` (from
    the floor, z = 0, to their height; coarser where a wall would need more than
    :data:`MAX_WALL_POINTS`, so that a floorplan in the wrong unit cannot exhaust the memory) and
    the optimized keyframe positions.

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
        length = w.length  # by hypot: no overflow of the squares for absurd coordinates
        if not (np.isfinite(length) and np.isfinite(w.height)):
            continue  # a wall longer than floats reach has no points to draw
        step = max(wall_step_m, np.sqrt(length * abs(w.height) / MAX_WALL_POINTS))
        n_len = max(2, min(int(np.ceil(length / step)) + 1, MAX_WALL_POINTS // 2))
        n_up = max(2, min(int(np.ceil(abs(w.height) / step)) + 1, MAX_WALL_POINTS // n_len))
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


# The odometry choice slam.io.odometry appends to a source (``?odometry=...`` or ``&odometry=...``,
# last): a TUM file, gt, gt-noisy:SEED[?k=v&...] or rgbd[?k=v&...].
_ODOMETRY_SUFFIX = re.compile(r"[?&]odometry=(gt-noisy:\d+(\?.*)?|rgbd(\?.*)?|[^&?]*)$")


def reopen_sequence(source: str):
    """The sequence a map's ``source`` names, for its images and depth: without the odometry
    choice the run appended (RGB-D odometry would be recomputed, and a sequence without odometry
    of its own is fine here).

    Raises
    ------
    SequenceError
        When the sequence cannot be opened (moved, deleted, not a sequence source).
    """
    from slam.io import FORMATS, open_reader, open_sequence

    spec = _ODOMETRY_SUFFIX.sub("", source)
    fmt, colon, path_spec = spec.partition(":")
    if not colon or fmt not in FORMATS:
        raise SequenceError(f"{source}: not a sequence source this toolkit can re-open")
    if fmt == "synthetic":
        return open_sequence(spec)
    if not Path(path_spec.partition("?")[0]).exists():
        raise SequenceError(f"{path_spec.partition('?')[0]}: no such file or directory (the map's sequence)")
    return open_reader(fmt, path_spec)


@dataclass(frozen=True)
class TsdfSettings:
    """TSDF settings of ``slam export --mesh``.

    Attributes
    ----------
    voxel_m : float
        Voxel edge (metres); the mesh's resolution.
    truncation_m : float
        Truncation distance of the signed distance (metres); a few voxels.
    depth_max_m : float
        Depth beyond this is not integrated (far depth is the noisiest on real sensors).
    """

    voxel_m: float = 0.02
    truncation_m: float = 0.08
    depth_max_m: float = 5.0


def keyframe_frames(data):
    """The keyframes' frames re-read from the map's sequence(s): yields ``(keyframe, Frame)``.

    A multi-session map re-opens each session's source.  Frames are matched by their index in
    the sequence (``Keyframe.frame_index``, the ``#N`` of the keyframe's image reference).
    """
    whole = {"source": data.source, "first_keyframe": 0, "keyframes": len(data.keyframes)}
    sessions = data.sessions or [whole]
    for sess in sessions:
        first = sess["first_keyframe"]
        wanted = {data.keyframes[i].frame_index: i for i in range(first, first + sess["keyframes"])}
        if not wanted:
            continue
        sequence = reopen_sequence(sess["source"])
        if sequence.metadata.get("has_depth") is False:
            raise SequenceError(f"{sess['source']}: the sequence has no depth images (a mesh needs RGB-D)")
        last = max(wanted)
        for frame in sequence:
            if frame.index in wanted:
                yield wanted[frame.index], frame
            if frame.index >= last:  # frames are produced lazily: stop reading (or rendering) here
                break


def tsdf_mesh(data, settings: TsdfSettings = TsdfSettings(), keyframes=None, progress=None):
    """The TSDF mesh of an RGB-D map: the keyframes' depth and images integrated at their
    optimized poses into an Open3D ``VoxelBlockGrid`` (Open3D's hashed TSDF volume, the
    successor of ``ScalableTSDFVolume``), then marching cubes.

    The legacy ``ScalableTSDFVolume`` of Open3D 0.20 extracts an empty mesh from the same
    images here (its ``UniformTSDFVolume`` does not, but needs the scene's extent in advance).

    Parameters
    ----------
    data : MapData
        An optimized map whose sequence can be re-opened and has depth.
    settings : TsdfSettings
        Volume settings.
    keyframes : collection of int, optional
        Integrate only these keyframes (default: all).
    progress : callable, optional
        Called as ``progress(done, total)`` after each keyframe read.

    Returns
    -------
    open3d.geometry.TriangleMesh
        Vertex colours from the grey images; vertex normals computed.

    Raises
    ------
    SequenceError
        The sequence cannot be re-opened, or has no depth at the keyframes.
    """
    import open3d as o3d

    if data.optimized_poses is None:
        raise SequenceError("the run stopped before optimization: no optimized trajectory to integrate along")
    f32 = o3d.core.float32
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(f32, f32, f32), attr_channels=(1, 1, 3),
        voxel_size=settings.voxel_m, block_resolution=8, block_count=20000, device=o3d.core.Device("CPU:0"),
    )  # fmt: skip
    # VoxelBlockGrid's truncation is in voxels (trunc_voxel_multiplier), ours in metres
    trunc = settings.truncation_m / settings.voxel_m
    integrated = missing = done = 0
    total = len(data.keyframes) if keyframes is None else len(keyframes)
    for k, frame in keyframe_frames(data):
        if keyframes is not None and k not in keyframes:
            continue
        done += 1
        if progress is not None:
            progress(done, total)
        if frame.depth is None:
            missing += 1
            log.warning("keyframe %d (frame %d): no depth image; not integrated", k, frame.index)
            continue
        K = o3d.core.Tensor(frame.camera.K, o3d.core.float64)
        camera_T_world = o3d.core.Tensor(np.linalg.inv(data.optimized_poses[k]), o3d.core.float64)
        depth = o3d.t.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32))
        grey = np.ascontiguousarray(np.repeat(frame.image[:, :, None], 3, axis=2), dtype=np.float32) / 255.0
        blocks = grid.compute_unique_block_coordinates(
            depth, K, camera_T_world, 1.0, settings.depth_max_m, trunc_voxel_multiplier=trunc
        )
        grid.integrate(blocks, depth, o3d.t.geometry.Image(grey), K, K, camera_T_world, 1.0,
                       settings.depth_max_m, trunc_voxel_multiplier=trunc)  # fmt: skip
        integrated += 1
    if not integrated:
        raise SequenceError(
            f"{data.source}: no keyframe has a depth image ({missing} without); a mesh needs RGB-D"
        )
    mesh = grid.extract_triangle_mesh().to_legacy()
    mesh.compute_vertex_normals()
    return mesh


def write_mesh(path: Path, data, settings: TsdfSettings = TsdfSettings(), progress=None) -> dict[str, int]:
    """Write the TSDF mesh (:func:`tsdf_mesh`) as a binary PLY; returns vertex and triangle counts.

    Raises
    ------
    SequenceError
        As :func:`tsdf_mesh`.
    OSError
        When Open3D cannot write the file.
    """
    import open3d as o3d

    mesh = tsdf_mesh(data, settings, progress=progress)
    if not o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=False):
        raise OSError(f"{path}: Open3D could not write the PLY file")
    return {"vertices": len(mesh.vertices), "triangles": len(mesh.triangles)}
