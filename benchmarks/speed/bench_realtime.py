"""Is ``slam run`` real time on real sequences?  Per stage, ms a frame and the real-time factor.

On the TUM RGB-D piece (640x480, 30 Hz, depth; ``rgbd`` odometry) and the EuRoC stereo piece
(752x480, 20 Hz; ``stereo`` odometry), ``slam.pipeline.run_sequence`` with the default config,
its stages wrapped by timers where the pipeline looks them up (as ``bench_pipeline.py`` does):

- odometry         ``KeyframeTracker.track`` (rgbd / stereo); with the reading, in the frame
                   thread that runs ahead of the front end (``slam.io.prefetch``): shown, not
                   added to the main thread's stages
- detection, patches, description, loop detection, verification, optimization: as in
  ``bench_pipeline.py``
- tracking         ``Frontend.learn`` (following and learning landmark candidates; its
  verification is counted under verification)

Tracking's verifications run on the main thread and a helper thread (``landmarks.threads``):
their rows are split by thread, and only the main thread's share counts towards the main
thread's time (the helper's overlaps it; the main thread's wait for the helper's last call shows
under tracking's own time).
- other            the rest of the main thread's time: waiting for frames, triangulation, the
                   database, the map file, the evaluation

and, keyframe by keyframe, the front end's wall time on the main thread (``Frontend.observe`` of
the keyframe, the loop query, ``Frontend.learn``; the waits for the helper thread included): its
median and slowest keyframe; and its CPU time, the main thread's plus the helper threads' over
the same calls (the helper works only for them): what the keyframe costs on one core (less the
share of OpenCV's own worker threads, which some of its calls use and which are not counted).

Baselines in the same run: the sequence's own duration (real time), and, on TUM, Open3D's dense
RGB-D odometry (``rgbd-dense``) over the same frames beside the feature odometry (``rgbd``),
each iterated alone.  The real-time factor is the sequence's duration over the wall time
(above 1: faster than real time).

    python benchmarks/speed/bench_realtime.py [--datasets tum euroc] [--repeats 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from _common import SHARED_DATA, environment, median, table
from bench_pipeline import STAGES as PIPELINE_STAGES
from bench_pipeline import StageTimer, slam_run

from landmarks.threads import THREAD_PREFIX
from slam.io import open_sequence
from slam.runtime import one_blas_thread

DATASETS = {
    "tum": "rgbd_dataset_freiburg1_rpy-start",
    "euroc": "euroc-v1-01-start",
}

# the pipeline's stages as bench_pipeline.py times them, less the rendered hallway's
STAGES = [s for s in PIPELINE_STAGES if s[0] != "slam.sim.hallway" and s[0] != "landmarks.mst_laf"]
METHODS = [
    ("slam.visual_odometry.tracking", "KeyframeTracker", "track", "odometry"),
    ("slam.frontend.tracker", "Frontend", "learn", "tracking (own time)"),
]


MAIN, FRAMES, HELPER = "main", "frame", "helper"


def thread_group(name: str) -> str:
    """The main thread, the frame thread (``slam.io.prefetch``) or a helper (``landmarks.threads``)."""
    if name == "MainThread":
        return MAIN
    return HELPER if name.startswith(THREAD_PREFIX) else FRAMES


class MethodTimer(StageTimer):
    """StageTimer that can also wrap methods of classes."""

    def install_methods(self, methods: list[tuple[str, str, str, str]]) -> None:
        import importlib

        for module_name, cls_name, attr, label in methods:
            cls = getattr(importlib.import_module(module_name), cls_name)
            fn = getattr(cls, attr)
            self._saved.append((cls, attr, fn))
            setattr(cls, attr, self.wrap(label, fn))


class KeyframeClock(MethodTimer):
    """Wall seconds of the front end's work for each keyframe on the main thread, as the pipeline
    (``slam.pipeline.map_keyframes``) does it: ``Frontend.observe`` of the frame that becomes a
    keyframe, the loop query (``LoopCloser.query``) and ``Frontend.learn``; waits for the helper
    thread included.  Its wrappers take the place of StageTimer's (labelled by method name)."""

    METHODS = (
        ("slam.frontend.tracker", "Frontend", "observe", "observe"),
        ("slam.loops.closing", "LoopCloser", "query", "query"),
        ("slam.frontend.tracker", "Frontend", "learn", "learn"),
    )

    def __init__(self) -> None:
        super().__init__()
        self.keyframes: list[float] = []
        self.cpu: list[float] = []  # the same calls' CPU seconds, main thread and helpers

    def wrap(self, label: str, fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            main = threading.current_thread().name == "MainThread"
            c0 = front_end_cpu() if main else 0.0
            t0 = time.perf_counter()
            result = fn(*args, **kwargs)
            dt = time.perf_counter() - t0
            if main:
                dc = front_end_cpu() - c0
                if label == "observe" and result is not None:  # the frame became a keyframe
                    self.keyframes.append(dt)
                    self.cpu.append(dc)
                elif label != "observe" and self.keyframes:
                    self.keyframes[-1] += dt
                    self.cpu[-1] += dc
            return result

        return timed


def front_end_cpu() -> float:
    """CPU seconds so far of the calling thread and of the helper threads (``landmarks.threads``:
    verification, and the recognizers' detection and description), whose pool lives as long as
    the process and works only for the main thread's calls.  Not counted: OpenCV's own worker
    threads, and the location index's search threads (``landmarks.index``, large maps only)."""
    total = time.thread_time()
    for thread in threading.enumerate():
        if thread.name.startswith(THREAD_PREFIX) and thread.ident is not None:
            try:
                total += time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
            except OSError:  # its clock is gone: the thread ended between the listing and here
                pass
    return total


def iterate(spec: str, odometry: str) -> tuple[float, int, float]:
    """Wall seconds to produce every frame with ``odometry`` alone (one BLAS thread, as ``slam``
    runs); frames; sequence duration."""
    seq = open_sequence(spec, odometry=odometry)
    with one_blas_thread():
        t0 = time.perf_counter()
        stamps = [f.timestamp for f in seq]
    return time.perf_counter() - t0, len(stamps), stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0


def timed_run(spec: str, out: Path) -> tuple[float, MethodTimer, dict, KeyframeClock]:
    timer = MethodTimer()
    timer.install_methods(METHODS)
    clock = KeyframeClock()
    clock.install_methods(list(KeyframeClock.METHODS))
    try:
        total, _, summary, _ = slam_run(spec, out, True, timer=timer, stages=STAGES)
    finally:
        clock.uninstall()
    return total, timer, summary, clock


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--datasets", nargs="+", default=list(DATASETS), choices=list(DATASETS))
    ap.add_argument("--repeats", type=int, default=1, help="runs per dataset (median reported)")
    args = ap.parse_args()
    print(environment())
    print("BLAS: one thread in the slam and odometry runs, as `slam` runs (slam.runtime.one_blas_thread)")
    for name in args.datasets:
        path = SHARED_DATA / DATASETS[name]
        if not path.is_dir():
            print(f"\n{name}: {path} not found, skipped")
            continue
        spec = str(path)
        odometry = open_sequence(spec).metadata.get("odometry")
        totals: list[float] = []
        stage: dict[tuple[str, str], list[float]] = defaultdict(list)  # (label, thread group)
        calls: dict[tuple[str, str], int] = defaultdict(int)
        baselines: dict[str, list[float]] = defaultdict(list)
        per_keyframe: list[list[float]] = []  # each run's front-end wall seconds, keyframe by keyframe
        cpu_per_keyframe: list[list[float]] = []  # and CPU seconds (main thread and helpers)
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(args.repeats):
                for odo in [odometry, "rgbd-dense"] if name == "tum" else [odometry]:
                    seconds, n, duration = iterate(spec, odo)
                    baselines[odo].append(seconds)
                total, timer, summary, clock = timed_run(spec, Path(tmp) / f"{name}{r}.db")
                totals.append(total)
                per_keyframe.append(clock.keyframes)
                cpu_per_keyframe.append(clock.cpu)
                for label in dict.fromkeys([s[-1] for s in STAGES] + [m[-1] for m in METHODS]):
                    own: dict[str, float] = defaultdict(float)
                    for thread_name, seconds in timer.per_thread.get(label, {}).items():
                        own[thread_group(thread_name)] += seconds
                        calls[label, thread_group(thread_name)] = timer.calls_per_thread[label][thread_name]
                    for group in own or {MAIN: 0.0}:
                        stage[label, group].append(own.get(group, 0.0))
        t = median(totals)
        keyframes = summary["keyframes"]
        print(f"\n{name}: {spec}")
        print(f"{n} frames, {duration:.2f} s of sequence, {keyframes} keyframes, odometry {odometry}")
        rows = []
        accounted = 0.0
        labels = [m[-1] for m in METHODS[:1]] + [s[-1] for s in STAGES] + [m[-1] for m in METHODS[1:]]
        for label in dict.fromkeys(labels):  # a label may time several functions: once
            for group in (MAIN, FRAMES, HELPER):
                if (label, group) not in stage:
                    continue
                own = median(stage[label, group])
                accounted += own if group == MAIN else 0.0
                shown = label if group == MAIN else f"{label} ({group} thread, overlapped)"
                rows.append([shown, calls[label, group], own, 1000 * own / n, 1000 * own / max(keyframes, 1)])
        other = t - accounted
        rest = "other (waiting for frames, triangulation, DB, map I/O, eval)"
        rows.append([rest, "", other, 1000 * other / n, ""])
        rows.append(["whole slam run", "", t, 1000 * t / n, 1000 * t / max(keyframes, 1)])
        print(table(["stage", "calls", "s", "ms a frame", "ms a keyframe"], rows))
        odometry_in_main = median(stage["odometry", MAIN]) if ("odometry", MAIN) in stage else 0.0
        front = accounted - median(stage["optimization", MAIN]) - odometry_in_main
        print(f"front end (detection .. tracking, loop query and verification): "
              f"{1000 * front / max(keyframes, 1):.0f} ms a keyframe")  # fmt: skip
        walls = [1000 * float(np.median(k)) for k in per_keyframe if k]
        if walls:
            worst = max(1000 * max(k) for k in per_keyframe if k)
            print(f"front end wall time a keyframe on the main thread (observe, loop query, learn; "
                  f"waits for the helper included): median {median(walls):.0f} ms, "
                  f"slowest {worst:.0f} ms")  # fmt: skip
            cpus = [1000 * float(np.median(k)) for k in cpu_per_keyframe if k]
            print(f"front end CPU time a keyframe (main thread and helper: on one core): "
                  f"median {median(cpus):.0f} ms")  # fmt: skip
        print(f"real-time factor of the whole run (sequence s / wall s): {duration / t:.3f}")
        for odo, secs in baselines.items():
            s = median(secs)
            print(
                f"odometry alone, {odo}: {1000 * s / n:.1f} ms a frame, real-time factor {duration / s:.2f}"
            )
        if "rgbd-dense" in baselines:
            ratio = median(baselines["rgbd-dense"]) / median(baselines[odometry])
            print(f"rgbd-dense / {odometry}: {ratio:.1f}x")
        keys = ["landmarks", "loop_closures_accepted", "loop_precision", "ate_odometry_m", "ate_optimized_m"]
        print("figures: " + ", ".join(f"{k} {summary.get(k)}" for k in keys))


if __name__ == "__main__":
    main()
