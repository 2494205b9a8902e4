"""Robust optimization of g2o pose graphs (2D and 3D) with GTSAM.

The factor graph is the file's: one ``BetweenFactorPose2``/``BetweenFactorPose3`` per edge, in file
order, plus a prior on the first (smallest) vertex that fixes the gauge.  An edge between consecutive
vertex ids is *odometry*, any other edge a *loop closure*.  Robust methods act on loop closures only;
the prior and odometry are always trusted.  The noise models, GNC's parameters and the chi-square
bounds are :mod:`slam.backend.robust`'s, which a run's graph uses too:

- ``none``: Levenberg-Marquardt (LM) on the plain graph;
- ``huber`` / ``cauchy``: LM with that M-estimator around every loop closure's Gaussian noise model;
- ``gnc``: ``gtsam.GncLMOptimizer`` (truncated least squares), prior and odometry known inliers,
  then LM on odometry and the closures it kept;
- ``pcm``: pairwise consistency maximization seeds the closures (:func:`pcm_consistency`,
  :func:`max_clique`); the set then grows to every closure that fits the optimum and loses those
  whose leave-one-out residual is too large (:func:`_consensus`); LM on odometry and the set.

Errors are gtsam's, ``0.5 * sum of squared Mahalanobis residuals``.  ``Result.final_error`` is the
plain (non-robust) error of *every* edge of the input at the solution, rejected closures included;
``Result.final_error_inliers`` the same sum over the edges not judged outliers.  Both leave out the
prior, which the solution satisfies exactly (the problem is invariant to a rigid motion).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import gtsam
import numpy as np

from geometry.compat import renamed_attributes
from slam.backend.g2o import (
    PoseGraph,
    PoseGraphError,
    gtsam_pose,
    load_g2o,
    save_g2o,
    se2_matrices,
    se3_matrices,
)
from slam.backend.pcm import max_clique, pcm_consistency
from slam.backend.robust import (
    KERNELS,
    M_ESTIMATORS,
    chi2_bound,
    gnc_optimizer,
    linearized_with_marginal,
    noise_model,
)

__all__ = [
    "ROBUST",
    "PoseGraph",
    "PoseGraphError",
    "Result",
    "build_graph",
    "initialize",
    "inject_outliers",
    "load_g2o",
    "map_extent",
    "max_clique",
    "optimize",
    "optimize_from",
    "pcm_consistency",
    "poses",
    "position_rmse",
    "residual_chi2",
    "save_g2o",
]  # fmt: skip

ROBUST = KERNELS  # slam.backend.robust: the names runs use too
_PRIOR_SIGMA = 1e-3


@dataclass
class Result:
    """Outcome of :func:`optimize` (errors as in the module docstring, ``seconds`` wall clock).

    ``outliers``: indices into ``PoseGraph.graph`` of the loop closures judged outliers: final GNC
    weight < 0.5 (``gnc``), outside the consistent set (``pcm``), squared Mahalanobis residual at the
    solution above the chi-square bound (``none``, ``huber``, ``cauchy``: a diagnostic only).
    ``iterations``: of the (final) LM run.  ``init``: the initialization used.
    """

    values: gtsam.Values
    initial_error: float
    final_error: float
    final_error_inliers: float
    iterations: int
    seconds: float
    init: str
    outliers: np.ndarray
    robust: str


# ---------------------------------------------------------------------------- poses as matrices
def poses(values: gtsam.Values, is3d: bool) -> np.ndarray:
    """Homogeneous matrices of all poses in ``values``, in sorted key order."""
    if not is3d:
        return se2_matrices(gtsam.utilities.extractPose2(values))
    rows = gtsam.utilities.extractPose3(values)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rows[:, :9].reshape(-1, 3, 3), rows[:, 9:]
    return T


# --------------------------------------------------------------------------------- factor graph
def build_graph(
    pg: PoseGraph, edges: np.ndarray | None = None, kernel: str = "none", kernel_parameter: float = 1.0
) -> gtsam.NonlinearFactorGraph:
    """The gauge prior (factor 0: first vertex at its ``pg.initial`` pose), then edges ``edges``.

    ``edges`` defaults to all, in file order.  ``kernel`` ``huber`` or ``cauchy`` wraps the loop
    closures' Gaussian noise models in that M-estimator (threshold ``kernel_parameter`` on the
    whitened residual norm).
    """
    graph, k0 = gtsam.NonlinearFactorGraph(), int(pg.keys[0])
    noise = gtsam.noiseModel.Isotropic.Sigma(pg.dim, _PRIOR_SIGMA)
    if pg.is3d:
        graph.add(gtsam.PriorFactorPose3(k0, pg.initial.atPose3(k0), noise))
    else:
        graph.add(gtsam.PriorFactorPose2(k0, pg.initial.atPose2(k0), noise))
    if edges is None and kernel == "none":
        graph.push_back(pg.graph)
        return graph
    between = gtsam.BetweenFactorPose3 if pg.is3d else gtsam.BetweenFactorPose2
    for k in range(len(pg.edges)) if edges is None else np.asarray(edges).tolist():
        if kernel == "none" or pg.odometry[k]:
            graph.add(pg.graph.at(k))
        else:
            gaussian = gtsam.noiseModel.Gaussian.Information(pg.information[k])
            robust = noise_model(kernel, kernel_parameter, gaussian)
            a, b = pg.edges[k].tolist()
            graph.add(between(a, b, gtsam_pose(pg.is3d, pg.measurements[k]), robust))
    return graph


def initialize(
    pg: PoseGraph, method: str = "auto", edges: np.ndarray | None = None
) -> tuple[gtsam.Values, str]:
    """Initial estimate from the prior and the edges ``edges`` (default all); and the method used.

    ``chordal``: in 3D ``gtsam.InitializePose3.initialize`` (chordal relaxation for the rotations,
    then a Gauss-Newton step on the poses); in 2D ``gtsam.lago.initialize``, which takes diagonal
    noise models only, so it gets each covariance's marginal sigmas.  ``odometry``: ``pg.initial``.
    ``auto``: chordal, or odometry (with a warning) if gtsam fails or returns non-finite poses.
    ``used`` is ``chordal`` (3D), ``lago`` (2D) or ``odometry``.
    """
    if method not in ("auto", "chordal", "odometry"):
        raise ValueError(f"unknown initialization {method!r} (auto, chordal, odometry)")
    if method == "odometry":
        return pg.initial, "odometry"
    edges = np.arange(len(pg.edges)) if edges is None else np.asarray(edges)
    graph = build_graph(pg, edges[:0])
    try:
        if pg.is3d:
            if len(edges) == len(pg.edges):
                graph.push_back(pg.graph)
            else:
                for k in edges.tolist():
                    graph.add(pg.graph.at(k))
            values = gtsam.InitializePose3.initialize(graph)
        else:
            sigmas = np.sqrt(np.diagonal(np.linalg.inv(pg.information[edges]), axis1=1, axis2=2))
            for k, s in zip(edges.tolist(), sigmas, strict=True):
                a, b = pg.edges[k].tolist()
                noise = gtsam.noiseModel.Diagonal.Sigmas(s)
                graph.add(gtsam.BetweenFactorPose2(a, b, pg.graph.at(k).measured(), noise))
            values = gtsam.lago.initialize(graph)
        if not np.isfinite(graph.error(values)):
            raise RuntimeError("non-finite poses")
    except RuntimeError as e:
        if method == "chordal":
            raise
        warnings.warn(f"{pg.path}: chordal initialization failed ({e}); using odometry", stacklevel=2)
        return pg.initial, "odometry"
    return values, "chordal" if pg.is3d else "lago"


def residual_chi2(pg: PoseGraph, values: gtsam.Values) -> np.ndarray:
    """Squared Mahalanobis residual of every edge at ``values`` (twice its gtsam error)."""
    return 2.0 * np.array([pg.graph.at(k).error(values) for k in range(pg.graph.size())])


def _lm(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, iterations: int) -> tuple[gtsam.Values, int]:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    return optimizer.optimize(), optimizer.iterations()


def optimize(
    pg: PoseGraph,
    robust: str = "none",
    init: str = "auto",
    *,
    probability: float = 0.99,
    kernel_parameter: float | None = None,
    max_iterations: int = 100,
    gnc_lm_iterations: int = 5,
    pcm_suspects: int = 3,
    pcm_outlier_ratio: float = 5.0,
    pcm_admit: bool = False,
) -> Result:
    """Optimize ``pg`` (gauge prior on its first vertex) with the robust method ``robust``.

    Parameters
    ----------
    robust : ``none``, ``huber``, ``cauchy``, ``gnc`` or ``pcm`` (see the module docstring).
    init : for :func:`initialize` over all edges; ``pcm``: over odometry and the clique's closures;
        ``gnc`` with ``auto``: odometry, its known inliers.  A chordal estimate through unvetted
        closures is bent by the false ones, and GNC then keeps a wrong set: started from odometry
        it does not (figures: ``docs/benchmarks.md`` section 5).
    probability : of the chi-square inlier bounds (``d`` = 3 or 6 degrees of freedom): GNC's inlier
        cost thresholds, PCM's pairwise test, the residual test labelling outliers for LM methods.
    kernel_parameter : Huber/Cauchy threshold on the whitened residual norm; default the square
        root of the chi-square bound, so that inliers stay in the quadratic part.
    max_iterations : of LM (for ``gnc`` and ``pcm``: the final LM on the kept edges).
    gnc_lm_iterations : LM iterations per GNC step, each starting where the previous one stopped.
        False closures between random poses make every linear solve nearly dense, so GNC costs about
        (GNC steps) x this x (one dense solve): fewer iterations are proportionally faster.  The
        value also changes which closures GNC keeps, for the better on some graphs and the worse
        on others; no value is uniformly better (figures: ``docs/benchmarks.md`` section 5).
    pcm_suspects, pcm_outlier_ratio, pcm_admit : closures given the exact leave-one-out test per
        pruning round of ``pcm``, the relative rejection rule of that test, and whether closures
        may join by their innovation (see :func:`_consensus`).
    """
    if robust not in ROBUST:
        raise ValueError(f"unknown robust method {robust!r} ({', '.join(ROBUST)})")
    t0 = time.perf_counter()
    bound = chi2_bound(probability, pg.dim)
    odometry = np.flatnonzero(pg.odometry)
    kept = pg.loop_closures
    edges = None
    if robust == "pcm":
        kept = kept if len(kept) < 2 else kept[max_clique(pcm_consistency(pg, probability))]
        edges = np.sort(np.concatenate([odometry, kept]))
    if robust == "gnc" and init == "auto":
        initial, used = pg.initial, "odometry"
    else:
        initial, used = initialize(pg, init, edges)
    if robust == "gnc":
        known = [0, *(1 + odometry).tolist()]  # factor 0 is the prior
        gnc = gnc_optimizer(
            build_graph(pg), initial, known, probability=probability, lm_iterations=gnc_lm_iterations
        )
        estimate = gnc.optimize()
        kept = np.flatnonzero((np.asarray(gnc.getWeights())[1:] >= 0.5) & ~pg.odometry)
        values, iterations = _lm(
            build_graph(pg, np.sort(np.concatenate([odometry, kept]))), estimate, max_iterations
        )
    elif robust == "pcm":
        kept, values, iterations = _consensus(
            pg, kept, initial, bound, max_iterations, pcm_suspects, pcm_outlier_ratio, pcm_admit
        )
    else:
        kernel = robust if robust in M_ESTIMATORS else "none"
        k = np.sqrt(bound) if kernel_parameter is None else kernel_parameter
        values, iterations = _lm(build_graph(pg, edges, kernel, k), initial, max_iterations)
    r2 = residual_chi2(pg, values)
    if robust in ("gnc", "pcm"):
        outliers = np.setdiff1d(pg.loop_closures, kept)
    else:
        outliers = np.flatnonzero((r2 > bound) & ~pg.odometry)
    inlier = np.ones(len(r2), bool)
    inlier[outliers] = False
    return Result(
        values, pg.graph.error(initial), pg.graph.error(values), 0.5 * float(r2[inlier].sum()),
        iterations, time.perf_counter() - t0, used, outliers, robust,
    )  # fmt: skip


def optimize_from(
    pg: PoseGraph,
    initial: gtsam.Values,
    edges: np.ndarray | None = None,
    init: str = "given",
    max_iterations: int = 100,
) -> Result:
    """Levenberg-Marquardt on the gauge prior and edges ``edges`` (default all) from ``initial``,
    e.g. an escape's start (:func:`slam.backend.certify.escape`); the loop closures left out are
    the outliers, as the robust method that chose ``edges`` judged them.  ``init`` names the start."""
    t0 = time.perf_counter()
    values, iterations = _lm(build_graph(pg, edges), initial, max_iterations)
    r2 = residual_chi2(pg, values)
    outliers = pg.loop_closures[:0] if edges is None else np.setdiff1d(pg.loop_closures, edges)
    inlier = np.ones(len(r2), bool)
    inlier[outliers] = False
    return Result(
        values, pg.graph.error(initial), pg.graph.error(values), 0.5 * float(r2[inlier].sum()),
        iterations, time.perf_counter() - t0, init, outliers, "none" if edges is None else "given",
    )  # fmt: skip


def _consensus(
    pg: PoseGraph,
    seed: np.ndarray,
    values: gtsam.Values,
    bound: float,
    max_iterations: int,
    suspects: int,
    outlier_ratio: float,
    admit: bool,
) -> tuple[np.ndarray, gtsam.Values, int]:
    """The closures that agree with the optimum they produce, grown from the PCM clique ``seed``.

    Grow: optimize odometry and the kept closures, then keep exactly the closures (any, not only
    the seed's) whose squared Mahalanobis residual is within ``bound`` there; repeat until the set
    stops changing.  Where the pairwise test refused many true pairs the clique leaves many true
    closures out and the map off; each round brings back those that fit, and the map they
    straighten lets more fit in the next.  Where the kept closures leave the map loose,
    residuals are large for true closures too; with ``admit``, the closures outside whose
    *innovation* (below) is within the bound, and within ``outlier_ratio`` times the largest kept
    residual, then join (:func:`_admissible`) and the growth goes on.  Off by default: it rescues
    graphs whose clique is too small to hold the map together, but on files whose covariances are
    loose a random false closure's innovation is small too, and admission lets some in (figures:
    ``docs/benchmarks.md`` section 5).

    Prune: a false closure that joined bends the map until it fits.  Its *innovation* tells: the
    closure's squared Mahalanobis distance from the optimum without it, under the closure's
    covariance plus that of the prediction (the joint marginal of its two poses), as an EKF gates a
    measurement.  The ``suspects`` kept closures of largest linearized deleted residual (see
    :func:`_suspects`) get this exact test, a re-optimization without each; a suspect is dropped for
    good when its innovation exceeds ``bound``, or ``outlier_ratio`` times the largest residual of
    the other kept closures at that optimum (with at least 10 of them).  The second test is for
    files whose covariances are far looser than their errors: there a false closure can pass the
    clique and bend the map while its innovation stays far within the chi-square bound, yet it is
    still many times the residuals of the true closures at the optimum without it (figures:
    ``docs/benchmarks.md`` section 5).  Then the growth resumes; it stops when no suspect fails.
    """
    odometry, loops = np.flatnonzero(pg.odometry), pg.loop_closures
    banned = np.zeros(len(pg.edges), bool)
    admitted = np.zeros(len(pg.edges), bool)  # by innovation: only the leave-one-out test drops them
    kept, iterations = np.asarray(seed), 0
    for _ in range(4 * len(loops) + 10):
        graph = build_graph(pg, np.sort(np.concatenate([odometry, kept])))
        values, n = _lm(graph, values, max_iterations)
        iterations += n
        r2 = residual_chi2(pg, values)
        grown = loops[((r2[loops] < bound) | admitted[loops]) & ~banned[loops]]
        if not np.array_equal(grown, kept):
            kept = grown
            continue
        outside = loops[~banned[loops] & ~np.isin(loops, kept)]
        # The relative bound of the pruning below: on files with loose covariances a random
        # closure's innovation is small too, within the chi-square bound, though far above the
        # true closures' residuals.
        ceiling = min(bound, outlier_ratio * r2[kept].max()) if len(kept) >= 10 else bound
        joining = _admissible(pg, graph, values, outside, r2, ceiling) if admit else outside[:0]
        if len(joining):
            admitted[joining] = True
            kept = np.union1d(kept, joining)
            continue
        dropped = False
        for c in _suspects(pg, graph, values, kept, r2, suspects):
            without = kept[kept != c]
            rest = build_graph(pg, np.sort(np.concatenate([odometry, without])))
            alone, n = _lm(rest, values, max_iterations)
            iterations += n
            innovation = float(_innovations(pg, rest, alone, np.array([c]), +1.0)[0])
            others = [2.0 * pg.graph.at(k).error(alone) for k in without.tolist()]
            relative = len(others) >= 10 and innovation > outlier_ratio * max(others)
            if innovation > bound or relative:
                banned[c], kept, values, dropped = True, without, alone, True
        if not dropped:
            break
    return kept, values, iterations


def _admissible(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    outside: np.ndarray,
    r2: np.ndarray,
    bound: float,
    screen: int = 200,
) -> np.ndarray:
    """Of the ``screen`` closures of ``outside`` with the smallest residual, those whose innovation
    at ``values`` (the optimum of ``graph``) is within ``bound``.

    Where the kept closures leave part of the map loose, a true closure's residual there is large
    but so is the uncertainty of its prediction: its residual can be far above the bound, even
    above those of random false closures, while its innovation is within the bound.
    """
    if not len(outside):
        return outside
    candidates = outside[np.argsort(r2[outside], kind="stable")[:screen]]
    return np.sort(candidates[_innovations(pg, graph, values, candidates, +1.0) < bound])


def _linearized(
    pg: PoseGraph, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, edges: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whitened Jacobians ``A`` (k, d, 2d), residuals ``e`` (k, d) of ``edges`` at ``values``, and
    the joint marginal covariances ``S`` (k, 2d, 2d) of their two poses under ``graph`` (``values``
    its optimum), blocks in each factor's key order.

    ``gtsam.Marginals`` answers each joint marginal from the Bayes tree of one factorization of
    ``graph``, which is why it is used: a sparse LU of the information matrix solving for the
    same columns was slower.
    """
    d = pg.dim
    marginals = gtsam.Marginals(graph, values)
    A = np.empty((len(edges), d, 2 * d))
    e = np.empty((len(edges), d))
    S = np.empty((len(edges), 2 * d, 2 * d))
    for i, k in enumerate(edges.tolist()):
        A[i], e[i], S[i] = linearized_with_marginal(pg.graph.at(k), values, marginals)
    return A, e, S


