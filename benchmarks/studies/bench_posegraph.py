"""``slam.backend.posegraph`` on the shared g2o benchmarks, against bare gtsam and under false loop closures.

Part 1, for every graph: the bare gtsam script (``readG2o``, a prior, chordal (3D) or lago (2D)
initialization, ``LevenbergMarquardtOptimizer``) against ``load_g2o`` + ``optimize(robust="none")``:
final errors, their relative difference, seconds (median of ``--repeats``) and the time ratio; also
plain LM from the file's odometry on torus3D, the known trap.

Part 2, for every outlier graph and fraction: ``inject_outliers(pg, fraction, seed=0)``, then plain
LM, Huber, GNC and PCM: position RMSE against the clean solution (rigid alignment) in % of the map's
extent (bounding-box diagonal), precision and recall of the rejected closures against the injected
ones, seconds.  False closures between random poses make every linear solve nearly dense, so on
graphs with more than ``--large`` loop closures plain LM and Huber are capped at ``--lm-iterations``
(marked ``capped``: the damage is there after a few) and GNC runs only at ``--gnc-large-fractions``,
none by default: it takes 3 (sphere2500) to 8 (parking-garage) minutes per run there.  The default
run takes 5-10 minutes on 2 cores.

    python benchmarks/studies/bench_posegraph.py [--graphs intel ...] [--outlier-graphs intel ...]
        [--fractions 0.1 0.3 0.5] [--methods none huber gnc pcm] [--repeats 3]
        [--gnc-large-fractions 0.3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import gtsam
import numpy as np
from _common import SHARED_DATA, environment, measure, median, table

from slam.backend import posegraph as P

DATA = SHARED_DATA / "pose-graphs"
GRAPHS = ["smallGrid3D", "intel", "CSAIL", "sphere2500", "parking-garage", "torus3D"]
IS3D = {"intel": False, "CSAIL": False}


def bare_gtsam(path: Path, is3d: bool, init: str = "chordal") -> float:
    """What a user would write with gtsam alone; returns the final error (prior included)."""
    graph, initial = gtsam.readG2o(str(path), is3d)
    if is3d:
        graph.add(gtsam.PriorFactorPose3(0, initial.atPose3(0), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
        start = gtsam.InitializePose3.initialize(graph) if init == "chordal" else initial
    else:
        graph.add(gtsam.PriorFactorPose2(0, initial.atPose2(0), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
        diagonal = gtsam.NonlinearFactorGraph()  # lago takes diagonal noise models only
        for k in range(graph.size()):
            f = graph.at(k)
            if isinstance(f, gtsam.BetweenFactorPose2):
                sigmas = np.sqrt(np.diag(np.linalg.inv(f.noiseModel().information())))
                f = gtsam.BetweenFactorPose2(
                    *f.keys(), f.measured(), gtsam.noiseModel.Diagonal.Sigmas(sigmas)
                )
            diagonal.add(f)
        start = gtsam.lago.initialize(diagonal) if init == "chordal" else initial
    result = gtsam.LevenbergMarquardtOptimizer(graph, start, gtsam.LevenbergMarquardtParams()).optimize()
    return graph.error(result)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def part1(graphs: list[str], repeats: int) -> None:
    rows = []
    for name in graphs:
        path, is3d = DATA / f"{name}.g2o", IS3D.get(name, True)
        bare_error = bare_gtsam(path, is3d)
        t_bare = median(measure(lambda p=path, d=is3d: bare_gtsam(p, d), repeats))
        results: list[P.Result] = []
        t_ours = median(measure(lambda p=path, out=results: out.append(P.optimize(P.load_g2o(p))), repeats))
        ours = results[-1]
        t_opt = median([r.seconds for r in results])
        rows.append(
            [name, ours.init, bare_error, ours.final_error, (ours.final_error - bare_error) / bare_error,
             t_bare, t_ours, t_ours / t_bare, t_opt]
        )  # fmt: skip
    print("\n## Part 1: the optimum, slam.backend.posegraph against the bare gtsam script\n")
    print("errors: gtsam's 0.5 * sum of squared Mahalanobis residuals; seconds: median of", repeats)
    print("ours = load_g2o (own validation, then gtsam.readG2o) + optimize(robust='none', init='auto')\n")
    header = ["graph", "init", "bare error", "ours error", "rel. diff", "bare s", "ours s", "ratio",
              "optimize() s"]  # fmt: skip
    print(table(header, rows))
    if "torus3D" in graphs:
        path = DATA / "torus3D.g2o"
        chordal = P.optimize(P.load_g2o(path))
        bare_odo, t_bare = timed(lambda: bare_gtsam(path, True, init="odometry"))
        odo = P.optimize(P.load_g2o(path), init="odometry")
        print("\ntorus3D from odometry (the known trap):\n")
        print(table(["run", "final error", "x chordal optimum", "LM iterations", "seconds"], [
            ["bare gtsam LM from the file's vertices", bare_odo, bare_odo / chordal.final_error, "-", t_bare],
            ["optimize(init='odometry')", odo.final_error, odo.final_error / chordal.final_error,
             odo.iterations, odo.seconds],
        ]))  # fmt: skip


def part2(graphs: list[str], fractions: list[float], methods: list[str], args: argparse.Namespace) -> None:
    print("\n## Part 2: false loop closures (inject_outliers, seed 0)\n")
    print("RMSE: positions against the clean solution after rigid alignment, % of the map extent;")
    print("precision / recall: of the rejected loop closures against the injected ones.\n")
    rows = []
    for name in graphs:
        pg = P.load_g2o(DATA / f"{name}.g2o")
        clean = P.optimize(pg)
        extent = P.map_extent(clean.values, pg.is3d)
        large = len(pg.loop_closures) > args.large
        for fraction in fractions:
            dirty, injected = P.inject_outliers(pg, fraction, seed=0)
            for method in methods:
                label = f"{name} ({len(pg.loop_closures)} closures, extent {extent:.0f} m)"
                if method == "gnc" and large and fraction not in args.gnc_large_fractions:
                    rows.append(
                        [label, fraction, len(injected), method, "not run (see --gnc-large-fractions)"]
                        + [None] * 5
                    )
                    continue
                capped = large and method in ("none", "huber", "cauchy")
                kw = {"max_iterations": args.lm_iterations} if capped else {}
                r = P.optimize(dirty, robust=method, **kw)
                found, true = set(r.outliers.tolist()), set(injected.tolist())
                rmse = P.position_rmse(r.values, clean.values, pg.is3d)
                hits = len(found & true)
                rows.append(
                    [label, fraction, len(injected), method + (" (capped)" if capped else ""), r.init,
                     100 * rmse / extent, hits / max(1, len(found)), hits / len(true), r.iterations,
                     r.seconds]
                )  # fmt: skip
                print(
                    f"  {name} {fraction} {method}: {100 * rmse / extent:.3f} % in {r.seconds:.1f} s",
                    file=sys.stderr,
                )
    header = ["graph", "fraction", "false", "method", "init", "RMSE % extent", "precision", "recall",
              "LM iterations", "seconds"]  # fmt: skip
    print(table(header, rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--graphs", nargs="*", default=GRAPHS, choices=GRAPHS, help="part 1 graphs")
    parser.add_argument("--outlier-graphs", nargs="*", default=["intel", "sphere2500", "parking-garage"],
                        choices=GRAPHS, help="part 2 graphs")  # fmt: skip
    parser.add_argument("--fractions", nargs="*", type=float, default=[0.1, 0.3, 0.5])
    parser.add_argument("--methods", nargs="*", default=["none", "huber", "gnc", "pcm"], choices=P.ROBUST)
    parser.add_argument("--repeats", type=int, default=3, help="part 1 timing repeats")
    parser.add_argument("--large", type=int, default=1000, help="loop closures above which a graph is large")
    parser.add_argument(
        "--lm-iterations", type=int, default=3, help="cap of plain LM / Huber on large graphs"
    )
    parser.add_argument(
        "--gnc-large-fractions", nargs="*", type=float, default=[], help="GNC on large graphs"
    )
    args = parser.parse_args()
    if not DATA.is_dir():
        sys.exit(f"the shared pose graphs are not at {DATA}")
    print(environment())
    t0 = time.perf_counter()
    if args.graphs:
        part1(args.graphs, args.repeats)
    if args.outlier_graphs and args.fractions and args.methods:
        part2(args.outlier_graphs, args.fractions, args.methods, args)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
