"""``slam check map.db``: every problem of a map file at once, each with its table, row and column.

The other commands stop at a map's first problem (:func:`slam.map.store.load_map`); this one reads
the whole file through the same checks (:mod:`slam.map.validate`) and lists them all, so that a
damaged or hand-edited file can be judged, or mended, in one go.  Exit status 0 when the file has
no problem, 2 when it has one or more (or cannot be opened as a map at all).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from slam.cli._common import add_logging_options
from slam.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    chk = sub.add_parser("check", help="check a map file: every damaged row and broken reference")
    chk.add_argument("map", help="map file (map.db)")
    chk.add_argument("--json", action="store_true", help="print one JSON object: ok, problems, counts")
    add_logging_options(chk)
    chk.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    if not Path(args.map).is_file():
        raise UsageError(f"{args.map}: no such map file")
    from slam.map.store import check_map

    try:
        problems, data = check_map(args.map, with_data=True)
    except ValueError as exc:  # MapFileError: not a map at all (not SQLite, unknown schema, ...)
        raise UsageError(str(exc)) from exc
    counts = {
        "keyframes": len(data.keyframes),
        "landmarks": len(data.landmarks),
        "factors": len(data.factors),
        "loop_hypotheses": len(data.hypotheses),
    }
    if args.json:
        print(json.dumps({"map": args.map, "ok": not problems, "problems": [p.to_dict() for p in problems],
                          "readable": counts}))  # fmt: skip
    else:
        for p in problems:
            print(p.describe(args.map))
        what = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in counts.items())
        verdict = "ok" if not problems else f"{len(problems)} problem{'s' * (len(problems) != 1)}"
        print(f"{args.map}: {verdict} ({what} readable)")
    return 0 if not problems else 2