def _innovations(
    pg: PoseGraph, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, edges: np.ndarray, sign: float
) -> np.ndarray:
    """``e^T (I + sign * A S A^T)^-1 e`` for ``edges`` (see :func:`_linearized`).

    ``sign`` +1: the innovation of an edge that is not in ``graph``; -1: the linearized deleted
    residual of an edge that is.
    """
    if not len(edges):
        return np.zeros(0)
    A, e, S = _linearized(pg, graph, values, edges)
    M = np.eye(pg.dim) + sign * A @ S @ np.swapaxes(A, 1, 2)
    return np.einsum("ki,ki->k", e, np.linalg.solve(M, e[..., None])[..., 0])


def _suspects(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    kept: np.ndarray,
    r2: np.ndarray,
    count: int,
    screen: int = 100,
) -> np.ndarray:
    """Of the ``screen`` closures of ``kept`` with the largest residual (``r2``: every edge's
    squared residual at ``values``), the ``count`` with the largest linearized deleted residual.

    For a closure with whitened residual ``e`` and whitened Jacobian ``A`` on its two poses, whose
    joint marginal covariance is ``S``, the residual it would have at the optimum without it is, to
    first order, ``e^T (I - A S A^T)^-1 e``: a closure that alone holds two parts of the map
    together (leverage ``A S A^T`` near 1) absorbs its own error.  A false closure the clique kept
    can therefore rank low by residual and first by deleted residual: hence a wide screen by
    residual, then the ranking by deleted residual.
    """
    if count <= 0 or not len(kept):
        return kept[:0]
    kept = kept[np.argsort(-r2[kept], kind="stable")[:screen]]
    return kept[np.argsort(-_innovations(pg, graph, values, kept, -1.0), kind="stable")[:count]]


