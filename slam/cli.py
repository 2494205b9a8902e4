"""The ``slam`` command line: thin tools over the pipeline.

Exit status: 0 success, 2 bad input (unknown format, missing path, unreadable or unwritable file,
bad config), 1 an unexpected failure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from slam.config import RunConfig

DEFAULT_DEMO = "synthetic:hallway"


class UsageError(Exception):
    """Bad input from the user: reported on stderr with exit status 2."""


def _progress(enabled: bool, label: str = "frames", every: int = 25):
    if not enabled:
        return None

    def show(n: int, total: int) -> None:
        if n == total or n % every == 0:
            sys.stderr.write(f"\r{label} {n}/{total}")
            if n == total:
                sys.stderr.write("\n")
            sys.stderr.flush()

    return show


def _writable_file(path: Path) -> Path:
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory, expected a file path")
    if not parent.is_dir():
        raise UsageError(f"{path}: cannot write: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UsageError(f"{path}: cannot write: permission denied")
    return path


def _load_config(path: str | None, args: argparse.Namespace | None = None) -> RunConfig:
    """The config file's settings (or the defaults), then the switches given on the command line."""
    try:
        config = RunConfig() if path is None else RunConfig.load(path)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    if args is not None:
        if args.trifocal is not None:
            # "on" is "poses" (the tensor from the keyframes' odometry), kept for older scripts
            config.frontend.trifocal = "poses" if args.trifocal == "on" else args.trifocal
        if args.loop_closing is not None:
            config.loops.enabled = args.loop_closing == "on"
        if args.optimizer is not None:
            config.graph.optimizer = args.optimizer
        if args.init is not None:
            config.graph.init = args.init
        if args.wall_lines is not None:
            config.walls.enabled = args.wall_lines == "on"
        if args.wall_source is not None:
            config.walls.source = args.wall_source
    return config


def _run(
    spec: str,
    fmt: str | None,
    out: Path,
    config: RunConfig,
    plot: Path | None,
    as_json: bool,
    progress: bool,
    floorplan: str | None = None,
    old_map: Path | None = None,
    odometry: str | None = None,
    report: Path | None = None,
) -> int:
    from slam.io import SequenceError, open_sequence
    from slam.mapstore import load_map
    from slam.pipeline import run_sequence
    from slam.report import plot_top_view, text_summary

    try:
        sequence = open_sequence(spec, fmt, odometry)
    except SequenceError as exc:
        raise UsageError(str(exc)) from exc
    if floorplan is not None:
        from geometry.walls import WallModel

        try:
            sequence.wall_model = WallModel.load(floorplan)
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
    if config.walls.enabled and config.walls.source == "floorplan" and sequence.wall_model is None:
        raise UsageError(
            f"{spec}: --wall-lines needs a wall model (--floorplan FILE), or --wall-source depth for "
            "walls estimated from an RGB-D sequence's depth; this sequence has neither"
        )
    if config.walls.enabled and config.graph.optimizer == "isam2":
        raise UsageError("--wall-lines needs --optimizer batch (the wall-line factors are batch-only)")
    if old_map is not None:
        summary = _run_joined(sequence, old_map, out, config, progress)
    else:
        try:
            summary = run_sequence(sequence, out, config, _progress(progress)).summary
        except SequenceError as exc:  # found while reading frames; the stages written stay in the map
            raise UsageError(f"{exc} ({out} keeps the stages committed before)") from exc
    data = load_map(out)
    if plot is not None:
        plot_top_view(data, plot)
    page = None
    if report is not None:
        from slam.report_html import write_report

        page = write_report(data, report, out)
    if as_json:
        extra = {"report": str(page)} if page else {}
        print(json.dumps({**summary, "map": str(out), "plot": str(plot) if plot else None, **extra}))
    else:
        print(text_summary(data, out))
        if plot is not None:
            print(f"  top view        {plot}")
        if page is not None:
            print(f"  report          {page}")
    return 0


