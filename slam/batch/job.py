"""One job's attempt, the same for every engine: its folder, its process, its record.

A job's folder ``OUT/<job>/`` holds:

- ``attempt-K/``: attempt K's own files: ``map.db`` (a run's map file), ``output.json`` (what
  the command printed with ``--json``), ``log.txt`` (its stderr) and ``where.json`` (host,
  process ids and command, written when it starts).  An attempt reserves its folder by creating
  it, so two attempts never write the same files;
- ``map.db`` and ``output.json``: the successful attempt's, moved here when it ends;
- ``result.json``: the job's record (status, error, attempts, seconds, figures), written last
  and atomically, so a job is finished exactly when this file says ``ok``.  A batch run again
  with the same output folder skips the jobs whose record says ``ok`` with an unchanged
  fingerprint; a job run again keeps its earlier map until a new attempt succeeds.

The command runs in its own process (:mod:`slam.batch.child`), so a crash, a memory blow-up or
a bad sequence fails that job alone.  Exit status 2 (bad input) and a timeout are failures of
the job; a process killed by a signal or failing with status 1 (an internal error) raises
:class:`JobCrashed`, which the engines retry.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from slam.batch.plan import Job

RECORD = "result.json"
log = logging.getLogger(__name__)
# the processes running now, stopped when the batch is interrupted
_running: set[subprocess.Popen] = set()
_running_lock = threading.Lock()
_stopping = threading.Event()


class JobCrashed(RuntimeError):
    """The job's process died (a signal) or failed with an internal error: worth another attempt."""


class BatchStopped(RuntimeError):
    """The batch is being interrupted: no new attempt starts."""


def job_dir(out: str | Path, job: Job) -> Path:
    return Path(out) / job.name


def finished(out: str | Path, job: Job, fingerprint: str | None = None) -> dict | None:
    """The job's record when it finished ``ok`` with the same fingerprint, else None."""
    path = job_dir(out, job) / RECORD
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("status") != "ok":
        return None
    return record if record.get("fingerprint") == (fingerprint or job.fingerprint()) else None


def command(job: Job, folder: Path) -> list[str]:
    """The job's command line, writing into ``folder``: ``slam ARGS`` through :mod:`slam.batch.child`."""
    argv = [sys.executable, "-m", "slam.batch.child", *job.argv]
    if job.kind == "run":
        argv += ["--out", str(folder / "map.db")]
    return [*argv, "--json", "--quiet"]


def _write_atomically(path: Path, data: Any) -> None:
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(data, indent=1))
    os.replace(partial, path)


def _error_text(log_file: Path, limit: int = 2000) -> str:
    try:
        text = log_file.read_text(errors="replace").strip()
    except OSError:
        return ""
    return text[-limit:]


def _describe(status: int) -> str:
    if status < 0:
        import signal

        try:
            return f"killed by {signal.Signals(-status).name}"
        except ValueError:
            return f"killed by signal {-status}"
    return f"exit status {status}"


def record(
    job: Job, status: str, error: str, attempts: int, seconds: float | None, fingerprint: str, **extra: Any
) -> dict:
    """A job's record as ``result.json`` holds it."""
    return {
        "job": job.name,
        "kind": job.kind,
        "sequence": job.sequence,
        "config": job.config,
        "status": status,
        "error": error,
        "attempts": attempts,
        "seconds": seconds,
        "fingerprint": fingerprint,
        **extra,
    }


def write_failure(
    out: str | Path, job: Job, error: str, fingerprint: str, seconds: float | None = None
) -> dict:
    """Record a job that failed for good (its retries spent): the table shows its error.

    The record is returned even when the job's folder cannot be written (the batch keeps it).
    """
    folder = job_dir(out, job)
    rec = record(job, "failed", error, attempts_made(folder), seconds, fingerprint)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _write_atomically(folder / RECORD, rec)
    except OSError as exc:
        log.warning("%s: cannot write the failure record: %s", folder, exc)
    return rec


def _attempt_numbers(folder: Path) -> list[int]:
    numbers = []
    for path in folder.glob("attempt-*"):
        suffix = path.name.removeprefix("attempt-")
        if suffix.isdigit() and path.is_dir():
            numbers.append(int(suffix))
    return sorted(numbers)


def attempts_made(folder: Path) -> int:
    return len(_attempt_numbers(folder)) if folder.is_dir() else 0


def _reserve_attempt(folder: Path) -> tuple[int, Path]:
    """The next attempt's number and folder, created here: another attempt cannot take it."""
    number = (_attempt_numbers(folder) or [0])[-1] + 1
    while True:
        path = folder / f"attempt-{number}"
        try:
            path.mkdir()
            return number, path
        except FileExistsError:
            number += 1


def _publish(attempt_dir: Path, folder: Path) -> None:
    """Move the successful attempt's map and output into the job's folder."""
    for name in ("map.db", "map.db-wal", "map.db-shm", "output.json"):
        if (attempt_dir / name).exists():
            os.replace(attempt_dir / name, folder / name)
        elif name != "output.json":
            (folder / name).unlink(missing_ok=True)


