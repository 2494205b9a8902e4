"""``slam inspect map.db``: a map file's summary, its HTML report, or its stored figures as JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from slam.cli._common import add_logging_options, read_map, writable_file
from slam.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    ins = sub.add_parser("inspect", help="summarize a map file, optionally write plots")
    ins.add_argument("map", help="map file (map.db)")
    ins.add_argument(
        "--report", help="directory for an HTML report (index.html) with PNG figures, the top view among them"
    )
    ins.add_argument(
        "--certify",
        action="store_true",
        help="check that the run's pose graph (odometry and kept closures, as Gaussians) is at its "
        "global optimum: SE-Sync's certificate, as slam optimize --certify",
    )
    ins.add_argument("--json", action="store_true", help="print the stored summary as JSON")
    add_logging_options(ins)
    ins.set_defaults(func=cmd_inspect)


def cmd_inspect(args: argparse.Namespace) -> int:
    data = read_map(args.map)
    from slam.map.report import text_summary

    plot = None
    if args.report:
        report = Path(args.report)
        try:
            report.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{report}: cannot create report directory: {exc.strerror}") from exc
        from slam.map.report_html import write_report

        writable_file(report / "index.html")
        page = write_report(data, report, args.map)
        plot = report / "top_view.png"
    certificate = _certify_map(data, args.map) if args.certify else None
    if args.json:
        from slam.map.report import written_stage

        stage = written_stage(data)
        status = {"complete": stage == "summary", "written": stage, "keyframes": len(data.keyframes),
                  "landmarks": len(data.landmarks)}  # fmt: skip
        from slam.map.store import with_old_summary_keys

        figures = with_old_summary_keys(data.summary)
        extra = {"certificate": certificate} if certificate is not None else {}
        print(
            json.dumps({**status, **figures, "map": args.map, "plot": str(plot) if plot else None, **extra})
        )
    else:
        print(text_summary(data, args.map))
        if plot:
            print(f"  top view        {plot}")
            print(f"  report          {page}")
        if certificate is not None:
            verdict = "global optimum" if certificate["certified"] else "NOT certified"
            c = certificate
            print(f"  certificate     {verdict}  (lambda_min {c['lambda_min']:.3g}, SE-Sync cost "
                  f"{c['sesync_objective']:.6g}, lower bound {c['sesync_lower_bound']:.6g})")  # fmt: skip
    return 0


def _certify_map(data, name: str) -> dict:
    """SE-Sync's certificate (:mod:`slam.backend.certify`) of the map's optimized pose graph: the
    active between factors, Gaussian (a robust kernel's weights are not part of SE-Sync's problem),
    at the stored optimized poses; the graph goes through the g2o export and reader."""
    if data.optimized_poses is None or not any(f.active and f.kind != "prior" for f in data.factors):
        raise UsageError(f"{name}: no optimized pose graph to certify (the run stopped before stage 4)")
    import tempfile

    from slam.backend.certify import certify_values
    from slam.backend.g2o import load_g2o
    from slam.backend.graph import write_g2o

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "graph.g2o"
        write_g2o(data.factors, data.optimized_poses, str(path))
        pg = load_g2o(path, strict=True)  # written from covariances: positive definite
    return certify_values(pg, pg.initial).summary()
