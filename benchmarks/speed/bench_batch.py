"""``slam batch`` on 1 and 2 workers (local pool and Ray) against the same jobs run one after another.

The jobs: ``--jobs`` rendered small hallways, ``synthetic:hallway?size=SIZE&laps=LAPS&resolution=RES
&seed=K`` for K = 0 .. N-1, one configuration (the defaults).  The baseline, timed in the same
run: the same N ``python -m slam run SPEC --out K.db --json --quiet`` processes one after another
(``subprocess``, wall clock, the total).  Then ``python -m slam batch PLAN --out DIR --json`` on a
plan of those jobs, each variant into a fresh folder (a finished folder would be resumed):

- ``local-1``, ``local-2``: ``--engine local --workers 1|2`` (a thread pool, one process per job);
- ``ray-1``, ``ray-2``: ``--engine ray --workers 1|2`` (no ``--address``: the batch starts its own
  Ray instance with that many CPUs and stops it at the end, which is part of what a user waits for);
- ``resume``: ``slam batch`` again on ``local-2``'s finished folder (every job skipped: the cost of
  a resumed batch that has nothing left to do);
- ``ray start-up``: ``ray.init(address="local", num_cpus=2, include_dashboard=False)`` and
  ``ray.shutdown()`` in a process of their own, with the environment the engine sets
  (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, ``RAY_USAGE_STATS_ENABLED=0``), and the first task on
  it (a Ray worker process starting and importing ``slam.batch.job``, as the batch's tasks do).

Figures per variant (medians over ``--repeats`` rounds; each round runs every variant once, in
the order above, after one unmeasured warm-up ``slam run``):

- wall s: the ``slam batch`` process, start to exit (or the N baseline processes together);
- speed-up: baseline wall / variant wall;
- overhead per job: ``(variant wall - baseline wall / workers) / (N / workers)``: the seconds each
  job costs beyond running it alone, as one worker sees it (each of the ``workers`` runs N /
  workers jobs).  It holds everything a batch adds: its start, Ray's start and stop, the per-job
  bookkeeping (evo's RPE of each map, the records), two jobs sharing the machine's caches and
  memory bandwidth, and the table and report at the end;
- figures identical: every job's ``FIGURES`` in ``DIR/results.csv`` equal (``==`` on the numbers)
  the baseline's ``slam run --json`` of the same sequence.

A second table splits the wall time: the batch's own ``seconds`` (its JSON: from the plan read to
the last job's end, Ray's start and stop included) and the rest (interpreter start, plan check,
``results.csv``/``.parquet`` and ``report.html``), the jobs' process seconds (``results.csv``
``seconds``) and their ``slam run`` seconds (``run_seconds``), and "outside jobs per job":
``(wall - sum of the jobs' process seconds / workers) / (N / workers)``, the batch's own time per
job without the jobs' own variation from round to round (a job's seconds vary by about 1 s
between rounds on an idle VM, which the overhead above inherits).  "other CPU" is the CPU time of
processes outside this benchmark's process tree while a variant ran (``/proc`` sampled every
0.5 s), in cores: above ~0.1 another program disturbed that variant.

    python benchmarks/speed/bench_batch.py [--jobs 6] [--resolution 160x120] [--repeats 1]
    python benchmarks/speed/bench_batch.py --jobs 2 --variants local-1 local-2   # quick: ~1.5 min
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

from _common import environment, median, table

VARIANTS = ("local-1", "local-2", "resume", "ray-1", "ray-2", "ray-startup")
#: The figures compared between the batch's table and the baseline's ``slam run --json``.
FIGURES = (
    "frames", "keyframes", "landmarks", "loop_closures_accepted", "loop_precision",
    "revisited_stretches_closed", "ate_odometry_m", "ate_optimized_m", "graph_error_final",
)  # fmt: skip
RAY_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}

#: Ray's start and stop, alone: ``python -c RAY_STARTUP CPUS``; prints one JSON line.
RAY_STARTUP = r"""
import json, logging, sys, time
t0 = time.perf_counter()
import ray
t1 = time.perf_counter()
ray.init(address="local", num_cpus=int(sys.argv[1]), include_dashboard=False, log_to_driver=False,
         logging_level=logging.WARNING)
t2 = time.perf_counter()

