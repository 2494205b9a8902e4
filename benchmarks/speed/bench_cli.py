"""Whole-process time of ``slam --help`` and of ``slam optimize`` against a bare gtsam script.

The targets (issue 21): ``slam --help`` within 0.3 s, and ``slam optimize`` on a graph of at least
1000 poses within 1.2x the time of a bare gtsam script that does the same steps.  Every figure is
the median of ``--repeats`` separate processes (``subprocess``, timed with ``time.perf_counter``),
ours and the bare script taking turns after one warm-up run each, so both see the same load.

The bare script (:data:`BARE`, run as ``python -c``) is what a gtsam user would write for the same
result: ``gtsam.readG2o``, a prior on the first pose (``Isotropic.Sigma(d, 1e-3)``, the first
factor as in ``slam.backend.posegraph.build_graph``), the initial estimate (3D:
``gtsam.InitializePose3.initialize``; 2D: ``gtsam.lago.initialize``, which takes diagonal noise
models only, so each edge gets its covariance's marginal sigmas, as ``posegraph.initialize`` does),
``LevenbergMarquardtOptimizer`` with the parameters ``slam optimize`` uses (gtsam's defaults, at
most 100 iterations), ``gtsam.writeG2o``.  ``slam optimize`` does that and more: it validates the
whole file first (naming the line of any problem), and computes every edge's residual and the
summary.  Both print the final error of the file's edges (the prior left out), which must agree,
and whether the two written files are byte-identical is checked too.

Graphs: ``intel.g2o`` (2D, 1728 poses, LAGO) and ``sphere2500.g2o`` (3D, 2500 poses, chordal),
from ``../shared/data/pose-graphs``.

    python benchmarks/speed/bench_cli.py [--repeats 5] [--graphs intel sphere2500]
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

from _common import SHARED_DATA, environment, median, table

DATA = SHARED_DATA / "pose-graphs"
GRAPHS = {"intel": False, "sphere2500": True, "CSAIL": False, "parking-garage": True, "torus3D": True}

#: The bare gtsam script: ``python -c BARE IN.g2o 0|1 OUT.g2o``; prints one JSON line.
BARE = r"""
import json, sys, time
t0 = time.perf_counter()
import gtsam
import numpy as np
t_import = time.perf_counter()
path, is3d, out = sys.argv[1], sys.argv[2] == "1", sys.argv[3]
edges, initial = gtsam.readG2o(path, is3d)
t_read = time.perf_counter()
graph = gtsam.NonlinearFactorGraph()
first = int(min(initial.keys()))
if is3d:
    prior = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)
    graph.add(gtsam.PriorFactorPose3(first, initial.atPose3(first), prior))
    graph.push_back(edges)
    start = gtsam.InitializePose3.initialize(graph)
else:
    prior = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
    graph.add(gtsam.PriorFactorPose2(first, initial.atPose2(first), prior))
    graph.push_back(edges)
    diagonal = gtsam.NonlinearFactorGraph()  # lago takes diagonal noise models only
    diagonal.add(graph.at(0))
    for k in range(edges.size()):
        f = edges.at(k)
        sigmas = np.sqrt(np.diag(np.linalg.inv(f.noiseModel().information())))
        noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
        diagonal.add(gtsam.BetweenFactorPose2(*f.keys(), f.measured(), noise))
    start = gtsam.lago.initialize(diagonal)
