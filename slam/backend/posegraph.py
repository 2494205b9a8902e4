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
- ``pcm``: pairwise consistency maximization seeds the closures (:func:`pcm_consistency`: by
  default each covariance's per-axis variances summed along the cycle, or with
  ``pcm_propagation="adjoint"`` every covariance propagated to first order; :func:`max_clique`);
  from a start over odometry and the seed, the set then grows to every closure that fits the
  optimum (and, while it holds fewer than half the closures, to those whose innovation fits) and
  loses those whose leave-one-out innovation is too large
  (:func:`slam.backend.consensus.consensus`), all with one noise model for every closure, the
  median closure's (:func:`slam.backend.consensus.common_closure_noise`); LM on odometry and the
  set with each closure's own;
- ``auto``: one of the above by the graph (:func:`choose_robust`; ``pcm`` where it applies).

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
from slam.backend.consensus import common_closure_noise, consensus, restart
from slam.backend.g2o import (
    PoseGraph,
    PoseGraphError,
    build_graph,
    gtsam_pose,
    levenberg_marquardt,
    load_g2o,
    poses,
    residual_chi2,
    save_g2o,
    se2_matrices,
    se3_matrices,
)
from slam.backend.innovation import SPARSE_COVARIANCE_MAX
from slam.backend.pcm import max_clique, pcm_consistency, unsupported
from slam.backend.robust import (
    KERNELS,
    M_ESTIMATORS,
    chi2_bound,
    gnc_optimizer,
)