@ray.remote(num_cpus=1)
def first():
    import slam.batch.job  # what unpickling the batch's task imports
    return 0

ray.get(first.remote())
t3 = time.perf_counter()
ray.shutdown()
t4 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "init_s": t2 - t1, "first_task_s": t3 - t2, "shutdown_s": t4 - t3}))
"""


class OtherCPU:
    """CPU seconds of the processes outside this process's tree, sampled from ``/proc`` while running.

    A process is ours when this process is among its ancestors at a sample; one that started and
    ended between two samples is missed (short commands), one that existed before the first
    sample counts from then on.
    """

    def __init__(self, interval: float = 0.5) -> None:
        self.interval = interval
        self.tick = os.sysconf("SC_CLK_TCK")
        self.seconds = 0.0
        self._stop = threading.Event()
        self._last: dict[int, int] = {}
        self._thread = threading.Thread(target=self._loop, daemon=True)

    @staticmethod
    def _processes() -> dict[int, tuple[int, int, int]]:
        """pid: (ppid, utime + stime in ticks, start time in ticks since boot)."""
        out = {}
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            try:
                with open(f"/proc/{entry.name}/stat", "rb") as f:
                    text = f.read()
            except OSError:
                continue
            fields = text[text.rindex(b")") + 2 :].split()  # after "pid (comm) "
            out[int(entry.name)] = (int(fields[1]), int(fields[11]) + int(fields[12]), int(fields[19]))
        return out

    def _sample(self, first: bool, since: float) -> None:
        procs = self._processes()
        children: dict[int, list[int]] = {}
        for pid, (ppid, _, _) in procs.items():
            children.setdefault(ppid, []).append(pid)
        ours, stack = set(), [os.getpid()]
        while stack:
            pid = stack.pop()
            ours.add(pid)
            stack.extend(children.get(pid, ()))
        for pid, (_, cpu, start) in procs.items():
            if pid in self._last:
                before = self._last[pid]
            else:  # new: all of its time since it started after the previous sample
                before = cpu if first or start < since else 0
            if pid not in ours and not first:
                self.seconds += max(cpu - before, 0) / self.tick
        self._last = {pid: cpu for pid, (_, cpu, _) in procs.items()}

    def _loop(self) -> None:
        boot = _uptime_ticks(self.tick)
        self._sample(True, boot)
        while not self._stop.wait(self.interval):
            since = boot
            boot = _uptime_ticks(self.tick)
            self._sample(False, since)

    def __enter__(self) -> OtherCPU:
        self._t0 = time.perf_counter()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.cores = self.seconds / max(time.perf_counter() - self._t0, 1e-9)


def _uptime_ticks(tick: int) -> float:
    with open("/proc/uptime") as f:
        return float(f.read().split()[0]) * tick


def run(cmd: list[str], env: dict | None = None) -> tuple[float, str, float]:
    """Wall seconds of one process running ``cmd``, its standard output, other programs' CPU (cores)."""
    with OtherCPU() as other:
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, env=env or os.environ.copy())
        seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return seconds, done.stdout, other.cores


def same(a: object, b: str) -> bool:
    """A ``--json`` value against a ``results.csv`` cell."""
    if a is None or a == "":
        return b == ""
    if isinstance(a, bool):
        return b == str(a)
    try:
        return float(a) == float(b)
    except ValueError:
        return str(a) == b


