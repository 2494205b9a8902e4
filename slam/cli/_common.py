"""What the commands share: progress lines, checked output paths, the run config with the
command line's switches, logging, and the options of the commands that run the pipeline."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from slam.errors import UsageError

if TYPE_CHECKING:
    from slam.config import RunConfig
    from slam.types import MapData


def progress_printer(enabled: bool, label: str = "frames", every: int = 25):
    if not enabled:
        return None

    def show(n: int, total: int) -> None:
        if n == total or n % every == 0:
            sys.stderr.write(f"\r{label} {n}/{total}")
            if n == total:
                sys.stderr.write("\n")
            sys.stderr.flush()

    return show


def read_map(path: str) -> MapData:
    """The map file ``path`` (:func:`slam.map.store.load_map`), its problems as usage errors.

    A missing file is reported before the map reader and the modules behind it are imported
    (about a second), so call this before the command's own heavy imports.
    """
    if not Path(path).is_file():
        raise UsageError(f"{path}: no such map file")
    from slam.map.store import MapFileError, load_map

    try:
        return load_map(path)
    except MapFileError as exc:
        raise UsageError(str(exc)) from exc


def writable_file(path: Path) -> Path:
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory, expected a file path")
    if not parent.is_dir():
        raise UsageError(f"{path}: cannot write: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UsageError(f"{path}: cannot write: permission denied")
    return path


def load_config(path: str | None, args: argparse.Namespace | None = None) -> RunConfig:
    """The config file's settings (or the defaults), then the switches given on the command line."""
    from slam.config import RunConfig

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


def add_logging_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quiet", action="store_true", help="no progress and no warnings (skipped frames), errors only"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logs on stderr")


def configure_logging(args: argparse.Namespace) -> None:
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
        level = logging.INFO  # the stages of a run (optimizing, ...) on a terminal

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


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by the commands that run the pipeline."""
    parser.add_argument("--config", help="TOML file overriding stage defaults")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the run's figures")
    parser.add_argument("--progress", action="store_true", default=sys.stderr.isatty(), help="show progress")
    add_logging_options(parser)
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
        "--init", choices=["auto", "chordal", "odometry"], help="initial estimate of the batch optimizer"
    )
