"""Robust optimisation of g2o pose graphs (2D and 3D) with GTSAM.

The factor graph is the file's: one ``BetweenFactorPose2``/``BetweenFactorPose3`` per edge, in file
order, plus a prior on the first (smallest) vertex that fixes the gauge.  An edge between consecutive
vertex ids is *odometry*, any other edge a *loop closure*.  Robust methods act on loop closures only;
the prior and odometry are always trusted:

- ``none``: Levenberg-Marquardt (LM) on the plain graph;
- ``huber`` / ``cauchy``: LM with that M-estimator around every loop closure's Gaussian noise model;
- ``gnc``: ``gtsam.GncLMOptimizer`` (truncated least squares), prior and odometry known inliers,
  then LM on odometry and the closures it kept;
- ``pcm``: pairwise consistency maximisation picks the closures (:func:`pcm_consistency`,
  :func:`max_clique`), then LM on odometry and them.

Errors are gtsam's, ``0.5 * sum of squared Mahalanobis residuals``.  ``Result.final_error`` is the
plain (non-robust) error of *every* edge of the input at the solution, rejected closures included;
``Result.final_error_inliers`` the same sum over the edges not judged outliers.  Both leave out the
prior, which the solution satisfies exactly (the problem is invariant to a rigid motion).
"""

from __future__ import annotations

import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.stats import chi2

ROBUST = ("none", "huber", "cauchy", "gnc", "pcm")
#: tag -> (3D, kind, number of fields after the tag)
_TAGS = {
    "VERTEX_SE2": (False, "vertex", 4),
    "EDGE_SE2": (False, "edge", 11),
    "VERTEX_SE3:QUAT": (True, "vertex", 8),
    "EDGE_SE3:QUAT": (True, "edge", 30),
}
_PRIOR_SIGMA = 1e-3


class PoseGraphError(ValueError):
    """A g2o file that cannot be used; the message names the file, the line and the problem."""


@dataclass
class PoseGraph:
    """A g2o pose graph: the gtsam objects and the same edges as plain arrays.

    Attributes
    ----------
    path : the file it was read from.
    is3d : ``Pose3`` (``*_SE3:QUAT`` tags) or ``Pose2`` (``*_SE2``) variables.
    graph : the between factors; factor ``k`` is edge ``k`` (file order).  No prior.
    initial : the file's vertex estimates (composed edges if the file has no vertex lines).
    keys : sorted vertex ids.
    edges : ``(m, 2)`` vertex ids ``(a, b)``; the measurement is ``a_T_b``.
    odometry : ``(m,)`` bool, ``|b - a| == 1``; the other edges are loop closures.
    measurements : ``(m, n, n)`` homogeneous ``a_T_b`` (``n`` = 3 in 2D, 4 in 3D).
    information : ``(m, d, d)`` in gtsam's tangent order (2D ``x, y, theta``; 3D rotation, then
        translation), as in the factors' noise models.
    """

    path: Path
    is3d: bool
    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    keys: np.ndarray
    edges: np.ndarray
    odometry: np.ndarray
    measurements: np.ndarray
    information: np.ndarray

    @property
    def dim(self) -> int:
        return 6 if self.is3d else 3

    @property
    def loop_closures(self) -> np.ndarray:
        """Indices (into ``graph`` and ``edges``) of the loop closures."""
        return np.flatnonzero(~self.odometry)