__all__ = [
    "ROBUST",
    "PoseGraph",
    "PoseGraphError",
    "Result",
    "build_graph",
    "choose_robust",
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
#: the most loop closures ``robust="auto"`` gives to PCM: its m x m boolean matrix stays under 2 GiB
PCM_MAX_CLOSURES = 46_000


@dataclass
class Result:
    """Outcome of :func:`optimize` (errors as in the module docstring, ``seconds`` wall clock).

    ``robust``: the method used; ``choice``: with ``robust="auto"``, why it was chosen
    (:func:`choose_robust`).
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
    choice: str = ""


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
            # LAGO's default spanning tree is the odometry path, which must then be unbroken
            values = gtsam.lago.initialize(graph, _unbroken_odometry(pg))
        if not np.isfinite(graph.error(values)):
            raise RuntimeError("non-finite poses")
    except RuntimeError as e:
        if method == "chordal":
            raise
        warnings.warn(f"{pg.path}: chordal initialization failed ({e}); using odometry", stacklevel=2)
        return pg.initial, "odometry"
    return values, "chordal" if pg.is3d else "lago"


def _unbroken_odometry(pg: PoseGraph) -> bool:
    """Whether consecutive ids are all joined by odometry (a file of two sessions may lack a step)."""
    return bool(pg.odometry_chain[-1] == 0)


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
    pcm_outlier_ratio: float | None = 5.0,
    pcm_admit: bool | None = None,
    pcm_propagation: str = "per-axis",
    pcm_closure_noise: str = "common",
) -> Result:
    """Optimize ``pg`` (gauge prior on its first vertex) with the robust method ``robust``.

    Parameters
    ----------
    robust : ``none``, ``huber``, ``cauchy``, ``gnc``, ``pcm`` or ``auto`` (see the module
        docstring; ``auto``: :func:`choose_robust`).
    init : for :func:`initialize` over all edges; ``pcm``: over odometry and the clique's closures,
        and once more over the consensus's first settled set (the restart of
        :func:`~slam.backend.consensus.consensus`);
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
    pcm_suspects, pcm_outlier_ratio, pcm_admit :
        closures left out together for the exact test of a pruning round of ``pcm`` (twice as many
        after a round that refuted all of them), the relative rejection rule of that test, and
        whether closures outside may join by their innovation (see
        :func:`slam.backend.consensus.consensus`). ``pcm_admit=None`` admits by innovation where the
        closures are decided on the common noise (a false closure is then as tight as a true one, so
        its innovation refutes it) and the graph's marginals come from one sparse factorization (at
        most :data:`~slam.backend.innovation.SPARSE_COVARIANCE_MAX` unknowns; on larger graphs the
        innovations cost a Bayes-tree query per 50 closures, about 1 s on torus3D, and the consensus
        probes the closures outside instead).
    pcm_propagation : the pairwise test's covariance (:func:`pcm_consistency`): ``per-axis`` or
        ``adjoint`` (the full first-order propagation; the seed then goes through the start gate
        of :func:`~slam.backend.consensus.consensus`, as it was measured).
    pcm_closure_noise : what ``pcm`` decides the closures with: ``common``, one noise model for
        all closures, the median closure's (:func:`~slam.backend.consensus.common_closure_noise`),
        or ``own``, each closure's stated one; the final optimization uses each closure's own.
    """
    if robust not in ROBUST:
        raise ValueError(f"unknown robust method {robust!r} ({', '.join(ROBUST)})")
    t0 = time.perf_counter()
    choice = ""
    if robust == "auto":
        robust, choice = choose_robust(pg)
    bound = chi2_bound(probability, pg.dim)
    odometry = np.flatnonzero(pg.odometry)
    kept = pg.loop_closures
    edges = None
    decide = pg
    if robust == "pcm":
        if pcm_closure_noise not in ("common", "own"):
            raise ValueError(f"unknown pcm_closure_noise {pcm_closure_noise!r} (common, own)")
        decide = common_closure_noise(pg) if pcm_closure_noise == "common" else pg
        unsupported_closures = kept[:0]
        if len(kept) > 1:
            consistent = pcm_consistency(decide, probability, propagation=pcm_propagation)
            unsupported_closures = kept[unsupported(decide, consistent)]
            kept = kept[max_clique(consistent)]
            del consistent  # m^2 bytes: 257 MB on city10000 with 50 % false closures
        edges = np.sort(np.concatenate([odometry, kept]))
    if robust == "gnc" and init == "auto":
        initial, used = pg.initial, "odometry"
    else:
        initial, used = initialize(decide, init, edges)
    if robust == "gnc":
        known = [0, *(1 + odometry).tolist()]  # factor 0 is the prior
        gnc = gnc_optimizer(
            build_graph(pg), initial, known, probability=probability, lm_iterations=gnc_lm_iterations
        )
        estimate = gnc.optimize()
        kept = np.flatnonzero((np.asarray(gnc.getWeights())[1:] >= 0.5) & ~pg.odometry)
        values, iterations = levenberg_marquardt(
            build_graph(pg, np.sort(np.concatenate([odometry, kept]))), estimate, max_iterations
        )
    elif robust == "pcm":
        if pcm_admit is None:
            pcm_admit = pcm_closure_noise == "common" and len(pg.keys) * pg.dim <= SPARSE_COVARIANCE_MAX
        kept, values, iterations = consensus(
            decide, kept, initial, bound, max_iterations, pcm_suspects, pcm_outlier_ratio, pcm_admit,
            gate_start=pcm_propagation == "adjoint", excluded=unsupported_closures,
            reinitialize=lambda closures: initialize(decide, init, np.union1d(odometry, closures))[0],
        )  # fmt: skip
        final_edges = np.sort(np.concatenate([odometry, kept]))
        final = build_graph(pg, final_edges)
        if decide is not pg:  # the kept closures with their own covariances
            values, more = levenberg_marquardt(final, values, max_iterations)
            iterations += more
        # the map the consensus grew is one start for the kept set; the start its plain optimization
        # would take is another, and where the graph is loose LM stops far apart from the two at
        # nearly the same cost (ais2klinik, the true closures exactly: 4.7 % of the extent apart,
        # costs 86.46 and 86.41): the lower one is the answer
        values, more, _ = restart(final, values, lambda: initialize(pg, init, final_edges)[0], max_iterations)
        iterations += more
    else:
        kernel = robust if robust in M_ESTIMATORS else "none"
        k = np.sqrt(bound) if kernel_parameter is None else kernel_parameter
        values, iterations = levenberg_marquardt(build_graph(pg, edges, kernel, k), initial, max_iterations)
    r2 = residual_chi2(pg, values)
    if robust in ("gnc", "pcm"):
        outliers = np.setdiff1d(pg.loop_closures, kept)
    else:
        outliers = np.flatnonzero((r2 > bound) & ~pg.odometry)
    inlier = np.ones(len(r2), bool)
    inlier[outliers] = False
    return Result(
        values, pg.graph.error(initial), pg.graph.error(values), 0.5 * float(r2[inlier].sum()),
        iterations, time.perf_counter() - t0, used, outliers, robust, choice,
    )  # fmt: skip


def choose_robust(pg: PoseGraph) -> tuple[str, str]:
    """The method ``robust="auto"`` takes for ``pg``, and why, in words.

    ``pcm`` wherever it applies, an odometry chain broken into sessions joined only by closures
    included (ais2klinik with 10/30/50 % false closures, three seeds each: the clean optimum in 8
    of the 9 cases, 6.75 % of the extent in the ninth, every true closure kept; GNC bent it by 9.3 %
    at 30 %, keeping 14 false closures).  Its consistency matrix holds a byte per pair of closures,
    so beyond :data:`PCM_MAX_CLOSURES` (2 GiB) ``gnc`` takes over; ``none`` without loop closures.
    PCM is the choice because it met "within 1 % of the extent" on the shared graphs with false
    closures of the files' own information where GNC did not, and at a fraction of GNC's time
    (figures: ``docs/benchmarks.md`` section 5, ``docs/results/robust.md``).
    """
    closures = len(pg.loop_closures)
    if closures == 0:
        return "none", "no loop closures"
    if closures > PCM_MAX_CLOSURES:
        return "gnc", f"{closures} loop closures: PCM's pairwise matrix would exceed 2 GiB"
    sessions = int(pg.odometry_chain[-1]) + 1
    chains = f" in {sessions} sessions" if sessions > 1 else ""
    return "pcm", f"{closures} loop closures on {int(pg.odometry.sum())} odometry steps{chains}"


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
    values, iterations = levenberg_marquardt(build_graph(pg, edges), initial, max_iterations)
    r2 = residual_chi2(pg, values)
    outliers = pg.loop_closures[:0] if edges is None else np.setdiff1d(pg.loop_closures, edges)
    inlier = np.ones(len(r2), bool)
    inlier[outliers] = False
    return Result(
        values, pg.graph.error(initial), pg.graph.error(values), 0.5 * float(r2[inlier].sum()),
        iterations, time.perf_counter() - t0, init, outliers, "none" if edges is None else "given",
    )  # fmt: skip


# ----------------------------------------------------------------------------------- evaluation
def inject_outliers(
    pg: PoseGraph, fraction: float, seed: int = 0, information: str = "file"
) -> tuple[PoseGraph, np.ndarray]:
    """``pg`` plus ``round(fraction * number of loop closures)`` false loop closures.

    Each joins two random vertices that are not consecutive (nor already joined).  Its rotation is
    uniform (uniform unit quaternion; uniform angle in 2D); its translation points from the first
    vertex to a point uniform in the bounding box of ``pg.initial``'s positions.  Its information
    matrix is that of a random loop closure of the file (``information="file"``) or the identity
    (``"unit"``, the recipe of the robust back ends' papers: GNC, Yang et al. 2020; riSAM, McGann
    et al. 2022).  Reproducible for a seed.  Returns the new graph (the file's edges first,
    unchanged) and the indices of the false closures.
    """
    if information not in ("file", "unit"):
        raise ValueError(f"unknown information {information!r} (file, unit)")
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
    if information == "unit":
        info = np.broadcast_to(np.eye(pg.dim), info.shape).copy()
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
