"""Shared helpers of the benchmark scripts: environment header, timing, tables, where things are.

Not a benchmark itself.  The scripts live one level down (``benchmarks/speed/``,
``benchmarks/studies/``); each puts this folder on ``sys.path`` before ``from _common import ...``,
so it imports whatever the working directory and however the script is started
(``python benchmarks/speed/bench_mst.py``, ``python -m benchmarks.speed.bench_mst``, or imported
by a test with its own folder on ``sys.path``).
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path

from slam.runtime import keep_freed_memory

MEMORY_KEPT = keep_freed_memory()
"""Whether glibc keeps freed memory for reuse, as the ``slam`` command has it (slam/runtime.py)."""

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The checkout (``benchmarks/..``)."""
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
"""The shared real data beside the checkout (``../shared/data``), as the tests look for it."""


def environment() -> str:
    """One line per fact: python, library versions, CPU count, OpenBLAS variables."""
    versions = []
    for dist in ("numpy", "scipy", "opencv-python-headless", "gtsam"):
        try:
            versions.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            pass
    blas = {k: os.environ[k] for k in sorted(os.environ) if k.startswith(("OPENBLAS", "OMP_", "MKL_"))}
    lines = [
        f"python {platform.python_version()} on {platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}",
        ", ".join(versions),
        "BLAS/threading environment: " + (", ".join(f"{k}={v}" for k, v in blas.items()) or "none set"),
        "freed memory kept for reuse (slam.runtime): " + ("yes" if MEMORY_KEPT else "no"),
        "code: " + _git_state(),
    ]
    return "\n".join(lines)


def _git_state() -> str:
    """Commit of the work tree and the package files changed since it (timings depend on them)."""
    root = str(REPO_ROOT)
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "geometry", "landmarks", "slam"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split("\n")
    except (OSError, subprocess.CalledProcessError):
        return "not a git work tree"
    changed = [line[3:] for line in dirty if line.strip()]
    return f"commit {head}" + (f", uncommitted changes in {', '.join(changed)}" if changed else ", clean")


def measure(fn: Callable[[], object], repeats: int, min_seconds: float = 0.0) -> list[float]:
    """Wall-clock seconds of ``repeats`` calls of ``fn`` (at least one; more until ``min_seconds``)."""
    times: list[float] = []
    total = 0.0
    while len(times) < max(1, repeats) or total < min_seconds:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        times.append(dt)
        total += dt
    return times


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A Markdown table (pipe-separated), numbers right-aligned, text left-aligned."""
    cells = [[str(h) for h in header]] + [[_fmt(v) for v in row] for row in rows]
    numeric = [[False] * len(header)] + [[isinstance(v, int | float) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]

    def line(r: list[str], num: list[bool]) -> str:
        return (
            "| "
            + " | ".join(c.rjust(w) if n else c.ljust(w) for c, w, n in zip(r, widths, num, strict=True))
            + " |"
        )

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join(
        [line(cells[0], numeric[0]), sep, *(line(r, n) for r, n in zip(cells[1:], numeric[1:], strict=True))]
    )


def _fmt(v: object) -> str:
    if isinstance(v, float):
        if v != v:  # nan
            return "-"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        if abs(v) >= 0.01 or v == 0:
            return f"{v:.2f}"
        return f"{v:.2e}"
    return "-" if v is None else str(v)


def paired_difference(c: dict, key: str) -> str:
    """``+0.12 [-0.03, +0.25]``: a :func:`slam.evaluation.loops.paired_bootstrap` difference and its
    interval."""
    lo, hi = c[f"{key}_difference_ci"]
    return f"{c[f'{key}_difference']:+.2f} [{lo:+.2f}, {hi:+.2f}]"
