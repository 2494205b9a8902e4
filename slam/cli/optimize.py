"""``slam optimize IN.g2o --out OUT.g2o``: any 2D or 3D g2o pose graph, robustly if asked.

Only gtsam and numpy are imported (slam.backend.posegraph, .g2o, .pcm and .robust need no more), so
that the process costs little more than a bare gtsam script: benchmarks/speed/bench_cli.py measures
both."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from slam.cli._common import add_logging_options, writable_file
from slam.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    opt = sub.add_parser("optimize", help="optimize a g2o pose graph (2D or 3D), robustly if asked")
    opt.add_argument("input", help="g2o file (VERTEX_SE2/EDGE_SE2 or VERTEX_SE3:QUAT/EDGE_SE3:QUAT)")
    opt.add_argument("--out", required=True, help="g2o file to write: the kept edges at the optimum")
    opt.add_argument(
        "--robust",
        default="none",
        choices=["none", "huber", "cauchy", "gnc", "pcm", "auto"],
        help="treatment of loop closures (default: none; auto: picked by the graph, pcm where it "
        "applies, and said in robust_choice)",
    )
    opt.add_argument(
        "--init",
        default="auto",
        choices=["auto", "chordal", "odometry"],
        help="initial estimate (default: auto = chordal, falling back to odometry)",
    )
    opt.add_argument(
        "--certify",
        action="store_true",
        help="check global optimality (SE-Sync's certificate: the optimum refined in SE-Sync's cost, "
        "the smallest eigenvalue of its certificate matrix)",
    )
    opt.add_argument(
        "--escape",
        default="none",
        choices=["none", "shonan", "chordal"],
        help="with --certify, where the optimum is not certified: start again from gtsam's Shonan "
        "rotation averaging (3D) or chordal relaxation, optimize, certify again (default: none, report)",
    )
    opt.add_argument(
        "--strict",
        action="store_true",
        help="refuse information matrices that are not positive definite (default: repaired, with a warning)",
    )
    opt.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    add_logging_options(opt)
    opt.set_defaults(func=cmd_optimize)


def cmd_optimize(args: argparse.Namespace) -> int:
    import numpy as np

    from slam.backend import posegraph
    from slam.backend.g2o import RepairedInformationWarning

    if args.escape != "none" and not args.certify:
        raise UsageError("--escape needs --certify")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RepairedInformationWarning)
            pg = posegraph.load_g2o(args.input, strict=args.strict)
    except posegraph.PoseGraphError as exc:
        raise UsageError(str(exc)) from exc
    for w in caught:  # once, in the command's own voice, not Python's "file:line: UserWarning:"
        if issubclass(w.category, RepairedInformationWarning):
            print(f"slam optimize: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    out = writable_file(Path(args.out))
    result = posegraph.optimize(pg, robust=args.robust, init=args.init)
    kept = np.setdiff1d(np.arange(len(pg.edges)), result.outliers) if len(result.outliers) else None
    certificate = None
    if args.certify:
        # SE-Sync's problem is Gaussian: every edge, except those GNC or PCM left out of the graph
        # (the residual test of the others is only a diagnostic)
        certified_edges = kept if result.robust in ("gnc", "pcm") else None
        certificate, result = _certify(pg, result, certified_edges, args.escape)
        kept = np.setdiff1d(np.arange(len(pg.edges)), result.outliers) if len(result.outliers) else None
    graph = posegraph.build_graph(pg, kept)  # None: every edge, the gtsam graph as it was read
    posegraph.save_g2o(out, graph, result.values)
    summary = {
        "input": args.input,
        "output": str(out),
        "dimension": "3d" if pg.is3d else "2d",
        "poses": int(pg.initial.size()),
        "edges": len(pg.edges),
        "loop_closures": int((~pg.odometry).sum()),
        "robust": result.robust,
        **({"robust_choice": f"auto: {result.robust}, {result.choice}"} if result.choice else {}),
        "init": result.init,
        "initial_error": result.initial_error,
        "final_error": result.final_error,
        "final_error_inliers": result.final_error_inliers,
        "iterations": result.iterations,
        "seconds": result.seconds,
        "outliers_rejected": len(result.outliers),
    }
    if len(pg.repaired):
        summary["information_repaired"] = len(pg.repaired)
    if certificate is not None:
        summary.update(certificate)
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:{max(20, len(key) + 1)}s}{value}")
    return 0


def _certify(pg, result, kept, escape: str):
    """The certificate's JSON figures (:mod:`slam.backend.certify`) of ``result``, and the result to
    write: where not certified and an ``escape`` is given, gtsam's optimum from the escape's start."""
    import numpy as np

    from slam.backend import certify

    cert = certify.certify_values(pg, result.values, kept)
    if cert.certified:
        return cert.summary(), result
    # far from a critical point the dual bound is below zero: nothing to say then
    has_bound = np.isfinite(cert.lower_bound) and cert.lower_bound > 0
    bound = f", the global optimum at least {cert.lower_bound:.6g}" if has_bound else ""
    hint = "; --escape shonan or chordal starts again" if escape == "none" else ""
    print(
        f"slam optimize: not certified: lambda_min {cert.lambda_min:.3g} < 0, a local minimum or not "
        f"converged (SE-Sync's cost {cert.sesync_objective:.6g}{bound}){hint}",
        file=sys.stderr,
    )
    if escape == "none":
        return cert.summary(), result
    if escape == "shonan" and not pg.is3d:
        raise UsageError("--escape shonan: 3D graphs only (2D: --escape chordal)")
    escaped, again = certify.escape(pg, escape, kept)
    if kept is None:  # the residual test of the outliers, at the new optimum
        from slam.backend.posegraph import residual_chi2
        from slam.backend.robust import chi2_bound

        bound = chi2_bound(0.99, pg.dim)
        result.outliers = np.flatnonzero((residual_chi2(pg, again.values) > bound) & ~pg.odometry)
    again.outliers, again.robust = result.outliers, result.robust
    again.initial_error, again.seconds = result.initial_error, result.seconds + again.seconds
    before = {f"{k}_before_escape": v for k, v in cert.summary().items() if k != "escape"}
    figures = {**escaped.summary(), **before}
    return figures, again
