"""Robust loop closures on every shared pose graph, with false closures injected (issue 27's sweep).

For every g2o file in ``../shared/data/pose-graphs`` (or ``--graphs``), every fraction and every
injection seed: ``inject_outliers(pg, fraction, seed, information)`` (random pairs of poses,
random relative poses; ``--information unit``, the default, gives them unit information as the
robust back ends' papers do, ``file`` a random true closure's), then ``optimize(robust=method)``
for each ``--methods``.  Reported per case: position RMSE against the clean optimum (rigid
alignment) in % of the map's extent, precision and recall of the rejected closures against the
injected ones, recall of the true closures (kept / true), seconds, and the ratio to the clean
optimization (``optimize(pg)`` of the file without injection, ``robust="none"``, timed right
before and right after each case, the median of the runs that fit in 1 s each time, at least one:
the VM's speed moves by 1.3-1.9x within minutes, and a clean time taken once per graph moved
city10000's ratios by 1.8x between two sweeps of the same code).  A summary gives, per graph and
method, the worst case over fractions and seeds against issue 27's criteria (RMSE <= 1 %,
true-closure recall >= 0.95, time <= 20x clean).

    python benchmarks/studies/bench_robust.py [--graphs intel ...] [--fractions 0.1 0.3 0.5]
        [--seeds 0 1 2] [--methods auto] [--information unit] [--pcm-propagation per-axis]
        [--blas-threads 1] [--out rows.jsonl]

Run alone: the ratios are times, and two processes on 2 cores disturb each other.  The default
sweep (8 graphs x 3 fractions x 3 seeds, ``auto``) takes about 10 minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import numpy as np
from _common import SHARED_DATA, environment, median, table
from threadpoolctl import threadpool_info, threadpool_limits

from slam.backend import posegraph as P

DATA = SHARED_DATA / "pose-graphs"


def clean_reference(pg: P.PoseGraph, repeats: int, budget_s: float = 2.0) -> tuple[P.Result, float]:
    """The clean optimum and the median seconds of ``optimize(pg)``, over at least ``repeats`` runs
    and as many more as fit in ``budget_s`` (a 0.02 s optimization's median of three moved by 2x
    between runs, and every ratio with it)."""
    seconds, result = [], None
    while len(seconds) < repeats or (sum(seconds) < budget_s and len(seconds) < 200):
        t0 = time.perf_counter()
        result = P.optimize(pg)
        seconds.append(time.perf_counter() - t0)
    return result, median(seconds)


def case(pg, clean, name, fraction, seed, method, information, propagation) -> dict:
    dirty, injected = P.inject_outliers(pg, fraction, seed=seed, information=information)
    before = clean_reference(pg, 1, budget_s=1.0)[1]
    t0 = time.perf_counter()
    result = P.optimize(dirty, robust=method, pcm_propagation=propagation)
    seconds = time.perf_counter() - t0
    clean_s = 0.5 * (before + clean_reference(pg, 1, budget_s=1.0)[1])
    rejected = np.asarray(result.outliers)
    caught = np.isin(rejected, injected).sum()
    true_total = len(pg.loop_closures)
    extent = P.map_extent(clean.values, pg.is3d)
    return {
        "graph": name, "fraction": fraction, "seed": seed, "method": method, "chose": result.robust,
        "propagation": propagation,
        "false": len(injected),
        "rmse_pct": 100 * P.position_rmse(result.values, clean.values, pg.is3d) / extent,
        "precision": float(caught / len(rejected)) if len(rejected) else 1.0,
        "recall": float(caught / len(injected)) if len(injected) else 1.0,
        "true_recall": float((true_total - (len(rejected) - caught)) / true_total) if true_total else 1.0,
        "seconds": seconds, "clean_seconds": clean_s, "ratio": seconds / clean_s,
    }  # fmt: skip


def summary(rows: list[dict]) -> str:
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["graph"], r["method"]), []).append(r)
    out = []
    for (graph, method), rs in groups.items():
        worst_rmse = max(r["rmse_pct"] for r in rs)
        worst_recall = min(r["true_recall"] for r in rs)
        worst_ratio = max(r["ratio"] for r in rs)
        met = worst_rmse <= 1.0 and worst_recall >= 0.95 and worst_ratio <= 20.0
        out.append([
            graph, method, len(rs), f"{worst_rmse:.3g}", f"{min(r['precision'] for r in rs):.3f}",
            f"{min(r['recall'] for r in rs):.3f}", f"{worst_recall:.3f}",
            f"{median([r['clean_seconds'] for r in rs]):.2f}",
            f"{max(r['seconds'] for r in rs):.2f}", f"{worst_ratio:.1f}", "yes" if met else "no",
        ])  # fmt: skip
    header = ["graph", "method", "cases", "max RMSE %", "min precision", "min recall",
              "min true recall", "clean s", "max s", "max ratio", "meets"]  # fmt: skip
    return table(header, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--graphs", nargs="+", help="names in ../shared/data/pose-graphs (default all)")
    parser.add_argument("--fractions", nargs="+", type=float, default=[0.1, 0.3, 0.5])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--methods", nargs="+", default=["auto"], choices=P.ROBUST)
    parser.add_argument("--information", default="unit", choices=["unit", "file"])
    parser.add_argument("--pcm-propagation", default="per-axis", choices=["per-axis", "adjoint"])
    parser.add_argument(
        "--repeats", type=int, default=3, help="clean runs for the reference map, at least (more in 2 s)"
    )
    parser.add_argument(
        "--blas-threads", type=int, default=1, help="1 as `slam optimize` runs (0: the library's default)"
    )
    parser.add_argument("--out", type=Path, help="write every case as a JSON line")
    parser.add_argument("--from", dest="from_", type=Path, help="only summarize an --out file")
    args = parser.parse_args()
    if args.from_:
        print(summary([json.loads(line) for line in args.from_.read_text().splitlines() if line]))
        return
    warnings.filterwarnings("ignore", module="slam")
    if args.blas_threads:  # the dense marginals of small graphs are BLAS calls: threads change their time
        # scipy's own OpenBLAS: loaded first, or the limit misses it
        import scipy.linalg
        import scipy.sparse.linalg  # noqa: F401

        threadpool_limits(args.blas_threads, "blas")
    print(environment())
    libraries = (f"{i['filepath'].split('/')[-1]} {i['num_threads']}" for i in threadpool_info())
    print("BLAS threads: " + ", ".join(libraries))
    names = args.graphs or sorted(p.stem for p in DATA.glob("*.g2o"))
    rows = []
    sink = args.out.open("w") if args.out else None
    header = ["graph", "frac", "seed", "method", "chose", "false", "RMSE %", "precision", "recall",
              "true recall", "s", "x clean"]  # fmt: skip
    for name in names:
        pg = P.load_g2o(DATA / f"{name}.g2o")
        # warm: numba's cached kernel, gtsam's first calls
        P.optimize(pg, robust=args.methods[0], pcm_propagation=args.pcm_propagation)
        clean, _ = clean_reference(pg, args.repeats)
        for fraction in args.fractions:
            for seed in args.seeds:
                for method in args.methods:
                    r = case(
                        pg, clean, name, fraction, seed, method, args.information,
                        args.pcm_propagation,
                    )  # fmt: skip
                    rows.append(r)
                    if sink:
                        sink.write(json.dumps(r) + "\n")
                        sink.flush()
                    print(table(header, [[
                        name, fraction, seed, method, r["chose"], r["false"], f"{r['rmse_pct']:.3g}",
                        f"{r['precision']:.3f}", f"{r['recall']:.3f}", f"{r['true_recall']:.3f}",
                        f"{r['seconds']:.2f}", f"{r['ratio']:.1f}",
                    ]]).splitlines()[-1], flush=True)  # fmt: skip
    print()
    print(summary(rows))


if __name__ == "__main__":
    main()