def mismatches(reference: dict[str, dict], rows: dict[str, dict]) -> list[str]:
    """``job.figure: ours != theirs`` for every figure of every job that differs (or is missing)."""
    out = []
    for name, figures in reference.items():
        row = rows.get(name)
        if row is None:
            out.append(f"{name}: missing")
            continue
        for key in FIGURES:
            if not same(figures.get(key), row.get(key, "")):
                out.append(f"{name}.{key}: {figures.get(key)!r} != {row.get(key)!r}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=6, help="sequences (seeds 0 .. N-1), one job each")
    parser.add_argument("--resolution", default="160x120", help="the rendered frames, WIDTHxHEIGHT")
    parser.add_argument("--size", default="small", help="the hallway's size (synthetic:hallway?size=)")
    parser.add_argument("--laps", type=int, default=2, help="laps of the hallway")
    parser.add_argument("--repeats", type=int, default=1, help="rounds of every variant (median reported)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS,
                        help="what to measure besides the baseline (default: all)")  # fmt: skip
    parser.add_argument("--keep", type=Path, help="write the maps and batch folders here (default: temp)")
    args = parser.parse_args()
    print(environment())
    if shutil.which("lscpu"):
        lines = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
        model = [line for line in lines if line.startswith(("Model name", "CPU family", "Model:", "CPU(s):"))]
        print("; ".join(" ".join(line.split()) for line in model))
    slam = [sys.executable, "-m", "slam"]
    specs = {f"hall-{k}": f"synthetic:hallway?size={args.size}&laps={args.laps}&resolution={args.resolution}"
             f"&seed={k}" for k in range(args.jobs)}  # fmt: skip
    n = len(specs)
    print(f"{n} jobs: {next(iter(specs.values())).replace('seed=0', 'seed=K')}, K = 0..{n - 1}; "
          f"baseline: {' '.join(slam)} run SPEC --out K.db --json --quiet, one after another\n")  # fmt: skip

    variants = [v for v in VARIANTS if v in args.variants]  # resume needs local-2 first
    if any(v.startswith("ray") for v in variants):
        env = {**os.environ, **RAY_ENV}
        try:
            run([sys.executable, "-c", RAY_STARTUP, "2"], env)  # warm-up, and: does Ray work here?
        except RuntimeError as exc:
            print(f"Ray variants skipped: Ray does not start here: {str(exc).strip().splitlines()[-1]}\n")
            variants = [v for v in variants if not v.startswith("ray")]

    tmp = None
    if args.keep is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_batch-")
        root = Path(tmp.name)
    else:
        root = args.keep.resolve()
        root.mkdir(parents=True, exist_ok=True)
    plan = root / "plan.toml"
    plan.write_text("[sequences]\n" + "".join(f'{name} = "{spec}"\n' for name, spec in specs.items())
                    + "\n[configs]\ndefault = {}\n")  # fmt: skip

    first = next(iter(specs.values()))
    t_bench = time.perf_counter()
    run([*slam, "run", first, "--out", str(root / "warm-up.db"), "--json", "--quiet"])  # files, caches

    # per variant, one dict per round
    rounds: dict[str, list[dict]] = {v: [] for v in ["sequential", *variants]}
    reference: dict[str, dict] = {}
    for r in range(args.repeats):
        load = " ".join(f"{v:.2f}" for v in os.getloadavg())
        print(f"round {r + 1} of {args.repeats} (load average {load})", flush=True)
        total, outputs, other, walls = 0.0, {}, 0.0, []
        for name, spec in specs.items():
            out = root / f"seq-{r}" / f"{name}.db"
            out.parent.mkdir(parents=True, exist_ok=True)
            seconds, stdout, cores = run([*slam, "run", spec, "--out", str(out), "--json", "--quiet"])
            total += seconds
            other += cores * seconds
            walls.append(seconds)
            outputs[f"{name}/default"] = json.loads(stdout)
        if not reference:
            reference = outputs
        rows = {name: {k: "" if v is None else str(v) for k, v in o.items()} for name, o in outputs.items()}
        rounds["sequential"].append({
            "wall": total, "workers": 1, "engine": float("nan"), "job_s": walls,
            "run_s": [o["seconds"] for o in outputs.values()], "other": other / total,
            "mismatches": mismatches(reference, rows),
        })  # fmt: skip
        print(f"  sequential {total:.1f} s (other programs {other / total:.2f} cores)", flush=True)
        for variant in variants:
            if variant == "ray-startup":
                wall, stdout, cores = run([sys.executable, "-c", RAY_STARTUP, "2"], {**os.environ, **RAY_ENV})
                rounds[variant].append({"wall": wall, **json.loads(stdout), "other": cores})
                print(f"  {variant} {wall:.1f} s (other programs {cores:.2f} cores)", flush=True)
                continue
            if variant == "resume":
                if "local-2" not in variants:
                    continue
                out, engine, workers = root / f"local-2-{r}", "local", 2
            else:
                engine, workers = variant.split("-")[0], int(variant.split("-")[1])
                out = root / f"{variant}-{r}"
            cmd = [*slam, "batch", str(plan), "--out", str(out), "--engine", engine,
                   "--workers", str(workers), "--json"]  # fmt: skip
            wall, stdout, cores = run(cmd)
            summary = json.loads(stdout)
            with open(out / "results.csv", newline="") as f:
                table_rows = {row["job"]: row for row in csv.DictReader(f)}
            ran = variant != "resume"
            rounds[variant].append({
                "wall": wall, "workers": workers, "engine": summary["seconds"], "other": cores,
                "job_s": [float(row["seconds"]) for row in table_rows.values()] if ran else [],
                "run_s": [float(row["run_seconds"]) for row in table_rows.values()] if ran else [],
                "ok": summary["ok"], "failed": summary["failed"], "skipped": summary["skipped"],
                "mismatches": mismatches(reference, table_rows),
            })  # fmt: skip
            print(f"  {variant} {wall:.1f} s ({summary['ok']} ok, {summary['failed']} failed, "
                  f"{summary['skipped']} skipped; other programs {cores:.2f} cores)", flush=True)  # fmt: skip
    bench_s = time.perf_counter() - t_bench
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\nbenchmark {bench_s / 60:.1f} min; load average at the end {load}\n")

    seq = median([x["wall"] for x in rounds["sequential"]])
    label = {
        "sequential": "sequential `slam run` (baseline)", "local-1": "`--engine local --workers 1`",
        "local-2": "`--engine local --workers 2`", "ray-1": "`--engine ray --workers 1`",
        "ray-2": "`--engine ray --workers 2`", "resume": "resume: `slam batch` on local-2's finished folder",
    }  # fmt: skip
    what = f"median of {args.repeats}" if args.repeats > 1 else "one round"
    print(f"## {n} jobs, wall seconds ({what}); overhead per job = (wall - sequential wall / workers) / "
          f"(N / workers)\n")  # fmt: skip
    main_rows, split_rows = [], []
    for variant, results in rounds.items():
        if not results or variant == "ray-startup":
            continue
        wall = median([x["wall"] for x in results])
        workers = results[0]["workers"]
        identical = "yes" if not any(x["mismatches"] for x in results) else "no"
        if variant == "resume":
            main_rows.append([label[variant], workers, wall, "", "", identical])
        else:
            overhead = (wall - seq / workers) / (n / workers)
            main_rows.append([label[variant], workers, wall, seq / wall, overhead, identical])
        ran = bool(results[0]["job_s"])
        job_s = median([sum(x["job_s"]) / n for x in results]) if ran else float("nan")
        run_s = median([sum(x["run_s"]) / n for x in results]) if ran else float("nan")
        engine = median([x["engine"] for x in results])
        gaps = engine - (median([sum(x["job_s"]) for x in results]) / workers if ran else 0.0)
        own = (wall - engine + gaps) / (n / workers) if ran else float("nan")
        split_rows.append([variant, wall, engine, wall - engine, gaps, own, job_s, run_s,
                           max(x["other"] for x in results)])  # fmt: skip
    print(table(["variant", "workers", "wall s", "speed-up", "overhead per job s", "figures identical"],
                main_rows))  # fmt: skip
    print("\nWhere the time goes (s; batch = its JSON `seconds`; rest = wall - batch: interpreter, plan")
    print("check, table and report; gaps = batch - sum of job seconds / workers; outside jobs = (rest +")
    print("gaps) / (N / workers): the batch's own time per job, free of the jobs' own variation; job = a")
    print("job's process, run = its `slam run` seconds, means over the jobs; other CPU: the most of the")
    print("rounds, cores)\n")
    header = ["variant", "wall", "batch", "rest", "gaps", "outside jobs per job", "job", "run", "other CPU"]
    print(table(header, split_rows))
    if rounds.get("ray-startup"):
        rs = rounds["ray-startup"]
        print(f"\nRay alone ({what}; `ray.init(address='local', num_cpus=2)` in its own process):\n")
        keys = ["wall", "import_s", "init_s", "first_task_s", "shutdown_s"]
        header = ["process wall s", "import ray s", "ray.init s", "first task s", "ray.shutdown s", "other"]
        print(table(header, [[*(median([x[k] for x in rs]) for k in keys), max(x["other"] for x in rs)]]))
    for variant, results in rounds.items():
        for r, x in enumerate(results):
            for line in x.get("mismatches", [])[:10]:
                print(f"{variant} round {r + 1}: {line}")
            if x.get("failed"):
                print(f"{variant} round {r + 1}: {x['failed']} jobs failed")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
