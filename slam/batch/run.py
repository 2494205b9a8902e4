"""``run_batch``: a plan's unfinished jobs on an engine, then the table and the report."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from slam.batch.job import finished, prepare
from slam.batch.plan import Job, Plan
from slam.errors import UsageError


@dataclass
class BatchSummary:
    """What a batch did.

    Attributes
    ----------
    jobs : int
        Jobs in the plan.
    ok, failed : int
        Jobs that finished ``ok`` (this time or before) and that failed (their errors are in the
        table's ``error`` column).
    skipped : int
        Jobs finished before with the same fingerprint, not run again (a resumed batch).
    retried : int
        Jobs that needed more than one attempt this time.
    seconds : float
        Wall time of this batch.
    failures : dict
        Each failed job's error.
    results_csv, results_parquet, report : Path
        The table and the page.
    """

    jobs: int
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    retried: int = 0
    seconds: float = 0.0
    failures: dict[str, str] = field(default_factory=dict)
    results_csv: Path | None = None
    results_parquet: Path | None = None
    report: Path | None = None

    def to_json(self, engine: str, workers: int | None) -> dict:
        return {
            "jobs": self.jobs, "ok": self.ok, "failed": self.failed, "skipped": self.skipped,
            "retried": self.retried, "seconds": self.seconds, "engine": engine, "workers": workers,
            "results_csv": str(self.results_csv), "results_parquet": str(self.results_parquet),
            "report": str(self.report), "failures": self.failures,
        }  # fmt: skip


def pending_jobs(
    plan: Plan, out: str | Path, fingerprints: dict[str, str] | None = None
) -> tuple[dict[str, dict], list[Job]]:
    """(the records of the jobs finished before, by name; the jobs to run), in the plan's order."""
    done: dict[str, dict] = {}
    todo: list[Job] = []
    for job in plan.jobs:
        record = finished(out, job, (fingerprints or {}).get(job.name))
        if record is None:
            todo.append(job)
        else:
            done[job.name] = record
    return done, todo


def run_batch(
    plan: Plan,
    out: str | Path,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> BatchSummary:
    """Run the plan's unfinished jobs and write ``OUT/results.csv``, ``.parquet`` and ``report.html``.

    Parameters
    ----------
    plan : Plan
        From :func:`slam.batch.plan.load_plan`.
    out : str or Path
        The batch's folder; each job writes ``OUT/<job>/``.  Run again with the same folder, only
        the jobs not finished (or whose command or config file changed) run.
    engine : {"local", "ray"}
        :func:`slam.batch.engines.run_local` or :func:`slam.batch.engines.run_ray`.
    workers : int, optional
        Jobs at once (local: default the number of cores; Ray: see ``run_ray``).
    address : str, optional
        The Ray cluster (``--engine ray`` only).
    progress : callable, optional
        Called as ``progress(finished, total, failed)`` after every job.
    """
    out = Path(out).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out}: cannot create output folder: {exc.strerror or exc}") from exc
    with _only_batch_in(out):
        return _run_batch(plan, out, engine, workers, address, progress)


@contextmanager
def _only_batch_in(out: Path):
    """Hold ``OUT/batch.lock``: two batches writing the same folder would redo each other's jobs."""
    import fcntl

    try:
        lock = open(out / "batch.lock", "w")  # held for the whole batch
    except OSError as exc:
        raise UsageError(f"{out}: cannot write in the output folder: {exc.strerror or exc}") from exc
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"{out}: another slam batch is running in this folder") from None
        yield


def _run_batch(
    plan: Plan,
    out: Path,
    engine: str,
    workers: int | None,
    address: str | None,
    progress: Callable[[int, int, int], None] | None,
) -> BatchSummary:
    import os

    from slam.batch import engines
    from slam.batch.report import write_report
    from slam.batch.table import results_table, write_tables

    if plan.path.resolve() != out / "plan.toml":
        try:
            shutil.copyfile(plan.path, out / "plan.toml")  # what the results came from, beside them
        except OSError as exc:
            raise UsageError(f"{out / 'plan.toml'}: cannot write: {exc.strerror or exc}") from exc
    start = time.perf_counter()
    # the fingerprints of what runs now: a file edited while the batch runs does not pass for it
    fingerprints = {job.name: job.fingerprint() for job in plan.jobs}
    done, todo = pending_jobs(plan, out, fingerprints)
    summary = BatchSummary(jobs=len(plan.jobs), skipped=len(done))
    for job in todo:
        prepare(out, job)
    results: dict[str, dict] = {}

    def on_done(job: Job, record: dict) -> None:
        results[job.name] = record
        if progress is not None:
            failed = sum(r["status"] != "ok" for r in results.values())
            progress(len(done) + len(results), len(plan.jobs), failed)

    if progress is not None:
        progress(len(done), len(plan.jobs), 0)
    if todo:
        if engine == "ray":
            engines.run_ray(todo, str(out), on_done, workers, plan.retries, plan.timeout_s, plan.cpus_per_job,
                            address, fingerprints)  # fmt: skip
        elif engine == "local":
            engines.run_local(todo, str(out), on_done, workers or os.cpu_count() or 1, plan.retries,
                              plan.timeout_s, fingerprints)  # fmt: skip
        else:
            raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(engines.ENGINES)}")
    summary.seconds = time.perf_counter() - start
    # the records of the jobs finished before, and this batch's as the engines returned them
    # (also those no folder could hold), in the plan's order
    records = [done.get(job.name) or results[job.name] for job in plan.jobs]
    for record in records:
        if record["status"] == "ok":
            summary.ok += 1
        else:
            summary.failed += 1
            summary.failures[record["job"]] = record["error"]
        if record["job"] in results and (record.get("attempts") or 0) > 1:
            summary.retried += 1
    table = results_table(records)
    summary.results_csv, summary.results_parquet = write_tables(table, out)
    summary.report = write_report(table, out / "report.html", title=f"slam batch: {plan.path.name}")
    return summary
