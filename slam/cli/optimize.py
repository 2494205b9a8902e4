"""``slam optimize IN.g2o --out OUT.g2o``: any 2D or 3D g2o pose graph, robustly if asked.

Only gtsam and numpy are imported (slam.backend.posegraph, .g2o, .pcm and .robust need no more), so
that the process costs little more than a bare gtsam script: benchmarks/speed/bench_cli.py measures
both."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from slam.cli._common import writable_file
from slam.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    opt = sub.add_parser("optimize", help="optimize a g2o pose graph (2D or 3D), robustly if asked")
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


def cmd_optimize(args: argparse.Namespace) -> int:
    import numpy as np

    from slam.backend import posegraph

    try:
        pg = posegraph.load_g2o(args.input)
    except posegraph.PoseGraphError as exc:
        raise UsageError(str(exc)) from exc
    out = writable_file(Path(args.out))
    result = posegraph.optimize(pg, robust=args.robust, init=args.init)
    kept = np.setdiff1d(np.arange(len(pg.edges)), result.outliers) if len(result.outliers) else None
    graph = posegraph.build_graph(pg, kept)  # None: every edge, the gtsam graph as it was read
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
