"""One job's attempt, the same for every engine: its folder, its process, its record.

A job's folder ``OUT/<job>/`` holds:

- ``map.db`` (a run's map file) or nothing else (a loops evaluation);
- ``output.json``: what the command printed with ``--json``;
- ``attempt-K.log``: the command's stderr on attempt K, and ``attempt-K.json``: where it runs
  (host, process ids), written when it starts;
- ``result.json``: the job's record (status, error, attempts, seconds, figures), written last
  and atomically, so a job is finished exactly when this file is there.  A batch run again with
  the same output folder skips the jobs whose record says ``ok`` with an unchanged fingerprint.

The command runs in its own process (:mod:`slam.batch.child`), so a crash, a memory blow-up or
a bad sequence fails that job alone.  Exit status 2 (bad input) and a timeout are failures of
the job; a process killed by a signal or failing with status 1 (an internal error) raises
:class:`JobCrashed`, which the engines retry.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from slam.batch.plan import Job

RECORD = "result.json"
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


def finished(out: str | Path, job: Job) -> dict | None:
    """The job's record when it finished ``ok`` with the same fingerprint, else None."""
    path = job_dir(out, job) / RECORD
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("status") != "ok":
        return None
    return record if record.get("fingerprint") == job.fingerprint() else None


def command(job: Job, folder: Path) -> list[str]:
    """The job's command line: ``slam ARGS`` through :mod:`slam.batch.child`."""
    argv = [sys.executable, "-m", "slam.batch.child", *job.argv]
    if job.kind == "run":
        argv += ["--out", str(folder / "map.db")]
    return [*argv, "--json", "--quiet"]


def _write_atomically(path: Path, data: Any) -> None:
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(data, indent=1))
    os.replace(partial, path)


def _stale(folder: Path) -> None:
    """Remove what an earlier attempt left: a half-written map must not be read as this one's."""
    for name in (RECORD, "output.json", "map.db", "map.db-journal", "map.db-wal", "map.db-shm"):
        (folder / name).unlink(missing_ok=True)


def _error_text(log: Path, limit: int = 2000) -> str:
    try:
        text = log.read_text(errors="replace").strip()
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


def record(job: Job, status: str, error: str, attempts: int, seconds: float, **extra: Any) -> dict:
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
        "fingerprint": job.fingerprint(),
        **extra,
    }


def write_failure(out: str | Path, job: Job, error: str) -> dict:
    """Record a job that failed for good (its retries spent): the table shows its error."""
    folder = job_dir(out, job)
    folder.mkdir(parents=True, exist_ok=True)
    rec = record(job, "failed", error, attempts_made(folder), float("nan"))
    _write_atomically(folder / RECORD, rec)
    return rec


def attempts_made(folder: Path) -> int:
    return len(list(folder.glob("attempt-*.json")))


def attempt(job: Job, out: str, timeout_s: float | None = None) -> dict:
    """Run the job once in its own process and write its record.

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
    folder = job_dir(out, job)
    folder.mkdir(parents=True, exist_ok=True)
    _stale(folder)
    number = attempts_made(folder) + 1
    argv = command(job, folder)
    log = folder / f"attempt-{number}.log"
    env = {**os.environ, "SLAM_BATCH_PARENT": str(os.getpid()), "PYTHONUNBUFFERED": "1"}
    start = time.perf_counter()
    with open(folder / "output.json", "wb") as stdout, open(log, "wb") as stderr:
        proc = subprocess.Popen(argv, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, env=env)
        where = {"host": socket.gethostname(), "pid": proc.pid, "worker_pid": os.getpid(), "argv": argv}
        _write_atomically(folder / f"attempt-{number}.json", where)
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
        rec = record(job, "failed", f"timed out after {timeout_s:g} s", number, seconds)
    elif status == 2:
        rec = record(job, "failed", _error_text(log), number, seconds)
    elif status != 0:
        raise JobCrashed(f"{job.name}: attempt {number}: {_describe(status)}: {_error_text(log, 500)}")
    else:
        try:
            output = json.loads((folder / "output.json").read_text())
        except (OSError, ValueError) as exc:
            raise JobCrashed(f"{job.name}: attempt {number}: its output is not JSON ({exc})") from exc
        extra: dict[str, Any] = {"output": output}
        if job.kind == "run":
            extra["map"] = str(folder / "map.db")
            extra["trajectory"] = trajectory_figures(folder / "map.db")
        rec = record(job, "ok", "", number, seconds, **extra)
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
    except ValueError:
        return {}


def with_retries(job: Job, out: str, retries: int, timeout_s: float | None = None) -> dict:
    """The local engine's attempts: up to ``1 + retries``, while the job crashes."""
    for left in range(retries, -1, -1):
        try:
            return attempt(job, out, timeout_s)
        except JobCrashed as exc:
            if not left:
                return write_failure(out, job, str(exc))
    raise AssertionError("unreachable")


def prepare(out: str | Path, job: Job) -> None:
    """Clear an unfinished job's folder of earlier batches' attempts before its first attempt here."""
    folder = job_dir(out, job)
    if folder.is_dir():
        for old in [*folder.glob("attempt-*.json"), *folder.glob("attempt-*.log")]:
            old.unlink(missing_ok=True)
        _stale(folder)


def stop_running() -> None:
    """Kill the jobs' processes (the batch was interrupted): their folders are redone on resume."""
    _stopping.set()
    with _running_lock:
        for proc in list(_running):
            proc.kill()