t_init = time.perf_counter()
params = gtsam.LevenbergMarquardtParams()
params.setMaxIterations(100)
optimizer = gtsam.LevenbergMarquardtOptimizer(graph, start, params)
result = optimizer.optimize()
t_lm = time.perf_counter()
gtsam.writeG2o(edges, result, out)
t_write = time.perf_counter()
print(json.dumps({
    "final_error": edges.error(result), "iterations": optimizer.iterations(),
    "import_s": t_import - t0, "read_s": t_read - t_import, "init_s": t_init - t_read,
    "lm_s": t_lm - t_init, "write_s": t_write - t_lm, "script_s": t_write - t0,
}))
"""


def slam_command() -> list[str]:
    """The installed ``slam`` entry point beside this interpreter (what a user runs), else ``-m``."""
    script = Path(sys.executable).parent / "slam"
    return [str(script)] if script.exists() else [sys.executable, "-m", "slam"]


def run(cmd: list[str]) -> tuple[float, str]:
    """Seconds of one process running ``cmd``, and its standard output."""
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    return seconds, done.stdout


def timed_turns(commands: dict[str, list[str]], repeats: int) -> tuple[dict[str, list[float]], dict]:
    """Every command once to warm up (files, byte code), then ``repeats`` rounds taking turns."""
    out = {name: run(cmd)[1] for name, cmd in commands.items()}
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(repeats):
        for name, cmd in commands.items():
            seconds, out[name] = run(cmd)
            times[name].append(seconds)
    return times, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="processes per figure (median)")
    parser.add_argument("--graphs", nargs="+", default=["intel", "sphere2500"], choices=sorted(GRAPHS))
    args = parser.parse_args()
    print(environment())
    lscpu = shutil.which("lscpu")
    if lscpu:
        model = [line for line in subprocess.run([lscpu], capture_output=True, text=True).stdout.splitlines()
                 if line.startswith(("Model name", "CPU(s):"))]  # fmt: skip
        print("; ".join(" ".join(line.split()) for line in model))
    slam = slam_command()
    print(f"ours: {' '.join(slam)} optimize IN --out OUT --json; bare: {sys.executable} -c BARE IN\n")

    startup = {"python -c pass": [sys.executable, "-c", "pass"], "slam --help": [*slam, "--help"]}
    times, _ = timed_turns(startup, args.repeats)
    print("## slam --help (target <= 0.3 s)\n")
    print(table(["process", "median s", "min s"], [[k, median(v), min(v)] for k, v in times.items()]))
    help_s = median(times["slam --help"])
    print(f"\nslam --help: {help_s:.3f} s, target 0.3 s: {'met' if help_s <= 0.3 else 'NOT met'}\n")

    rows, breakdown = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.graphs:
            path, is3d = DATA / f"{name}.g2o", GRAPHS[name]
            if not path.exists():
                print(f"{path}: missing, skipped")
                continue
            ours_out, bare_out = Path(tmp) / f"{name}-ours.g2o", Path(tmp) / f"{name}-bare.g2o"
            commands = {
                "ours": [*slam, "optimize", str(path), "--out", str(ours_out), "--json"],
                "bare": [sys.executable, "-c", BARE, str(path), "1" if is3d else "0", str(bare_out)],
            }
            times, out = timed_turns(commands, args.repeats)
            ours, bare = json.loads(out["ours"]), json.loads(out["bare"])
            t_ours, t_bare = median(times["ours"]), median(times["bare"])
            e_bare, e_ours = bare["final_error"], ours["final_error"]
            rows.append([
                f"{name} ({ours['poses']} poses, {ours['init']})", t_bare, t_ours, t_ours / t_bare,
                "met" if t_ours <= 1.2 * t_bare else "NOT met", repr(e_bare), repr(e_ours),
                f"{(e_ours - e_bare) / e_bare:.1e}", f"{bare['iterations']} / {ours['iterations']}",
                "yes" if filecmp.cmp(ours_out, bare_out, shallow=False) else "no",
            ])  # fmt: skip
            breakdown.append([name, bare["import_s"], bare["read_s"], bare["init_s"], bare["lm_s"],
                              bare["write_s"], times["bare"][-1] - bare["script_s"], times["bare"][-1],
                              ours["seconds"], times["ours"][-1]])  # fmt: skip
    print(f"## slam optimize against the bare gtsam script (median of {args.repeats} processes)\n")
    header = ["graph", "bare s", "ours s", "ours/bare", "<= 1.2x", "bare final error", "ours final error",
              "rel. diff", "LM iter. bare / ours", "same file"]  # fmt: skip
    print(table(header, rows))
    print("\nThe last run of each, seconds.  Bare: import gtsam and numpy, readG2o, initialization, LM,")
    print("writeG2o, the rest of the process (interpreter start and exit), the process.  Ours: optimize()")
    print("(initialization, LM, residuals), as `slam optimize` reports it, and the process.\n")
    header = ["graph", "import", "read", "init", "LM", "write", "rest", "bare process", "ours optimize()",
              "ours process"]  # fmt: skip
    print(table(header, breakdown))


if __name__ == "__main__":
    main()
