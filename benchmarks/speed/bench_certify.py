"""SE-Sync's certificate of global optimality against the optimization it certifies, per graph.

For each shared pose graph: gtsam's optimum (``slam.backend.posegraph.optimize``, chordal or LAGO
start, as ``slam optimize``), then ``slam.backend.certify.certify_values``: the optimum refined in
SE-Sync's cost (Newton steps) and the certificate proper (the certificate matrix, the inertia of
``S + eta I``, ``lambda_min`` by shift-invert Lanczos).  Times are medians of ``--repeats`` runs in
this process, the two parts of the certificate reported apart; the objective is compared with
SE-Sync's published optimum (Rosen et al., IJRR 2019, Tables 1-2).  Then torus3D from odometry,
gtsam's local minimum: its certificate, and the two escapes (``chordal``, ``shonan``) certified
again.

    python benchmarks/speed/bench_certify.py [--repeats 3] [--graphs intel ...] [--no-escape]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

from _common import SHARED_DATA, environment, median, table

GRAPHS = ["intel", "CSAIL", "sphere2500", "parking-garage", "torus3D", "smallGrid3D"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure (median)")
    parser.add_argument("--graphs", nargs="+", default=GRAPHS, choices=GRAPHS)
    parser.add_argument("--no-escape", action="store_true", help="skip torus3D from odometry")
    args = parser.parse_args()
    from threadpoolctl import threadpool_limits

    from slam.backend import certify as C
    from slam.backend import posegraph as P

    print(environment())
    print("one BLAS thread (as the slam command)\n")
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):
        for name in args.graphs:
            pg = P.load_g2o(SHARED_DATA / "pose-graphs" / f"{name}.g2o")
            opt, refine, cert_s, cert = [], [], [], None
            for _ in range(args.repeats):
                result = P.optimize(pg)
                opt.append(result.seconds)
                cert = C.certify_values(pg, result.values)
                refine.append(cert.refine_seconds)
                cert_s.append(cert.seconds - cert.refine_seconds)
            published = C.PUBLISHED_OPTIMA.get(name)
            rel = "" if published is None else f"{(cert.sesync_objective - published) / published:+.2e}"
            shown = "-" if published is None else f"{published:.4g}"
            o, r, c = median(opt), median(refine), median(cert_s)
            rows.append([name, len(pg.keys), f"{cert.sesync_objective:.6g}", shown, rel,
                         f"{cert.lambda_min:.1e}", cert.certified, cert.refine_iterations, f"{o:.3f}",
                         f"{r:.3f}", f"{c:.3f}", f"{c / o:.2f}", f"{(r + c) / o:.2f}"])  # fmt: skip
            print(rows[-1], flush=True)
        print()
        print(table(["graph", "poses", "f ours", "f* published", "rel. error", "lambda_min", "certified",
                     "refine steps", "optimize s", "refine s", "certificate s", "cert / opt",
                     "(refine + cert) / opt"], rows))  # fmt: skip
        if args.no_escape or "torus3D" not in args.graphs:
            return
        pg = P.load_g2o(SHARED_DATA / "pose-graphs" / "torus3D.g2o")
        t0 = time.perf_counter()
        local = P.optimize(pg, init="odometry")
        seconds = time.perf_counter() - t0
        print(f"\ntorus3D from odometry: gtsam error {local.final_error:.6g} in {seconds:.1f} s")
        R, t = C.split_poses(P.poses(local.values, True))
        problem = C.sesync_problem(pg)
        escapes = []
        for steps in (0, 10):
            cert = C.certify(problem, R, t, refine_iterations=steps)
            escapes.append([f"odometry, {steps} refine steps", f"{cert.sesync_objective:.6g}",
                            f"{cert.lambda_min:.3g}", cert.certified, f"{cert.lower_bound:.6g}",
                            f"{cert.seconds:.1f}"])  # fmt: skip
            print(escapes[-1], flush=True)
        for method in C.ESCAPES:
            cert, result = C.escape(pg, method)
            escapes.append([f"escape {method}", f"{cert.sesync_objective:.6g}", f"{cert.lambda_min:.3g}",
                            cert.certified, f"{cert.lower_bound:.6g}", f"{cert.seconds:.1f}"])  # fmt: skip
            print(escapes[-1], f"gtsam error {result.final_error:.6g}", flush=True)
        print()
        print(table(["torus3D candidate", "f (SE-Sync)", "lambda_min", "certified", "lower bound on f*",
                     "seconds"], escapes))  # fmt: skip


if __name__ == "__main__":
    main()