def _run_joined(sequence, old_map: Path, out: Path, config: RunConfig, progress: bool) -> dict:
    from slam.mapstore import MapFileError
    from slam.multisession import run_joined

    if old_map.resolve() == out.resolve():
        raise UsageError(f"{out}: --out must differ from --map (the old map is read, never rewritten)")
    if config.walls.enabled:
        raise UsageError("--wall-lines is not supported with --map yet (batch joint graph without walls)")
    try:
        summary = run_joined(sequence, old_map, out, config, progress=_progress(progress))
    except (MapFileError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    if not summary["joined"]:
        print(f"slam run: warning: not joined: {summary['relocalisations']} keyframe(s) relocalised in "
              f"{old_map}, {summary['relocalisations_consistent']} consistent (2 needed); {out} holds "
              "the new run as a separate session", file=sys.stderr)  # fmt: skip
    return summary


def cmd_demo(args: argparse.Namespace) -> int:
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out_dir}: cannot create output directory: {exc.strerror}") from exc
    out = _writable_file(out_dir / "map.db")
    report = None
    if not args.no_report:
        report = out_dir / "report"
        try:
            report.mkdir(exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{report}: cannot create report directory: {exc.strerror}") from exc
        _writable_file(report / "index.html")
    return _run(
        args.sequence, None, out, _load_config(args.config, args), out_dir / "top_view.png", args.json,
        args.progress, report=report,
    )  # fmt: skip


def cmd_run(args: argparse.Namespace) -> int:
    out = _writable_file(Path(args.out))
    plot = _writable_file(Path(args.plot)) if args.plot else None
    config = _load_config(args.config, args)
    old_map = Path(args.map) if args.map else None
    if old_map is not None and not old_map.is_file():
        raise UsageError(f"{old_map}: no such map file")
    return _run(
        args.sequence, args.format, out, config, plot, args.json, args.progress, args.floorplan, old_map,
        args.odometry,
    )  # fmt: skip


def cmd_inspect(args: argparse.Namespace) -> int:
    from slam.mapstore import MapFileError, load_map
    from slam.report import text_summary

    try:
        data = load_map(args.map)
    except MapFileError as exc:
        raise UsageError(str(exc)) from exc
    plot = None
    if args.report:
        report = Path(args.report)
        try:
            report.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{report}: cannot create report directory: {exc.strerror}") from exc
        from slam.report_html import write_report

        _writable_file(report / "index.html")
        page = write_report(data, report, args.map)
        plot = report / "top_view.png"
    if args.json:
        from slam.report import written_stage

        stage = written_stage(data)
        status = {"complete": stage == "summary", "written": stage, "keyframes": len(data.keyframes),
                  "landmarks": len(data.landmarks)}  # fmt: skip
        print(json.dumps({**status, **data.summary, "map": args.map, "plot": str(plot) if plot else None}))
    else:
        print(text_summary(data, args.map))
        if plot:
            print(f"  top view        {plot}")
            print(f"  report          {page}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from slam.export import TsdfSettings, write_kitti, write_mesh, write_ply, write_tum
    from slam.graph import write_g2o
    from slam.mapstore import MapFileError, load_map
    from slam.readers.common import SequenceError

    if not (args.g2o or args.tum or args.tum_gt or args.kitti or args.ply or args.mesh):
        raise UsageError("nothing to export: give --tum, --tum-gt, --kitti, --g2o, --ply and/or --mesh")
    try:
        data = load_map(args.map)
    except MapFileError as exc:
        raise UsageError(str(exc)) from exc
    if data.optimized_poses is None:
        raise UsageError(
            f"{args.map}: the run stopped before optimisation; no optimised trajectory to export"
        )
    stamps = [k.timestamp for k in data.keyframes]
    written = []
    if args.tum:
        written.append(write_tum(_writable_file(Path(args.tum)), stamps, data.optimized_poses))
    if args.tum_gt:
        if any(k.gt_pose is None for k in data.keyframes):
            raise UsageError(f"{args.map}: the sequence had no ground truth for every keyframe")
        written.append(
            write_tum(_writable_file(Path(args.tum_gt)), stamps, [k.gt_pose for k in data.keyframes])
        )
    if args.kitti:
        written.append(write_kitti(_writable_file(Path(args.kitti)), data.optimized_poses))
    if args.g2o:
        path = _writable_file(Path(args.g2o))
        write_g2o(data.factors, data.optimized_poses, str(path))
        written.append(path)
    if args.ply:
        path = _writable_file(Path(args.ply))
        try:
            write_ply(path, data)
        except OSError as exc:
            raise UsageError(str(exc)) from exc
        written.append(path)
    if args.mesh:
        path = _writable_file(Path(args.mesh))
        settings = TsdfSettings(args.mesh_voxel, 4 * args.mesh_voxel, args.mesh_depth_max)
        try:
            # a progress line on a terminal only: redirected stderr and --quiet stay clean
            progress = _progress(sys.stderr.isatty() and not args.quiet, "mesh: keyframes", every=5)
            write_mesh(path, data, settings, progress)
        except SequenceError as exc:
            raise UsageError(f"--mesh: {exc}") from exc
        except OSError as exc:
            raise UsageError(str(exc)) from exc
        written.append(path)
    for path in written:
        print(path)
    return 0


def cmd_optimize(args: argparse.Namespace) -> int:
    import numpy as np

    from slam import posegraph

    try:
        pg = posegraph.load_g2o(args.input)
    except posegraph.PoseGraphError as exc:
        raise UsageError(str(exc)) from exc
    out = _writable_file(Path(args.out))
    result = posegraph.optimise(pg, robust=args.robust, init=args.init)
    kept = np.setdiff1d(np.arange(len(pg.edges)), result.outliers)
    graph = posegraph.build_graph(pg, kept)
    posegraph.save_g2o(out, graph, result.values)
    summary = {
        "input": args.input,
        "output": str(out),
        "dimension": "3d" if pg.is3d else "2d",
        "poses": int(pg.initial.size()),
        "edges": len(pg.edges),
        "loop_closures": int((~pg.odometry).sum()),
        "robust": result.robust,
        "init": result.init,
        "initial_error": result.initial_error,
        "final_error": result.final_error,
        "final_error_inliers": result.final_error_inliers,
        "iterations": result.iterations,
        "seconds": result.seconds,
        "outliers_rejected": len(result.outliers),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:20s}{value}")
    return 0


def _add_logging_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quiet", action="store_true", help="no progress and no warnings (skipped frames), errors only"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logs on stderr")


def _configure_logging(args: argparse.Namespace) -> None:
    """Warnings (a skipped frame, a missing depth image) go to stderr, named after the command;
    with progress on (a terminal, ``--progress``) also the stages of a run."""
    import logging

    level = logging.WARNING
    if getattr(args, "verbose", False):
        level = logging.DEBUG
    elif getattr(args, "quiet", False):
        level = logging.ERROR
        args.progress = False
    elif getattr(args, "progress", False):
        level = logging.INFO  # the stages of a run (optimising, ...) on a terminal

    class Format(logging.Formatter):
        def format(self, record: logging.LogRecord) -> str:
            kind = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
            return f"slam {args.command}: {kind}{record.getMessage()}"

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(Format())
    root = logging.getLogger("slam")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by the commands that run the pipeline."""
    parser.add_argument("--config", help="TOML file overriding stage defaults")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the run's figures")
    parser.add_argument("--progress", action="store_true", default=sys.stderr.isatty(), help="show progress")
    _add_logging_options(parser)
    parser.add_argument(
        "--trifocal",
        choices=["off", "poses", "tracks", "on"],
        help="trifocal check of landmark candidates: the tensor from the keyframes' poses (default; "
        "'on' means the same) or estimated from the frames' point tracks (for unreliable odometry)",
    )
    parser.add_argument("--loop-closing", choices=["on", "off"], help="loop closure detection (default on)")
    parser.add_argument("--wall-lines", choices=["on", "off"], help="wall factors in the graph (default off)")
    parser.add_argument(
        "--wall-source",
        choices=["floorplan", "depth"],
        help="with --wall-lines on: lines of the given floorplan (default), or vertical planes "
        "segmented from the keyframes' depth as OrientedPlane3 variables (RGB-D sequences)",
    )
    parser.add_argument(
        "--optimizer", choices=["batch", "isam2"], help="batch LM (default) or incremental iSAM2"
    )
    parser.add_argument(
        "--init", choices=["auto", "chordal", "odometry"], help="initial estimate of the batch optimiser"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="slam", description="Offline visual SLAM with salient-patch landmarks.")
    sub = p.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the main job on the embedded rendered hallway")
    demo.add_argument("--out", default="slam-demo", help="output directory (default: ./slam-demo)")
    demo.add_argument("--sequence", default=DEFAULT_DEMO, help=argparse.SUPPRESS)
    demo.add_argument(
        "--no-report", action="store_true",
        help="skip DIR/report/index.html (the report of `slam inspect --report`: about 10 s more)",
    )  # fmt: skip
    _add_run_options(demo)
    demo.set_defaults(func=cmd_demo)

    run = sub.add_parser("run", help="offline SLAM on a sequence")
    run.add_argument("sequence", help="e.g. synthetic:hallway?seed=1&laps=3&size=small&resolution=640x480")
    run.add_argument(
        "--format",
        help="force the sequence format (default: detected from the path): "
        "synthetic, euroc, tum, kitti, folder, video, bag",
    )
    run.add_argument(
        "--odometry",
        metavar="SOURCE",
        help="where odometry comes from: sequence (default), a TUM trajectory FILE, gt, gt-noisy:SEED "
        "(ground truth with a seeded drift, slam.odometry.DriftModel; for sequences without odometry), "
        "or rgbd (Open3D RGB-D odometry, needs depth)",
    )
    run.add_argument("--out", required=True, help="map file to write (SQLite)")
    run.add_argument("--plot", help="also write a top-view PNG here")
    run.add_argument(
        "--map",
        help="an earlier run's map file: relocalise this run in it and optimise both in one frame "
        "(multi-session; --out gets both sessions)",
    )
    run.add_argument(
        "--floorplan", help="wall model JSON (walls and doors, see geometry.walls.WallModel) for --wall-lines"
    )
    _add_run_options(run)
    run.set_defaults(func=cmd_run)

    ins = sub.add_parser("inspect", help="summarise a map file, optionally write plots")
    ins.add_argument("map", help="map file (map.db)")
    ins.add_argument(
        "--report", help="directory for an HTML report (index.html) with PNG figures, the top view among them"
    )
    ins.add_argument("--json", action="store_true", help="print the stored summary as JSON")
    ins.set_defaults(func=cmd_inspect)

    exp = sub.add_parser("export", help="write a map's trajectory and graph in formats other tools read")
    exp.add_argument("map", help="map file (map.db)")
    exp.add_argument("--tum", help="optimised keyframe trajectory, TUM format (evo reads it)")
    exp.add_argument("--tum-gt", help="ground truth at the same keyframes, TUM format")
    exp.add_argument("--g2o", help="the active pose graph (odometry and kept loop closures) at the optimum")
    exp.add_argument(
        "--kitti", help="optimised keyframe trajectory, KITTI pose format (12 numbers a line, no timestamps)"
    )
    exp.add_argument(
        "--ply",
        help="the 3D map as a coloured point cloud (Open3D): landmark points (red; orange: look-alikes), "
        "walls (grey), keyframe positions (blue)",
    )
    exp.add_argument(
        "--mesh",
        help="RGB-D sequences: a TSDF mesh (Open3D, PLY) of the keyframes' depth along the optimised "
        "trajectory; the sequence is re-read from the source recorded in the map",
    )
    exp.add_argument(
        "--mesh-voxel", type=float, default=0.02, metavar="M", help="TSDF voxel edge (default 0.02 m)"
    )
    exp.add_argument(
        "--mesh-depth-max", type=float, default=5.0, metavar="M", help="depth integrated up to (default 5 m)"
    )
    _add_logging_options(exp)
    exp.set_defaults(func=cmd_export)

    opt = sub.add_parser("optimize", help="optimise a g2o pose graph (2D or 3D), robustly if asked")
    opt.add_argument("input", help="g2o file (VERTEX_SE2/EDGE_SE2 or VERTEX_SE3:QUAT/EDGE_SE3:QUAT)")
    opt.add_argument("--out", required=True, help="g2o file to write: the kept edges at the optimum")
    opt.add_argument(
        "--robust",
        default="none",
        choices=["none", "huber", "cauchy", "gnc", "pcm"],
        help="treatment of loop closures (default: none)",
    )
    opt.add_argument(
        "--init",
        default="auto",
        choices=["auto", "chordal", "odometry"],
        help="initial estimate (default: auto = chordal, falling back to odometry)",
    )
    opt.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    opt.set_defaults(func=cmd_optimize)

    from slam.eval_cli import add_eval_parser
    from slam.loops_cli import add_loops_parser
    from slam.relocalize_cli import add_relocalize_parser

    add_eval_parser(sub)

    add_relocalize_parser(sub)
    add_loops_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from threadpoolctl import threadpool_limits

    args = build_parser().parse_args(argv)
    _configure_logging(args)
    try:
        # The work is many small matrix products (descriptor matching, patch verification):
        # threaded BLAS gains nothing on them and, when the cores are busy, its spinning
        # threads made them up to 100x slower (docs/benchmarks.md, section 9).
        with threadpool_limits(limits=1, user_api="blas"):
            return args.func(args)
    except UsageError as exc:
        print(f"slam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"slam {args.command}: interrupted; stages already written stay in the map file", file=sys.stderr
        )
        return 130


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: the sub-command modules raise
    # slam.cli.UsageError, which must be the class main() catches (exit status 2).
    from slam.cli import main as _main

    sys.exit(_main())