def attempt(job: Job, out: str, timeout_s: float | None = None, fingerprint: str | None = None) -> dict:
    """Run the job once in its own process and write its record.

    Parameters
    ----------
    fingerprint : str, optional
        The job's fingerprint as the batch computed it when it started (the record is then
        matched on resume against what was run, not against files changed since).

    Returns
    -------
    dict
        The record: ``status`` ``ok`` with the command's figures (``output``), or ``failed``
        with the command's error (bad input, status 2) or a timeout.

    Raises
    ------
    JobCrashed
        The process was killed by a signal or failed with an internal error (status 1).
    """
    if _stopping.is_set():
        raise BatchStopped(job.name)
    fingerprint = fingerprint or job.fingerprint()
    folder = job_dir(out, job)
    folder.mkdir(parents=True, exist_ok=True)
    number, here = _reserve_attempt(folder)
    argv = command(job, here)
    log_file = here / "log.txt"
    env = {**os.environ, "SLAM_BATCH_PARENT": str(os.getpid()), "PYTHONUNBUFFERED": "1"}
    start = time.perf_counter()
    with open(here / "output.json", "wb") as stdout, open(log_file, "wb") as stderr:
        proc = subprocess.Popen(argv, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, env=env)
        where = {"host": socket.gethostname(), "pid": proc.pid, "worker_pid": os.getpid(), "argv": argv}
        _write_atomically(here / "where.json", where)
        with _running_lock:
            _running.add(proc)
        try:
            status = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            status = None
        finally:
            with _running_lock:
                _running.discard(proc)
    seconds = time.perf_counter() - start
    if status is None:
        rec = record(job, "failed", f"timed out after {timeout_s:g} s", number, seconds, fingerprint)
    elif status == 2:
        rec = record(job, "failed", _error_text(log_file), number, seconds, fingerprint)
    elif status != 0:
        raise JobCrashed(f"{job.name}: attempt {number}: {_describe(status)}: {_error_text(log_file, 500)}")
    else:
        try:
            output = json.loads((here / "output.json").read_text())
        except (OSError, ValueError) as exc:
            raise JobCrashed(f"{job.name}: attempt {number}: its output is not JSON ({exc})") from exc
        extra: dict[str, Any] = {"output": output}
        if job.kind == "run":
            extra["map"] = str(folder / "map.db")
            extra["trajectory"] = trajectory_figures(here / "map.db")
        rec = record(job, "ok", "", number, seconds, fingerprint, **extra)
    latest = _attempt_numbers(folder)
    if not latest or latest[-1] != number:
        return rec  # a later attempt of this job has started (this one was given up): it publishes
    if rec["status"] == "ok":
        _publish(here, folder)
    _write_atomically(folder / RECORD, rec)
    return rec


def trajectory_figures(path: Path) -> dict:
    """RPE (and evo's full ATE statistics) of a map's optimized keyframes against the ground truth
    stored with them, through evo (:func:`slam.evaluation.trajectory.trajectory_errors`); ``{}``
    when the map has no ground truth or no optimized trajectory."""
    from slam.evaluation.trajectory import evo_trajectory, trajectory_errors
    from slam.map.store import MapFileError, load_map

    try:
        data = load_map(path)
    except MapFileError:  # the run's own figures stand; `slam check` tells what is wrong
        return {}
    keyframes = data.keyframes
    if data.optimized_poses is None or len(keyframes) < 2 or any(k.gt_pose is None for k in keyframes):
        return {}
    stamps = [k.timestamp for k in keyframes]
    ref = evo_trajectory([k.gt_pose for k in keyframes], stamps)
    est = evo_trajectory(list(data.optimized_poses), stamps)
    try:
        return trajectory_errors(ref, est).to_json()
    except Exception as exc:  # evo's own errors too: the run's figures stand without RPE
        log.warning("%s: no RPE: %s: %s", path, type(exc).__name__, exc)
        return {}


def with_retries(
    job: Job, out: str, retries: int, timeout_s: float | None = None, fingerprint: str | None = None
) -> dict:
    """The local engine's attempts: up to ``1 + retries``, while the job crashes."""
    fingerprint = fingerprint or job.fingerprint()
    start = time.perf_counter()
    for left in range(retries, -1, -1):
        try:
            return attempt(job, out, timeout_s, fingerprint)
        except JobCrashed as exc:
            if not left:
                return write_failure(out, job, str(exc), fingerprint, time.perf_counter() - start)
    raise AssertionError("unreachable")


def prepare(out: str | Path, job: Job) -> None:
    """Before a job's first attempt in this batch: remove the attempts of earlier batches (their
    logs; the job's finished map and record stay until a new attempt succeeds)."""
    folder = job_dir(out, job)
    if folder.is_dir():
        for number in _attempt_numbers(folder):
            shutil.rmtree(folder / f"attempt-{number}", ignore_errors=True)


def stop_running() -> None:
    """Kill the jobs' processes (the batch was interrupted): their jobs are redone on resume."""
    _stopping.set()
    with _running_lock:
        for proc in list(_running):
            proc.kill()


def start_running() -> None:
    """Allow attempts again (a batch starts)."""
    _stopping.clear()