# ----------------------------------------------------------------------------------- evaluation
def inject_outliers(pg: PoseGraph, fraction: float, seed: int = 0) -> tuple[PoseGraph, np.ndarray]:
    """``pg`` plus ``round(fraction * number of loop closures)`` false loop closures.

    Each joins two random vertices that are not consecutive (nor already joined).  Its rotation is
    uniform (uniform unit quaternion; uniform angle in 2D); its translation points from the first
    vertex to a point uniform in the bounding box of ``pg.initial``'s positions; its information
    matrix is that of a random loop closure of the file.  Reproducible for a seed.  Returns the new
    graph (the file's edges first, unchanged) and the indices of the false closures.
    """
    rng = np.random.default_rng(seed)
    count = round(fraction * len(pg.loop_closures))
    T = poses(pg.initial, pg.is3d)
    n = T.shape[-1] - 1
    taken = {(min(a, b), max(a, b)) for a, b in pg.edges.tolist()}
    pairs: list[tuple[int, int]] = []
    while len(pairs) < count:
        a, b = rng.choice(pg.keys, size=2).tolist()
        if abs(a - b) > 1 and (min(a, b), max(a, b)) not in taken:
            taken.add((min(a, b), max(a, b)))
            pairs.append((a, b))
    edges = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    if pg.is3d:
        Z = se3_matrices(np.zeros((count, 3)), rng.normal(size=(count, 4)))
    else:
        Z = se2_matrices(np.column_stack([np.zeros((count, 2)), rng.uniform(-np.pi, np.pi, count)]))
    Ta = T[np.searchsorted(pg.keys, edges[:, 0])]
    target = rng.uniform(T[:, :n, n].min(axis=0), T[:, :n, n].max(axis=0), size=(count, n))
    Z[:, :n, n] = np.einsum("kji,kj->ki", Ta[:, :n, :n], target - Ta[:, :n, n])
    donors = pg.loop_closures if len(pg.loop_closures) else np.arange(len(pg.edges))
    info = pg.information[rng.choice(donors, size=count)]
    graph = gtsam.NonlinearFactorGraph(pg.graph)
    between = gtsam.BetweenFactorPose3 if pg.is3d else gtsam.BetweenFactorPose2
    for (a, b), M, I in zip(edges.tolist(), Z, info, strict=True):
        graph.add(between(a, b, gtsam_pose(pg.is3d, M), gtsam.noiseModel.Gaussian.Information(I)))
    out = PoseGraph(
        pg.path, pg.is3d, graph, pg.initial, pg.keys, np.vstack([pg.edges, edges]),
        np.concatenate([pg.odometry, np.zeros(count, bool)]),
        np.concatenate([pg.measurements, Z]), np.concatenate([pg.information, info]),
    )  # fmt: skip
    return out, np.arange(len(pg.edges), len(out.edges))


def map_extent(values: gtsam.Values, is3d: bool) -> float:
    """Diagonal of the bounding box of the positions in ``values``."""
    p = poses(values, is3d)[:, :-1, -1]
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def position_rmse(values: gtsam.Values, reference: gtsam.Values, is3d: bool) -> float:
    """RMSE of positions after the rigid alignment (Kabsch, no scale) of ``values`` onto ``reference``."""
    p, r = poses(values, is3d)[:, :-1, -1], poses(reference, is3d)[:, :-1, -1]
    p, r = p - p.mean(axis=0), r - r.mean(axis=0)
    U, _, Vt = np.linalg.svd(p.T @ r)
    S = np.eye(len(U))
    S[-1, -1] = np.sign(np.linalg.det(U @ Vt))
    return float(np.sqrt(np.mean(np.sum((p @ (U @ S @ Vt) - r) ** 2, axis=1))))


# names before the spellings were unified, for outside scripts
__getattr__ = renamed_attributes(__name__, {"optimise": "optimize", "initialise": "initialize"})