@dataclass
class Result:
    """Outcome of :func:`optimise` (errors as in the module docstring, ``seconds`` wall clock).

    ``outliers``: indices into ``PoseGraph.graph`` of the loop closures judged outliers: final GNC
    weight < 0.5 (``gnc``), outside the consistent set (``pcm``), squared Mahalanobis residual at the
    solution above the chi-square bound (``none``, ``huber``, ``cauchy``: a diagnostic only).
    ``iterations``: of the (final) LM run.  ``init``: the initialisation used.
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


# ------------------------------------------------------------------------------------ g2o files
def load_g2o(path: str | Path) -> PoseGraph:
    """Read a g2o file (``VERTEX_SE2``/``EDGE_SE2`` or ``VERTEX_SE3:QUAT``/``EDGE_SE3:QUAT``).

    The whole file is checked before ``gtsam.readG2o`` reads it.  Blank lines, ``#`` comments and
    ``FIX`` lines are ignored (a prior on the first vertex fixes the gauge instead); gtsam then reads
    a copy without them, because it silently drops every edge after such a line.  A file without
    vertex lines is accepted: its vertices are the edges' ends, and ``initial`` composes the edges
    along a spanning tree that prefers odometry.

    Raises
    ------
    PoseGraphError
        An unknown tag, a wrong number of fields, a non-numeric or non-finite value, a negative or
        duplicate vertex id, a self-loop, an edge to an undefined vertex, a zero quaternion, an
        information matrix that is not positive definite, 2D and 3D mixed, no edges, a graph in
        more than one piece.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise PoseGraphError(f"{path}: cannot read ({e})") from e

    def fail(line: int, problem: str) -> PoseGraphError:
        return PoseGraphError(f"{path}:{line}: {problem}")

    rows: dict[str, list[list[str]]] = {"vertex": [], "edge": []}
    where: dict[str, list[int]] = {"vertex": [], "edge": []}
    is3d, ignored = None, False
    for lineno, raw in enumerate(text.splitlines(), 1):
        tok = raw.split()
        if not tok or tok[0].startswith("#") or tok[0] == "FIX":
            ignored = ignored or bool(tok)
            continue
        if tok[0] not in _TAGS:
            raise fail(lineno, f"unknown tag {tok[0]!r} (known: {', '.join(_TAGS)}, FIX)")
        tag3d, kind, n = _TAGS[tok[0]]
        if len(tok) != n + 1:
            raise fail(lineno, f"{tok[0]} needs {n} fields after the tag, found {len(tok) - 1}")
        if is3d is None:
            is3d = tag3d
        elif tag3d != is3d:
            raise fail(lineno, f"{tok[0]} mixes 2D and 3D elements in one file")
        rows[kind].append(tok)
        where[kind].append(lineno)
    if not rows["edge"]:
        raise PoseGraphError(f"{path}: no edges (EDGE_SE2 or EDGE_SE3:QUAT lines)")
    vid, vval = _numbers(rows["vertex"], where["vertex"], 1, 7 if is3d else 3, fail)
    eid, evals = _numbers(rows["edge"], where["edge"], 2, 28 if is3d else 9, fail)
    vline, eline, vid = np.array(where["vertex"], int), np.array(where["edge"], int), vid[:, 0]
    for val, lines in ((vval, vline), (evals, eline)) if is3d else ():
        zero = np.linalg.norm(val[:, 3:7], axis=1) < 1e-9
        if zero.any():
            raise fail(lines[np.argmax(zero)], "zero quaternion")
    keys, first, count = np.unique(vid, return_index=True, return_counts=True)
    if (count > 1).any():
        dup = int(keys[np.argmax(count > 1)])
        raise fail(vline[np.flatnonzero(vid == dup)[1]], f"vertex {dup} is defined twice")
    if (eid[:, 0] == eid[:, 1]).any():
        k = int(np.argmax(eid[:, 0] == eid[:, 1]))
        raise fail(eline[k], f"edge from vertex {eid[k, 0]} to itself")
    if len(vid):
        undefined = ~np.isin(eid, vid)
        if undefined.any():
            k = int(np.argmax(undefined.any(axis=1)))
            raise fail(eline[k], f"edge to undefined vertex {eid[k][undefined[k]][0]}")
    else:
        keys = np.unique(eid)
    information = _information(evals[:, 7:] if is3d else evals[:, 3:], 6 if is3d else 3)
    bad = np.linalg.eigvalsh(information)[:, 0] <= 0
    if bad.any():
        raise fail(eline[np.argmax(bad)], "information matrix is not positive definite")
    ia, ib = np.searchsorted(keys, eid[:, 0]), np.searchsorted(keys, eid[:, 1])
    adjacency = coo_matrix((np.ones(len(eid)), (ia, ib)), shape=(len(keys), len(keys)))
    pieces, piece = connected_components(adjacency, directed=False)
    if pieces > 1:
        v = int(np.argmax(piece != piece[0]))
        line = vline[first[v]] if len(vid) else eline[np.argmax((ia == v) | (ib == v))]
        raise fail(line, f"vertex {keys[v]} is not connected to vertex {keys[0]} ({pieces} pieces)")

    with tempfile.TemporaryDirectory() as tmp:  # gtsam.readG2o drops edges after a comment or FIX
        source = Path(tmp) / "clean.g2o" if ignored else path
        if ignored:
            source.write_text("".join(" ".join(r) + "\n" for r in rows["vertex"] + rows["edge"]))
        graph, values = gtsam.readG2o(str(source), is3d)
    if graph.size() != len(eid):
        raise PoseGraphError(f"{path}: gtsam read {graph.size()} edges, the file has {len(eid)}")
    odometry = np.abs(eid[:, 1] - eid[:, 0]) == 1
    Z = _se3(evals[:, :3], evals[:, 3:7]) if is3d else _se2(evals[:, :3])
    pg = PoseGraph(path, is3d, graph, values, keys, eid, odometry, Z, information)
    if not len(vid):
        tree = minimum_spanning_tree(coo_matrix((np.where(odometry, 1.0, 2.0), (ia, ib)), adjacency.shape))
        order, parent = breadth_first_order(tree, 0, directed=False)
        edge_of = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(ia, ib, strict=True))}
        T = np.empty((len(keys), *Z.shape[1:]))
        T[0] = np.eye(Z.shape[-1])
        for v in order[1:].tolist():
            p = int(parent[v])
            T[v] = T[p] @ (Z[edge_of[p, v]] if (p, v) in edge_of else _inv(Z[edge_of[v, p]]))
        pg.initial = gtsam.Values()
        for k, M in zip(keys.tolist(), T, strict=True):
            pg.initial.insert(k, _pose(is3d, M))
    return pg


