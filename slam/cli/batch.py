"""``slam batch PLAN.toml --out DIR``: many runs and evaluations, one table (see :mod:`slam.batch`).

Exit status: 0 every job ok, 3 the batch finished but some jobs failed (each one's error is in
``DIR/results.csv``), 2 a bad plan or output folder (nothing ran), 130 interrupted (finished
jobs are kept: the same command resumes).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path

from slam.cli._common import add_logging_options
from slam.errors import UsageError

SOME_JOBS_FAILED = 3


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch",
        help="run a plan of sequences x configurations (and loops evaluations) into one results table",
        description="Run every job of a plan (TOML: [sequences], [configs], [jobs], [loops.NAME]) in its "
        "own process, on this machine or a Ray cluster; collect DIR/results.csv, DIR/results.parquet and "
        "DIR/report.html. Run again with the same --out to finish only the jobs not yet done.",
    )
    p.add_argument("plan", help="the plan file (TOML; the format is in docs/formats.md)")
    p.add_argument("--out", required=True, help="output folder: DIR/<job>/ per job, the table, the report")
    p.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local: a pool of processes on this machine (default); ray: Ray tasks "
                   "(pip install -e '.[ray]')")  # fmt: skip
    p.add_argument("--address", help="--engine ray: a running cluster's address (HOST:PORT of `ray start "
                   "--head`, or auto); default: a new Ray instance on this machine")  # fmt: skip
    p.add_argument("--workers", type=int, help="jobs at once (default: the number of cores); --engine ray: "
                   "the CPUs of the new local Ray instance, or with --address at most this many jobs in "
                   "flight (default: as many as the cluster's CPUs allow)")  # fmt: skip
    p.add_argument("--dry-run", action="store_true", help="list the jobs, their commands and which are done")
    p.add_argument("--json", action="store_true", help="print one JSON object with the batch's figures")
    p.add_argument("--progress", action="store_true", default=sys.stderr.isatty(), help="show progress")
    add_logging_options(p)
    p.set_defaults(func=cmd_batch)


def _progress_bar(enabled: bool):
    if not enabled:
        return None

    def show(done: int, total: int, failed: int) -> None:
        width = 30
        filled = width * done // max(total, 1)
        note = f", {failed} failed" if failed else ""
        sys.stderr.write(f"\rjobs [{'#' * filled}{'.' * (width - filled)}] {done}/{total}{note}")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def cmd_batch(args: argparse.Namespace) -> int:
    if not sys.platform.startswith("linux"):
        # a job's process must die with the batch (Linux's PR_SET_PDEATHSIG) and the folder is
        # locked with flock: elsewhere a resumed batch could race a job left running
        raise UsageError(f"slam batch runs on Linux only (this is {sys.platform})")
    from slam.batch import load_plan, run_batch
    from slam.batch.job import command, job_dir
    from slam.batch.run import pending_jobs

    plan = load_plan(args.plan)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: is a file, expected an output folder")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.address and args.engine != "ray":
        raise UsageError("--address is for --engine ray")
    if args.engine == "ray":
        from importlib.util import find_spec

        # found, not imported: the engine sets Ray's environment before the import
        if find_spec("ray") is None:
            raise UsageError("--engine ray needs Ray: pip install -e '.[ray]' (or pip install ray)")
    if args.dry_run:
        finished = pending_jobs(plan, out)[0] if out.is_dir() else {}
        for job in plan.jobs:
            state = "done" if job.name in finished else "to run"
            print(f"{job.name:<40} {state:<7} slam {shlex.join(command(job, job_dir(out, job))[3:])}")
        return 0
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out}: cannot create output folder: {exc.strerror}") from exc
    # stdout is for the summary alone: what an engine prints meanwhile (Ray's notes of a lost
    # worker) goes to stderr
    sys.stdout.flush()
    saved_stdout = os.dup(1)
    os.dup2(2, 1)
    try:
        summary = run_batch(plan, out, args.engine, args.workers, args.address, _progress_bar(args.progress))
    except KeyboardInterrupt:
        print(f"slam batch: interrupted; finished jobs stay in {out}: the same command runs the rest",
              file=sys.stderr)  # fmt: skip
        return 130
    finally:
        sys.stdout.flush()
        os.dup2(saved_stdout, 1)
        os.close(saved_stdout)
    if args.json:
        print(json.dumps(summary.to_json(args.engine, args.workers)))
    else:
        skipped = f", {summary.skipped} finished before" if summary.skipped else ""
        retried = f", {summary.retried} retried" if summary.retried else ""
        print(f"slam batch: {summary.jobs} jobs: {summary.ok} ok, {summary.failed} failed{retried}{skipped}; "
              f"{summary.seconds:.1f} s ({args.engine})")  # fmt: skip
        print(f"  results   {summary.results_csv}  ({summary.results_parquet.name})")
        print(f"  report    {summary.report}")
        for name, error in summary.failures.items():
            print(f"  failed    {name}: {(error.strip().splitlines() or [''])[-1]}")
    return SOME_JOBS_FAILED if summary.failed else 0
