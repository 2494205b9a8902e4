"""Where the time of a whole offline run goes, against the cost of producing its frames.

Baseline: iterating the sequence alone (for ``synthetic:hallway``: building the textures once and
rendering every frame), measured in the same run.  Then ``slam.pipeline.run_sequence`` on a fresh
copy of the same sequence with the stage functions wrapped by timers (monkeypatched at runtime,
here only, and restored afterwards), where the pipeline modules look them up:

- scene textures   ``slam.sim.hallway.build_hallway_scene``
- rendering        ``slam.sim.hallway.render`` (``geometry.raycast.render``)
- detection        ``slam.frontend.tracker.detect_regions``, and inside it ``landmarks.mst_laf``'s
                   ``interest_points`` and ``mst_clusters``
- patches          ``slam.frontend.tracker.extract_patches``
- description      ``slam.frontend.tracker.describe_patches`` (one call per keyframe, all its
                   patches at once)
- loop detection   ``slam.loops.closing.detect_loop`` (the loop-closing stage, ``LoopCloser``)
- verification     ``slam.loops.detection.verify_match`` (loop places) and
                   ``slam.frontend.tracker.verify_match`` (landmark tracking and the look-alike test)
- optimization     ``slam.pipeline.optimize`` (``slam.backend.graph.optimize``)

Verification inside loop detection, and interest points and clustering inside detection, are
nested: the "own s" column gives each stage's own (exclusive) time, so that the rows add up to
the run; "incl. s" includes the stages called from it.
"other" is the rest of the run (tracking by optical flow, triangulation, the database,
map writing, evaluation).

    python benchmarks/speed/bench_pipeline.py [--sequence synthetic:hallway] [--repeats 1] [--plain]
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

from _common import environment, median, table

from slam.config import RunConfig
from slam.io import open_sequence
from slam.pipeline import run_sequence
from slam.runtime import one_blas_thread

STAGES = [
    ("slam.sim.hallway", "build_hallway_scene", "scene textures"),
    ("slam.sim.hallway", "render", "rendering"),
    ("slam.frontend.tracker", "detect_regions", "region detection (own time)"),
    ("landmarks.mst_laf", "interest_points", "detection: interest points"),
    ("landmarks.mst_laf", "mst_clusters", "detection: MST clustering"),
    ("slam.frontend.tracker", "extract_patches", "patch extraction"),
    ("slam.frontend.tracker", "describe_patches", "description"),
    ("slam.loops.closing", "detect_loop", "loop detection (own time)"),
    ("slam.loops.detection", "verify_match", "verification: loop places"),
    ("slam.frontend.tracker", "verify_match", "verification: tracking, look-alikes"),
    ("slam.frontend.following", "verify_match", "verification: tracking, look-alikes"),
    ("slam.pipeline", "optimize", "optimization"),
]

QUALITY = [
    "frames",
    "keyframes",
    "landmarks",
    "loop_hypotheses",
    "loop_closures_accepted",
    "loop_closures_true",
    "loop_precision",
    "revisited_stretches_closed",
    "revisited_stretches",
    "ate_odometry_m",
    "ate_optimized_m",
]


class StageTimer:
    """Wraps functions with timers; nested calls are subtracted from their caller's own time.

    Per thread (the pipeline reads frames and runs the odometry in a background thread,
    ``slam.io.prefetch``, and verifies on a helper thread too, ``landmarks.threads``):
    ``per_thread[label][name]`` is a stage's own time in each thread and ``calls_per_thread`` its
    calls there.
    """

    def __init__(self) -> None:
        self.inclusive: dict[str, float] = defaultdict(float)
        self.exclusive: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.per_thread: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        self.calls_per_thread: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self._local = threading.local()  # .stack: time spent in wrapped callees, per open call
        self._saved: list[tuple[object, str, Callable]] = []

    def wrap(self, label: str, fn: Callable) -> Callable:
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            stack = self._local.__dict__.setdefault("stack", [])
            stack.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                inner = stack.pop()
                self.inclusive[label] += dt
                self.exclusive[label] += dt - inner
                self.calls[label] += 1
                name = threading.current_thread().name
                self.per_thread[label][name] += dt - inner
                self.calls_per_thread[label][name] += 1
                if stack:
                    stack[-1] += dt

        return timed

    def install(self, stages: list[tuple[str, str, str]]) -> list[str]:
        """Patch every stage that exists; return the ones that could not be found."""
        missing = []
        for module_name, attr, label in stages:
            module = importlib.import_module(module_name)
            fn = getattr(module, attr, None)
            if fn is None:
                missing.append(f"{module_name}.{attr}")
                continue
            self._saved.append((module, attr, fn))
            setattr(module, attr, self.wrap(label, fn))
        return missing

    def uninstall(self) -> None:
        for module, attr, fn in reversed(self._saved):
            setattr(module, attr, fn)
        self._saved.clear()


def _num(v: object) -> object:
    return f"{v:.3f}" if isinstance(v, float) else v


def render_only(spec: str) -> tuple[float, float, int]:
    """Seconds to iterate the sequence alone, of which building the scene; number of frames."""
    timer = StageTimer()
    timer.install(STAGES[:1])
    try:
        seq = open_sequence(spec)
        t0 = time.perf_counter()
        n = sum(1 for _ in seq)
        total = time.perf_counter() - t0
    finally:
        timer.uninstall()
    return total, timer.inclusive["scene textures"], n


def slam_run(
    spec: str, out: Path, instrument: bool, timer: StageTimer | None = None, stages: list | None = None
) -> tuple[float, StageTimer, dict, list[str]]:
    """One ``run_sequence`` of ``spec``: wall seconds, the timer, the summary, stages not found.

    Run as ``slam run`` runs it: one BLAS thread (:func:`slam.runtime.one_blas_thread`).
    ``timer``: one with more wrapped already (``bench_realtime.py``); ``stages``: instead of
    :data:`STAGES`.  Whatever the timer wraps is restored afterwards.
    """
    timer = timer or StageTimer()
    missing = timer.install(STAGES if stages is None else stages) if instrument else []
    try:
        seq = open_sequence(spec)
        with one_blas_thread():
            t0 = time.perf_counter()
            result = run_sequence(seq, out, RunConfig())
            total = time.perf_counter() - t0
    finally:
        timer.uninstall()
    return total, timer, result.summary, missing


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequence", default="synthetic:hallway", help="sequence spec for slam.io.open_sequence")
    ap.add_argument(
        "--repeats", type=int, default=1, help="baseline + instrumented run pairs (median reported)"
    )
    ap.add_argument(
        "--plain", action="store_true", help="also time a run without timers in each repeat (their overhead)"
    )
    args = ap.parse_args()
    print(environment())
    print("BLAS: one thread in the slam runs as `slam` runs (slam.runtime.one_blas_thread), not in rendering")
    print(f"sequence {args.sequence}, {args.repeats} repeat(s)\n")

    base, build, runs, plains, summaries = [], [], [], [], []
    stage_ex: dict[str, list[float]] = defaultdict(list)
    stage_in: dict[str, list[float]] = defaultdict(list)
    calls: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            t_base, t_build, n_frames = render_only(args.sequence)
            base.append(t_base)
            build.append(t_build)
            total, timer, summary, missing = slam_run(args.sequence, Path(tmp) / f"run{r}.db", True)
            if missing:
                print(f"not timed (not found in this version of the code): {', '.join(missing)}")
            idle = [label for _, _, label in STAGES if not timer.calls.get(label)]
            if r == 0 and idle:
                print(f"timed but never called in this run: {', '.join(idle)}")
            runs.append(total)
            summaries.append(summary)
            for _, _, label in STAGES:
                stage_ex[label].append(timer.exclusive.get(label, 0.0))
                stage_in[label].append(timer.inclusive.get(label, 0.0))
                calls[label] = timer.calls.get(label, 0)
            line = f"repeat {r + 1}: rendering alone {t_base:.1f} s, SLAM run with timers {total:.1f} s"
            if args.plain:
                plains.append(slam_run(args.sequence, Path(tmp) / f"plain{r}.db", False)[0])
                line += f", without timers {plains[-1]:.1f} s"
            print(line)

    t_base, t_run = median(base), median(runs)
    rows = [
        ["baseline: iterate the sequence alone", n_frames, t_base, t_base, "", 1.0],
        ["  of which scene textures", 1, median(build), median(build), "", median(build) / t_base],
    ]
    accounted = 0.0
    for _, _, label in STAGES:
        own, incl = median(stage_ex[label]), median(stage_in[label])
        accounted += own
        rows.append([label, calls[label], own, incl, 100 * own / t_run, own / t_base])
    other = t_run - accounted
    rows.append(
        [
            "other (tracking, triangulation, DB, map I/O, eval)",
            "",
            other,
            "",
            100 * other / t_run,
            other / t_base,
        ]
    )
    rows.append(["whole SLAM run", "", t_run, t_run, 100.0, t_run / t_base])
    slam_only = t_run - median(stage_ex["rendering"]) - median(stage_ex["scene textures"])
    rows.append(
        [
            "whole SLAM run minus rendering and textures",
            "",
            slam_only,
            "",
            100 * slam_only / t_run,
            slam_only / t_base,
        ]
    )
    print("\nPer-stage time (median over repeats); x baseline = seconds / rendering the sequence alone:")
    print(table(["stage", "calls", "own s", "incl. s", "% of run (own)", "x baseline (own)"], rows))
    verify = sum(
        median(stage_ex[k]) for k in ("verification: loop places", "verification: tracking, look-alikes")
    )
    print(f"\nverification, all callers: {verify:.2f} s ({100 * verify / t_run:.1f} % of run)")
    if plains:
        plain = median(plains)
        print(
            f"run without timers: {plain:.1f} s (with / without timers - 1 = "
            f"{100 * (t_run / plain - 1):+.1f} %: timer overhead plus run-to-run noise)"
        )

    s = summaries[-1]
    print("\nQuality of the run (summary of the last repeat):")
    print(table(["figure", "value"], [[k, _num(s.get(k))] for k in QUALITY]))
    same = all({k: x.get(k) for k in QUALITY} == {k: s.get(k) for k in QUALITY} for x in summaries)
    print(f"summaries identical across repeats: {same}")
    print(
        f"run's own clock: seconds {s.get('seconds', float('nan')):.1f}, "
        f"frontend_seconds {s.get('frontend_seconds', float('nan')):.1f}"
    )


if __name__ == "__main__":
    main()