def _numbers(rows: list[list[str]], lines: list[int], n_ids: int, width: int, fail) -> tuple:
    """Integer ids and ``width`` floats per row of tokens; a bad token raises naming its line."""
    try:
        ids = np.array([r[1 : 1 + n_ids] for r in rows], dtype=np.int64).reshape(len(rows), n_ids)
        vals = np.array([r[1 + n_ids :] for r in rows], dtype=np.float64).reshape(len(rows), width)
    except ValueError:
        for r, line in zip(rows, lines, strict=True):
            try:
                np.array(r[1 : 1 + n_ids], dtype=np.int64), np.array(r[1 + n_ids :], dtype=np.float64)
            except ValueError as e:
                raise fail(line, f"not a number: {e}") from None
        raise
    for bad, problem in ((~np.isfinite(vals).all(1), "non-finite value"), ((ids < 0).any(1), "negative id")):
        if bad.any():
            raise fail(lines[int(np.argmax(bad))], problem)
    return ids, vals


def _information(upper: np.ndarray, d: int) -> np.ndarray:
    """Symmetric matrices from g2o's row-wise upper triangles; 3D reordered from (t, q) to (R, t)."""
    iu = np.triu_indices(d)
    info = np.zeros((len(upper), d, d))
    info[:, iu[0], iu[1]] = upper
    info[:, iu[1], iu[0]] = upper
    order = [3, 4, 5, 0, 1, 2] if d == 6 else [0, 1, 2]  # as gtsam.readG2o: no rescaling
    return info[:, order][:, :, order]


def save_g2o(path: str | Path, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
    """Write ``values`` and the between factors of ``graph`` (priors are skipped) with gtsam.writeG2o."""
    gtsam.writeG2o(graph, values, str(path))


# ---------------------------------------------------------------------------- poses as matrices
def _se2(xyt: np.ndarray) -> np.ndarray:
    c, s = np.cos(xyt[:, 2]), np.sin(xyt[:, 2])
    T = np.zeros((len(xyt), 3, 3))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, :2, 2], T[:, 2, 2] = xyt[:, :2], 1.0
    return T


