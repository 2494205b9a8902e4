"""``slam demo`` and ``slam run``: offline SLAM on a sequence, the map file, its summary."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from slam.cli._common import add_run_options, load_config, progress_printer, writable_file
from slam.errors import UsageError

if TYPE_CHECKING:
    from slam.config import RunConfig

DEFAULT_DEMO = "synthetic:hallway"


def add_parsers(sub: argparse._SubParsersAction) -> None:
    demo = sub.add_parser("demo", help="run the main job on the embedded rendered hallway")
    demo.add_argument("--out", default="slam-demo", help="output directory (default: ./slam-demo)")
    demo.add_argument("--sequence", default=DEFAULT_DEMO, help=argparse.SUPPRESS)
    demo.add_argument(
        "--no-report", action="store_true",
        help="skip DIR/report/index.html (the report of `slam inspect --report`: about 10 s more)",
    )  # fmt: skip
    add_run_options(demo)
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
        help="where odometry comes from: sequence (the sequence's own), a TUM trajectory FILE, gt, "
        "gt-noisy:SEED (ground truth with a seeded drift, slam.io.odometry.DriftModel), rgbd (feature-based "
        "RGB-D odometry, needs depth), rgbd-dense (Open3D's dense RGB-D odometry, 20-35x slower) or stereo "
        "(feature-based stereo odometry, needs a second camera: EuRoC cam1, KITTI image_1); default: the "
        "sequence's own, else rgbd with depth, else stereo with a second camera",
    )
    run.add_argument("--out", required=True, help="map file to write (SQLite)")
    run.add_argument("--plot", help="also write a top-view PNG here")
    run.add_argument(
        "--map",
        help="an earlier run's map file: relocalize this run in it and optimize both in one frame "
        "(multi-session; --out gets both sessions)",
    )
    run.add_argument(
        "--floorplan", help="wall model JSON (walls and doors, see geometry.walls.WallModel) for --wall-lines"
    )
    add_run_options(run)
    run.set_defaults(func=cmd_run)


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
    from slam.map.report import plot_top_view, text_summary
    from slam.map.store import load_map
    from slam.pipeline import run_sequence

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
            summary = run_sequence(sequence, out, config, progress_printer(progress)).summary
        except SequenceError as exc:  # found while reading frames; the stages written stay in the map
            raise UsageError(f"{exc} ({out} keeps the stages committed before)") from exc
    data = load_map(out)
    if plot is not None:
        plot_top_view(data, plot)
    page = None
    if report is not None:
        from slam.map.report_html import write_report

        page = write_report(data, report, out)
    if as_json:
        extra = {"report": str(page)} if page else {}
        from slam.map.store import with_old_summary_keys

        figures = with_old_summary_keys(summary)
        print(json.dumps({**figures, "map": str(out), "plot": str(plot) if plot else None, **extra}))
    else:
        print(text_summary(data, out))
        if plot is not None:
            print(f"  top view        {plot}")
        if page is not None:
            print(f"  report          {page}")
    return 0


def _run_joined(sequence, old_map: Path, out: Path, config: RunConfig, progress: bool) -> dict:
    from slam.map.store import MapFileError
    from slam.relocalization.multisession import run_joined

    if old_map.resolve() == out.resolve():
        raise UsageError(f"{out}: --out must differ from --map (the old map is read, never rewritten)")
    if config.walls.enabled:
        raise UsageError("--wall-lines is not supported with --map yet (batch joint graph without walls)")
    try:
        summary = run_joined(sequence, old_map, out, config, progress=progress_printer(progress))
    except (MapFileError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    if not summary["joined"]:
        print(f"slam run: warning: not joined: {summary['relocalizations']} keyframe(s) relocalized in "
              f"{old_map}, {summary['relocalizations_consistent']} consistent (2 needed); {out} holds "
              "the new run as a separate session", file=sys.stderr)  # fmt: skip
    return summary


def cmd_demo(args: argparse.Namespace) -> int:
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out_dir}: cannot create output directory: {exc.strerror}") from exc
    out = writable_file(out_dir / "map.db")
    report = None
    if not args.no_report:
        report = out_dir / "report"
        try:
            report.mkdir(exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{report}: cannot create report directory: {exc.strerror}") from exc
        writable_file(report / "index.html")
    return _run(
        args.sequence, None, out, load_config(args.config, args), out_dir / "top_view.png", args.json,
        args.progress, report=report,
    )  # fmt: skip


def cmd_run(args: argparse.Namespace) -> int:
    out = writable_file(Path(args.out))
    plot = writable_file(Path(args.plot)) if args.plot else None
    config = load_config(args.config, args)
    old_map = Path(args.map) if args.map else None
    if old_map is not None and not old_map.is_file():
        raise UsageError(f"{old_map}: no such map file")
    return _run(
        args.sequence, args.format, out, config, plot, args.json, args.progress, args.floorplan, old_map,
        args.odometry,
    )  # fmt: skip
