"""Where a batch's jobs run: a pool on this machine, or Ray's tasks on a cluster.

Both engines run the same :func:`slam.batch.job.attempt` for each job, each attempt in its own
process, and call ``on_done(job, record)`` as jobs finish.  Neither schedules anything itself:
the local pool is :class:`concurrent.futures.ThreadPoolExecutor` (each thread waits for its
job's process), and on Ray the jobs are remote tasks, placed, retried and restarted by Ray.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence

from slam.batch.job import JobCrashed, attempt, start_running, stop_running, with_retries, write_failure
from slam.batch.plan import Job
from slam.errors import UsageError

ENGINES = ("local", "ray")
OnDone = Callable[[Job, dict], None]
LOOPBACK = ("127.", "localhost", "[::1]", "::1")


def run_local(
    jobs: Sequence[Job],
    out: str,
    on_done: OnDone,
    workers: int,
    retries: int = 2,
    timeout_s: float | None = None,
    fingerprints: dict[str, str] | None = None,
) -> None:
    """Run ``jobs`` on this machine, ``workers`` at a time; a crashed job is tried ``retries`` more times.

    ``fingerprints`` (by job name) are the jobs' fingerprints as the batch computed them at its start.
    """
    from concurrent.futures import ThreadPoolExecutor, as_completed

    start_running()
    fingerprints = fingerprints or {job.name: job.fingerprint() for job in jobs}
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="slam-batch")
    try:
        futures = {
            pool.submit(with_retries, job, out, retries, timeout_s, fingerprints[job.name]): job
            for job in jobs
        }
        for future in as_completed(futures):
            job = futures[future]
            try:
                record = future.result()
            except (OSError, ValueError) as exc:  # the job's folder could not be written or read
                record = write_failure(out, job, f"{type(exc).__name__}: {exc}", fingerprints[job.name])
            on_done(job, record)
    except BaseException:
        stop_running()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown()


def _ray_error(exc: Exception, retries: int) -> str:
    """A failed task's error, as the table shows it."""
    import ray.exceptions

    cause = getattr(exc, "cause", None)
    if isinstance(cause, JobCrashed):
        return str(cause)
    if isinstance(exc, ray.exceptions.WorkerCrashedError | ray.exceptions.NodeDiedError):
        return f"the Ray worker running the job died ({1 + retries} attempts): {type(exc).__name__}"
    first = (str(exc).strip().splitlines() or [""])[0]
    return f"{type(exc).__name__}: {first}"


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A ``HOST:PORT`` address answers on TCP, or a usage error: Ray itself would retry for minutes."""
    import socket

    if address == "auto" or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise UsageError(f"--address {address}: expected HOST:PORT (e.g. 127.0.0.1:6379), auto, or ray://...")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise UsageError(f"--address {address}: no Ray head answers there ({exc.strerror or exc}); start "
                         "one with `ray start --head --port=PORT`") from None  # fmt: skip


def run_ray(
    jobs: Sequence[Job],
    out: str,
    on_done: OnDone,
    workers: int | None = None,
    retries: int = 2,
    timeout_s: float | None = None,
    cpus_per_job: float = 1.0,
    address: str | None = None,
    fingerprints: dict[str, str] | None = None,
) -> None:
    """Run ``jobs`` as Ray tasks.

    Parameters
    ----------
    address : str, optional
        A running cluster's address (``HOST:PORT`` of ``ray start --head``, ``auto``, or
        ``ray://...``).  Without it, a new Ray instance is started on this machine with
        ``workers`` CPUs, reachable from this machine only.
    workers : int, optional
        On a cluster: at most this many jobs in flight (default: as many as its CPUs allow).
    retries : int
        Ray's ``max_retries``: a task whose job crashed (:class:`~slam.batch.job.JobCrashed`) or
        whose worker process died is run again this many times.
    cpus_per_job : float
        The CPUs each task reserves; Ray runs as many at once as the cluster's CPUs allow.

    ``out`` must be a folder every node sees at the same path (a shared file system): each task
    writes its job's folder there.
    """
    fingerprints = fingerprints or {job.name: job.fingerprint() for job in jobs}
    if address is None or address.startswith(LOOPBACK):
        # A private instance, or a head on this machine's loopback address: Ray's addresses stay
        # on the loopback interface (else Ray swaps 127.0.0.1 for the host's network address)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is not None:
        _check_reachable(address)
    import ray

    try:
        if address is None:
            ray.init(address="local", num_cpus=workers or os.cpu_count(), include_dashboard=False,
                     log_to_driver=False, logging_level=logging.WARNING)  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise UsageError(f"--address {address}: cannot connect to a Ray cluster: {exc}") from exc
    pending: dict = {}
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        if cpus < cpus_per_job:
            raise UsageError(f"[batch] cpus_per_job = {cpus_per_job:g}, but the Ray cluster has {cpus:g} "
                             "CPUs: no job could ever start")  # fmt: skip
        task = ray.remote(num_cpus=cpus_per_job, max_retries=retries, retry_exceptions=[JobCrashed])(attempt)
        queue = list(jobs)
        limit = workers if (workers and address is not None) else len(queue)
        while queue or pending:
            while queue and len(pending) < limit:
                job = queue.pop(0)
                pending[task.remote(job, out, timeout_s, fingerprints[job.name])] = job
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except Exception as exc:  # the task's retries are spent: the job fails alone
                    record = write_failure(out, job, _ray_error(exc, retries), fingerprints[job.name])
                on_done(job, record)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        ray.shutdown()
