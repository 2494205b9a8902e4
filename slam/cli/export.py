"""``slam export map.db``: the trajectory, the pose graph and the 3D map in formats other tools read."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from slam.cli._common import add_logging_options, progress_printer, read_map, writable_file
from slam.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    exp = sub.add_parser("export", help="write a map's trajectory and graph in formats other tools read")
    exp.add_argument("map", help="map file (map.db)")
    exp.add_argument("--tum", help="optimized keyframe trajectory, TUM format (evo reads it)")
    exp.add_argument("--tum-gt", help="ground truth at the same keyframes, TUM format")
    exp.add_argument("--g2o", help="the active pose graph (odometry and kept loop closures) at the optimum")
    exp.add_argument(
        "--kitti", help="optimized keyframe trajectory, KITTI pose format (12 numbers a line, no timestamps)"
    )
    exp.add_argument(
        "--ply",
        help="the 3D map as a coloured point cloud (Open3D): landmark points (red; orange: look-alikes), "
        "walls (grey), keyframe positions (blue)",
    )
    exp.add_argument(
        "--mesh",
        help="RGB-D sequences: a TSDF mesh (Open3D, PLY) of the keyframes' depth along the optimized "
        "trajectory; the sequence is re-read from the source recorded in the map",
    )
    exp.add_argument(
        "--mesh-voxel", type=float, default=0.02, metavar="M", help="TSDF voxel edge (default 0.02 m)"
    )
    exp.add_argument(
        "--mesh-depth-max", type=float, default=5.0, metavar="M", help="depth integrated up to (default 5 m)"
    )
    add_logging_options(exp)
    exp.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    if not (args.g2o or args.tum or args.tum_gt or args.kitti or args.ply or args.mesh):
        raise UsageError("nothing to export: give --tum, --tum-gt, --kitti, --g2o, --ply and/or --mesh")
    data = read_map(args.map)
    from slam.backend.graph import write_g2o
    from slam.io.common import SequenceError
    from slam.map.export import TsdfSettings, write_kitti, write_mesh, write_ply, write_tum

    if data.optimized_poses is None:
        raise UsageError(
            f"{args.map}: the run stopped before optimization; no optimized trajectory to export"
        )
    stamps = [k.timestamp for k in data.keyframes]
    written = []
    if args.tum:
        written.append(write_tum(writable_file(Path(args.tum)), stamps, data.optimized_poses))
    if args.tum_gt:
        if any(k.gt_pose is None for k in data.keyframes):
            raise UsageError(f"{args.map}: the sequence had no ground truth for every keyframe")
        written.append(
            write_tum(writable_file(Path(args.tum_gt)), stamps, [k.gt_pose for k in data.keyframes])
        )
    if args.kitti:
        written.append(write_kitti(writable_file(Path(args.kitti)), data.optimized_poses))
    if args.g2o:
        path = writable_file(Path(args.g2o))
        write_g2o(data.factors, data.optimized_poses, str(path))
        written.append(path)
    if args.ply:
        path = writable_file(Path(args.ply))
        try:
            write_ply(path, data)
        except OSError as exc:
            raise UsageError(str(exc)) from exc
        written.append(path)
    if args.mesh:
        path = writable_file(Path(args.mesh))
        settings = TsdfSettings(args.mesh_voxel, 4 * args.mesh_voxel, args.mesh_depth_max)
        try:
            # a progress line on a terminal only: redirected stderr and --quiet stay clean
            progress = progress_printer(sys.stderr.isatty() and not args.quiet, "mesh: keyframes", every=5)
            write_mesh(path, data, settings, progress)
        except SequenceError as exc:
            raise UsageError(f"--mesh: {exc}") from exc
        except OSError as exc:
            raise UsageError(str(exc)) from exc
        written.append(path)
    for path in written:
        print(path)
    return 0