def _se3(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Homogeneous matrices from translations and quaternions ``(qx, qy, qz, qw)``, normalised."""
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    T = np.zeros((len(t), 4, 4))
    T[:, 0] = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), t[:, 0]], 1)
    T[:, 1] = np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), t[:, 1]], 1)
    T[:, 2] = np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), t[:, 2]], 1)
    T[:, 3, 3] = 1.0
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    n = T.shape[-1] - 1
    out = np.zeros_like(T)
    out[..., :n, :n] = np.swapaxes(T[..., :n, :n], -1, -2)
    out[..., :n, n] = -np.einsum("...ji,...j->...i", T[..., :n, :n], T[..., :n, n])
    out[..., n, n] = 1.0
    return out


def _pose(is3d: bool, M: np.ndarray) -> gtsam.Pose2 | gtsam.Pose3:
    return gtsam.Pose3(M) if is3d else gtsam.Pose2(M[0, 2], M[1, 2], np.arctan2(M[1, 0], M[0, 0]))


def poses(values: gtsam.Values, is3d: bool) -> np.ndarray:
    """Homogeneous matrices of all poses in ``values``, in sorted key order."""
    if not is3d:
        return _se2(gtsam.utilities.extractPose2(values))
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
    estimator = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}
    between = gtsam.BetweenFactorPose3 if pg.is3d else gtsam.BetweenFactorPose2
    for k in range(len(pg.edges)) if edges is None else np.asarray(edges).tolist():
        if kernel == "none" or pg.odometry[k]:
            graph.add(pg.graph.at(k))
        else:
            gaussian = gtsam.noiseModel.Gaussian.Information(pg.information[k])
            robust = gtsam.noiseModel.Robust.Create(estimator[kernel].Create(kernel_parameter), gaussian)
            a, b = pg.edges[k].tolist()
            graph.add(between(a, b, _pose(pg.is3d, pg.measurements[k]), robust))
    return graph


def initialise(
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
        raise ValueError(f"unknown initialisation {method!r} (auto, chordal, odometry)")
    if method == "odometry":
        return pg.initial, "odometry"
    edges = np.arange(len(pg.edges)) if edges is None else np.asarray(edges)
    graph = build_graph(pg, edges[:0])
    try:
        if pg.is3d:
            for k in edges.tolist():
                graph.add(pg.graph.at(k))
            values = gtsam.InitializePose3.initialize(graph)
        else:
            sigmas = np.sqrt(np.diagonal(np.linalg.inv(pg.information[edges]), axis1=1, axis2=2))
            for k, s in zip(edges.tolist(), sigmas, strict=True):
                a, b = pg.edges[k].tolist()
                noise = gtsam.noiseModel.Diagonal.Sigmas(s)
                graph.add(gtsam.BetweenFactorPose2(a, b, _pose(False, pg.measurements[k]), noise))
            values = gtsam.lago.initialize(graph)
        if not np.isfinite(graph.error(values)):
            raise RuntimeError("non-finite poses")
    except RuntimeError as e:
        if method == "chordal":
            raise
        warnings.warn(f"{pg.path}: chordal initialisation failed ({e}); using odometry", stacklevel=2)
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


def optimise(
    pg: PoseGraph,
    robust: str = "none",
    init: str = "auto",
    *,
    probability: float = 0.99,
    kernel_parameter: float | None = None,
    max_iterations: int = 100,
    gnc_lm_iterations: int = 5,
) -> Result:
    """Optimise ``pg`` (gauge prior on its first vertex) with the robust method ``robust``.

    Parameters
    ----------
    robust : ``none``, ``huber``, ``cauchy``, ``gnc`` or ``pcm`` (see the module docstring).
    init : for :func:`initialise` over all edges; ``pcm``: over odometry and the kept closures;
        ``gnc`` with ``auto``: odometry, its known inliers.  A chordal estimate through unvetted
        closures is bent by the false ones and GNC then keeps a wrong set: with 30 % false closures,
        the precision of the rejected set is 0.29 on intel and 0.23 on parking-garage from chordal
        (lago), 1.00 on both from odometry.
    probability : of the chi-square inlier bounds (``d`` = 3 or 6 degrees of freedom): GNC's inlier
        cost thresholds, PCM's pairwise test, the residual test labelling outliers for LM methods.
    kernel_parameter : Huber/Cauchy threshold on the whitened residual norm; default the square
        root of the chi-square bound, so that inliers stay in the quadratic part.
    max_iterations : of LM (for ``gnc`` and ``pcm``: the final LM on the kept edges).
    gnc_lm_iterations : LM iterations per GNC step, each starting where the previous one stopped.
        False closures between random poses make every linear solve nearly dense, so GNC costs about
        (GNC steps, ~20-40) x this x (one dense solve).  With 30 % false closures, 5 gives on
        sphere2500 precision/recall 1.00/1.00 (3 min), on parking-garage 1.00/0.97 but 10 % of the
        extent RMSE (7 min); 1 is ~5x faster, rejects true closures on sphere2500 (precision 0.35)
        and keeps only 2 false ones on parking-garage.  Neither is uniformly better.
    """
    if robust not in ROBUST:
        raise ValueError(f"unknown robust method {robust!r} ({', '.join(ROBUST)})")
    t0 = time.perf_counter()
    bound = float(chi2.ppf(probability, pg.dim))
    odometry = np.flatnonzero(pg.odometry)
    kept = pg.loop_closures
    edges = None
    if robust == "pcm":
        kept = kept if len(kept) < 2 else kept[max_clique(pcm_consistency(pg, probability))]
        edges = np.sort(np.concatenate([odometry, kept]))
    if robust == "gnc" and init == "auto":
        initial, used = pg.initial, "odometry"
    else:
        initial, used = initialise(pg, init, edges)
    if robust == "gnc":
        lm_params = gtsam.LevenbergMarquardtParams()
        lm_params.setMaxIterations(gnc_lm_iterations)
        params = gtsam.GncLMParams(lm_params)
        params.setLossType(gtsam.GncLossType.TLS)
        params.setKnownInliers([0, *(1 + odometry).tolist()])  # factor 0 is the prior
        gnc = gtsam.GncLMOptimizer(build_graph(pg), initial, params)
        gnc.setInlierCostThresholdsAtProbability(probability)
        estimate = gnc.optimize()
        kept = np.flatnonzero((np.asarray(gnc.getWeights())[1:] >= 0.5) & ~pg.odometry)
        values, iterations = _lm(
            build_graph(pg, np.sort(np.concatenate([odometry, kept]))), estimate, max_iterations
        )
    else:
        kernel = robust if robust in ("huber", "cauchy") else "none"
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


# ----------------------------------------------------------- pairwise consistency maximisation
def pcm_consistency(pg: PoseGraph, probability: float = 0.99, block: int = 2_000_000) -> np.ndarray:
    """Symmetric boolean matrix over ``pg.loop_closures``: the pairs whose cycle is consistent.

    Closures ``i`` (``a_i -> b_i`` measuring ``Z_i``, turned so that ``a_i < b_i``) and ``j`` close the
    cycle ``Z_i``, odometry ``b_i -> b_j``, ``Z_j^-1``, odometry ``a_j -> a_i``.  With ``P`` the poses
    composed from the odometry steps, ``D = P_a Z P_b^-1`` for each closure and ``E = D_i D_j^-1``,
    the cycle seen from ``a_i`` is ``P_ai^-1 E P_ai``, with rotation angle ``theta`` and translation
    ``t``.  The pair is consistent when ``theta^2 / var_r + |t|^2 / var_t`` is below the chi-square
    bound, seen from either closure.

    Covariance approximation: each covariance (odometry step, closure) is reduced to its per-axis
    mean rotation and translation variances (trace of the block / its size); the cycle's variances
    ``var_r``, ``var_t`` are the sums over its two closures and the odometry steps between their
    ends, without transport between frames: rotation uncertainty is *not* carried into translation
    along the chain.  Measured on the shared files: every true pair of intel, CSAIL and
    parking-garage passes, and random false closures fail against nearly every true one.  But where
    the real rotation drift is large the test refuses true pairs, and the clique then drops true
    closures (clean graphs: sphere2500 keeps 1008 of 2450, torus3D 3090 of 4049, smallGrid3D 22 of
    173); use GNC there.  The full first-order propagation (adjoints) was tried and is worse: it
    lets random closures through (22 % on intel, 90 % on parking-garage) since those files' stated
    covariances are far looser than their errors, and long chains' lever arms inflate them more.
    Vectorised per block of rows, about 1 s per 10^7 pairs.
    """
    keys, n = pg.keys, pg.measurements.shape[-1] - 1
    odo = np.flatnonzero(pg.odometry)
    step = np.full(len(keys) - 1, -1)
    step[np.minimum(pg.edges[odo, 0], pg.edges[odo, 1])[::-1] - keys[0]] = odo[::-1]
    if (np.diff(keys) != 1).any() or (step < 0).any():
        raise ValueError(f"{pg.path}: PCM needs an unbroken odometry chain over consecutive ids")
    steps = pg.measurements[step]
    back = pg.edges[step, 0] > pg.edges[step, 1]
    steps[back] = _inv(steps[back])
    P = np.empty((len(keys), n + 1, n + 1))
    P[0] = np.eye(n + 1)
    for i, Z in enumerate(steps):
        P[i + 1] = P[i] @ Z

    def variances(information: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cov = np.linalg.inv(information)
        rot, tra = (slice(0, 3), slice(3, 6)) if pg.is3d else (slice(2, 3), slice(0, 2))
        return (np.trace(cov[:, rot, rot], axis1=1, axis2=2) / (rot.stop - rot.start),
                np.trace(cov[:, tra, tra], axis1=1, axis2=2) / n)  # fmt: skip

    cum_r, cum_t = (np.concatenate([[0.0], np.cumsum(v)]) for v in variances(pg.information[step]))
    loops = pg.loop_closures
    a, b = np.searchsorted(keys, pg.edges[loops, 0]), np.searchsorted(keys, pg.edges[loops, 1])
    Z = pg.measurements[loops].copy()
    flip = a > b
    Z[flip], a[flip], b[flip] = _inv(Z[flip]), b[flip], a[flip]
    var_r, var_t = variances(pg.information[loops])
    D = P[a] @ Z @ _inv(P[b])
    R, tD, p = D[:, :n, :n], D[:, :n, n], P[a][:, :n, n]
    # |t|^2 = |R_i R_j^T (p_i - t_j) + c_i|^2, expanded into products of per-closure terms
    c = tD - p
    h = np.einsum("kji,kj->ki", R, c)
    Rf, ph = R.reshape(len(R), -1), np.einsum("ki,kj->kij", p, h).reshape(len(R), -1)
    v = np.einsum("kji,kj->ki", R, tD)
    bound = chi2.ppf(probability, pg.dim)
    m = len(loops)
    ok = np.zeros((m, m), bool)
    rows = max(1, block // max(m, 1))
    for s in range(0, m, rows):
        i = slice(s, s + rows)
        theta2 = np.arccos(np.clip((Rf[i] @ Rf.T - (1 if pg.is3d else 0)) / 2, -1.0, 1.0)) ** 2
        t2 = ((p[i] ** 2).sum(1) + (c[i] ** 2).sum(1))[:, None] + (tD**2).sum(1)[None] - 2 * p[i] @ tD.T
        t2 += 2 * (ph[i] @ Rf.T - h[i] @ v.T)
        vr = var_r[i, None] + var_r[None] + np.abs(cum_r[b[i], None] - cum_r[b][None])
        vr += np.abs(cum_r[a[i], None] - cum_r[a][None])
        vt = var_t[i, None] + var_t[None] + np.abs(cum_t[b[i], None] - cum_t[b][None])
        vt += np.abs(cum_t[a[i], None] - cum_t[a][None])
        ok[i] = theta2 / vr + np.maximum(t2, 0.0) / vt < bound
    ok &= ok.T
    np.fill_diagonal(ok, False)
    return ok


def max_clique(adjacent: np.ndarray) -> np.ndarray:
    """A large clique of a symmetric boolean adjacency matrix (sorted vertex indices).

    Greedy peeling, not the exact maximum: while two remaining vertices are not adjacent, drop the
    vertex with the most non-neighbours among the remaining ones.  False closures conflict with
    most true ones and go first.  O(n^2) for n vertices.
    """
    conflict = ~adjacent
    np.fill_diagonal(conflict, False)
    alive = np.ones(len(adjacent), bool)
    count = conflict.sum(axis=1)
    while len(count) and count.max() > 0:
        v = int(np.argmax(count))
        alive[v] = False
        count -= conflict[v]
        count[v] = -1
    return np.flatnonzero(alive)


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
        Z = _se3(np.zeros((count, 3)), rng.normal(size=(count, 4)))
    else:
        Z = _se2(np.column_stack([np.zeros((count, 2)), rng.uniform(-np.pi, np.pi, count)]))
    Ta = T[np.searchsorted(pg.keys, edges[:, 0])]
    target = rng.uniform(T[:, :n, n].min(axis=0), T[:, :n, n].max(axis=0), size=(count, n))
    Z[:, :n, n] = np.einsum("kji,kj->ki", Ta[:, :n, :n], target - Ta[:, :n, n])
    donors = pg.loop_closures if len(pg.loop_closures) else np.arange(len(pg.edges))
    info = pg.information[rng.choice(donors, size=count)]
    graph = gtsam.NonlinearFactorGraph(pg.graph)
    between = gtsam.BetweenFactorPose3 if pg.is3d else gtsam.BetweenFactorPose2
    for (a, b), M, I in zip(edges.tolist(), Z, info, strict=True):
        graph.add(between(a, b, _pose(pg.is3d, M), gtsam.noiseModel.Gaussian.Information(I)))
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
