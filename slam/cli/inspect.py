"""``slam inspect map.db``: a map file's summary, its HTML report, or its stored figures as JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from slam.cli._common import read_map, writable_file
from slam.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    ins = sub.add_parser("inspect", help="summarize a map file, optionally write plots")
    ins.add_argument("map", help="map file (map.db)")
    ins.add_argument(
        "--report", help="directory for an HTML report (index.html) with PNG figures, the top view among them"
    )
    ins.add_argument("--json", action="store_true", help="print the stored summary as JSON")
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
    if args.json:
        from slam.map.report import written_stage

        stage = written_stage(data)
        status = {"complete": stage == "summary", "written": stage, "keyframes": len(data.keyframes),
                  "landmarks": len(data.landmarks)}  # fmt: skip
        from slam.map.store import with_old_summary_keys

        figures = with_old_summary_keys(data.summary)
        print(json.dumps({**status, **figures, "map": args.map, "plot": str(plot) if plot else None}))
    else:
        print(text_summary(data, args.map))
        if plot:
            print(f"  top view        {plot}")
            print(f"  report          {page}")
    return 0
