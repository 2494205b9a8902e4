"""Pairwise consistency maximization (PCM) of loop closures, for g2o graphs and for runs.

PCM (Mangelson et al., "Pairwise Consistent Measurement Set Maximization for Robust Multi-robot
Map Merging", ICRA 2018): two loop closures are consistent when the cycle they close with the
odometry between their ends is the identity within its uncertainty; true closures agree with one
another, false ones with almost nothing, so a large clique of the consistency graph holds the true
ones.  :func:`pcm_consistency` is the pairwise test on a g2o :class:`~slam.backend.g2o.PoseGraph`,
:func:`max_clique` the clique, :func:`unsupported` the closures no testable pair supports,
:func:`clique_and_unsupported` both on a run's factors (``GraphConfig.robust_kernel = "pcm"``).
:func:`adjoint_consistency` is the test with the cycle's full first-order covariance
(:func:`pairwise_consistent`, its loop compiled in :mod:`slam.backend.pcm_kernel`), for graphs
with breaks in their odometry too; not the default (see its docstring).

The clique is only a seed where rotation drift is large: a test with 99 % bounds refuses some true
pairs, and a clique must drop one closure of every refused pair (figures: ``docs/benchmarks.md``
section 5).
``slam optimize --robust pcm`` therefore grows the set from the optimum of the clique and prunes
what joined wrongly (:func:`slam.backend.posegraph.optimize`); a run re-admits the closures whose
innovation fits its optimum (never those no pair supports) and keeps its outlier gate
(:func:`slam.backend.graph.optimize`).  Pure numpy here, but for the compiled loops of both
pairwise tests (:mod:`slam.backend.pcm_kernel`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from geometry.se3 import invert_rigid
from slam.backend.robust import chi2_bound

if TYPE_CHECKING:
    from slam.backend.g2o import PoseGraph
    from slam.types import Factor


def pcm_consistency(
    pg: PoseGraph, probability: float = 0.99, block: int = 2_000_000, propagation: str = "per-axis"
) -> np.ndarray:
    """Symmetric boolean matrix over ``pg.loop_closures``: the pairs whose cycle is consistent.

    ``propagation="adjoint"``: the cycle's full first-order covariance instead
    (:func:`adjoint_consistency`); the default, ``"per-axis"``, is the test below.

    Closures ``i`` (``a_i -> b_i`` measuring ``Z_i``, turned so that ``a_i < b_i``) and ``j`` close the
    cycle ``Z_i``, odometry ``b_i -> b_j``, ``Z_j^-1``, odometry ``a_j -> a_i``.  With ``P`` the poses
    composed from the odometry steps, ``D = P_a Z P_b^-1`` for each closure and ``E = D_i D_j^-1``,
    the cycle seen from ``a_i`` is ``P_ai^-1 E P_ai``, with rotation angle ``theta`` and translation
    ``t``.  The pair is consistent when ``theta^2 / var_r + |t|^2 / var_t`` is below the chi-square
    bound (``probability``, ``pg.dim`` degrees of freedom), seen from either closure.

    Covariance approximation: each covariance (odometry step, closure) is reduced to its per-axis
    mean rotation and translation variances (trace of the block / its size); the cycle's variances
    ``var_r``, ``var_t`` are the sums over its two closures and the odometry steps between their
    ends, without transport between frames: rotation uncertainty is *not* carried into translation
    along the chain.  Where rotation drift is small, true pairs pass and random false closures fail
    against nearly every true one; where it is large, the translation the drift induces is not in
    ``var_t`` and the test refuses true pairs, which the growth in
    :func:`slam.backend.posegraph.optimize` recovers (figures: ``docs/benchmarks.md`` section 5).
    The full first-order propagation (adjoints) is not used: it lets random closures through on
    files whose stated covariances are far looser than their errors, and long chains' lever arms
    inflate it more.
    Where the odometry breaks (a file of sessions joined only by closures: no edge between two
    consecutive ids), a pair whose cycle would cross the break is not one cycle and passes, as in
    :func:`adjoint_consistency`.
    The pairs are evaluated by a compiled loop (:func:`slam.backend.pcm_kernel.per_axis_consistency`)
    that allocates nothing per pair; ``block``, the rows' batch of the numpy version it replaced,
    has no effect and is accepted so that calls passing it still work.
    """
    if propagation == "adjoint":
        return adjoint_consistency(pg, probability)
    if propagation != "per-axis":
        raise ValueError(f"unknown propagation {propagation!r} (per-axis, adjoint)")
    keys = pg.keys
    if (np.diff(keys) != 1).any():
        raise ValueError(f"{pg.path}: PCM needs consecutive vertex ids (the odometry between them)")
    steps, edge, _ = _odometry_steps(pg)
    cov = np.zeros((len(steps), pg.dim, pg.dim))  # no variance where the chain breaks
    cov[edge >= 0] = np.linalg.inv(pg.information[edge[edge >= 0]])
    loops = pg.loop_closures
    a, b = np.searchsorted(keys, pg.edges[loops, 0]), np.searchsorted(keys, pg.edges[loops, 1])
    return _pairwise(
        _compose(steps), _variances(cov), a, b, pg.measurements[loops],
        _variances(np.linalg.inv(pg.information[loops])), chi2_bound(probability, pg.dim),
        pg.odometry_chain,
    )  # fmt: skip


def consistent_closures(
    factors: Sequence[Factor],
    bound: float,
    kinds: tuple[str, ...] = ("loop", "relocalization"),
    block: int = 2_000_000,
) -> list[int]:
    """PCM on a run's factors: the indices (into ``factors``) of the active closures (``kinds``) in
    the largest consistent set (:func:`max_clique` of the pairwise test of :func:`pcm_consistency`
    with the chi-square ``bound``): the first answer of :func:`clique_and_unsupported`.  ``block``
    has no effect (as in :func:`pcm_consistency`)."""
    return clique_and_unsupported(factors, bound, kinds)[0]


def clique_and_unsupported(
    factors: Sequence[Factor], bound: float, kinds: tuple[str, ...] = ("loop", "relocalization")
) -> tuple[list[int], list[int]]:
    """PCM on a run's factors: the indices (into ``factors``) of the active closures (``kinds``) in
    the largest consistent set, and of those no testable pair supports (:func:`unsupported`), from
    one pairwise test with the chi-square ``bound``.

    ``Factor.keys`` are keyframe indices; the odometry factors between consecutive keys make the
    chains (one per session: a joined session has no odometry to the previous one).  A pair whose
    cycle would cross between chains differently (a closure inside one session and a
    relocalization, two closures between different pairs of sessions) cannot be tested and counts
    as consistent.  Measurements are ``a_T_b`` (4x4), covariances 6x6 in gtsam's Pose3 tangent
    order, as :class:`slam.types.Factor` holds them.
    """
    closures = [k for k, f in enumerate(factors) if f.active and f.kind in kinds]
    if len(closures) < 2:
        return closures, []
    n = 1 + max(key for f in factors for key in f.keys)
    steps, step_cov = np.tile(np.eye(4), (n - 1, 1, 1)), np.zeros((n - 1, 6, 6))
    linked = np.zeros(n - 1, bool)
    for f in factors:
        if f.kind == "odometry" and f.active and abs(f.keys[1] - f.keys[0]) == 1:
            lo = min(f.keys)
            steps[lo] = f.measurement if f.keys[0] < f.keys[1] else invert_rigid(f.measurement)
            step_cov[lo], linked[lo] = f.covariance, True
    chain = np.concatenate([[0], np.cumsum(~linked)])
    a = np.array([factors[k].keys[0] for k in closures])
    b = np.array([factors[k].keys[1] for k in closures])
    Z = np.stack([factors[k].measurement for k in closures])
    cov = np.stack([factors[k].covariance for k in closures])
    ok = _pairwise(_compose(steps), _variances(step_cov), a, b, Z, _variances(cov), bound, chain)
    refuted = unsupported_in_chains(np.stack([chain[a], chain[b]], axis=1), ok)
    return [closures[i] for i in max_clique(ok).tolist()], [closures[i] for i in refuted.tolist()]


def _odometry_steps(pg: PoseGraph) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The odometry from each vertex to the next (``keys`` order): the step, the identity where
    the chain breaks (no edge between two consecutive ids: sessions joined only by closures); the
    edge that measures it, -1 where none (the first of several); and whether that edge runs
    backwards, its measurement inverted into the step."""
    odo = np.flatnonzero(pg.odometry)
    edge = np.full(len(pg.keys) - 1, -1)
    edge[np.searchsorted(pg.keys, pg.edges[odo].min(axis=1))[::-1]] = odo[::-1]
    measured = edge >= 0
    steps = np.tile(np.eye(pg.measurements.shape[-1]), (len(edge), 1, 1))
    steps[measured] = pg.measurements[edge[measured]]
    backward = measured & (pg.edges[edge, 0] > pg.edges[edge, 1])
    steps[backward] = invert_rigid(steps[backward])
    return steps, edge, backward


def _compose(steps: np.ndarray) -> np.ndarray:
    """Poses ``P`` (n, k, k) from ``n - 1`` odometry steps: ``P_0 = I``, ``P_i+1 = P_i steps_i``."""
    P = np.empty((len(steps) + 1, *steps.shape[1:]))
    P[0] = np.eye(steps.shape[-1])
    for i, Z in enumerate(steps):
        P[i + 1] = P[i] @ Z
    return P


def _variances(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis mean rotation and translation variances of covariances in gtsam's tangent order
    (3D ``(d, 6, 6)``: rotation, translation; 2D ``(d, 3, 3)``: x, y, theta)."""
    rot, tra = (slice(0, 3), slice(3, 6)) if cov.shape[-1] == 6 else (slice(2, 3), slice(0, 2))
    return (np.trace(cov[:, rot, rot], axis1=1, axis2=2) / (rot.stop - rot.start),
            np.trace(cov[:, tra, tra], axis1=1, axis2=2) / (tra.stop - tra.start))  # fmt: skip


def _pairwise(
    P: np.ndarray,
    step_var: tuple[np.ndarray, np.ndarray],
    a: np.ndarray,
    b: np.ndarray,
    Z: np.ndarray,
    loop_var: tuple[np.ndarray, np.ndarray],
    bound: float,
    chain: np.ndarray | None = None,
) -> np.ndarray:
    """The pairwise test of :func:`pcm_consistency` over closures ``a -> b`` (indices into the
    odometry poses ``P``) measuring ``Z``; ``step_var``, ``loop_var``: the rotation and translation
    variances of the odometry steps and of the closures.  ``chain``: the odometry chain of every
    pose, when there are several (a pair not closing one cycle over two chains passes).  The
    pairs are evaluated by :func:`slam.backend.pcm_kernel.per_axis_consistency` (compiled: a
    city-sized graph has 1e8 of them)."""
    from slam.backend.pcm_kernel import per_axis_consistency

    n = P.shape[-1] - 1
    cum_r, cum_t = (np.concatenate([[0.0], np.cumsum(v)]) for v in step_var)
    a, b, Z = np.asarray(a).copy(), np.asarray(b).copy(), Z.copy()
    flip = a > b
    Z[flip], a[flip], b[flip] = invert_rigid(Z[flip]), b[flip], a[flip]
    D = P[a] @ Z @ invert_rigid(P[b])
    chain = np.zeros(len(P), np.int64) if chain is None else np.asarray(chain, np.int64)
    m = len(a)
    ok = np.zeros((m, m), bool)
    if m >= 2:
        per_axis_consistency(
            np.ascontiguousarray(D[:, :n, :n]), np.ascontiguousarray(D[:, :n, n]),
            np.ascontiguousarray(P[a][:, :n, n]), np.asarray(loop_var[0], float),
            np.asarray(loop_var[1], float), cum_r, cum_t, a.astype(np.int64), b.astype(np.int64),
            chain[a], chain[b], float(bound), ok,
        )  # fmt: skip
    return ok


def adjoint_consistency(pg: PoseGraph, probability: float = 0.99) -> np.ndarray:
    """:func:`pcm_consistency` with the cycle's covariance propagated to first order from every
    covariance of the graph (:func:`pairwise_consistent` at the chi-square bound of
    ``probability``, ``pg.dim`` degrees of freedom).

    Not the default: every shared file states covariances far looser than its errors, and a false
    closure with a loose covariance of its own (unit information) then passes against most true
    ones; the per-axis test refuses more of them (figures: ``docs/results/robust.md``).

    The odometry is the edges between consecutive ids; where a step is missing (a file of two
    sessions joined only by closures) the chain breaks, and pairs whose cycle would cross the
    break count as consistent.
    """
    keys = pg.keys
    steps, edge, backward = _odometry_steps(pg)
    linked = edge >= 0
    step_cov = np.zeros((len(steps), pg.dim, pg.dim))
    step_cov[linked] = np.linalg.inv(pg.information[edge[linked]])
    step_cov[backward] = _inverse_covariance(pg.measurements[edge[backward]], step_cov[backward])
    loops = pg.loop_closures
    a, b = np.searchsorted(keys, pg.edges[loops, 0]), np.searchsorted(keys, pg.edges[loops, 1])
    return pairwise_consistent(
        steps, step_cov, linked, a, b, pg.measurements[loops], np.linalg.inv(pg.information[loops]),
        chi2_bound(probability, pg.dim),
    )  # fmt: skip


def pairwise_consistent(
    steps: np.ndarray,
    step_cov: np.ndarray,
    linked: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    Z: np.ndarray,
    loop_cov: np.ndarray,
    bound: float,
) -> np.ndarray:
    """The pairwise test: symmetric boolean (m, m), ``True`` where two closures' cycle is consistent.

    Parameters
    ----------
    steps, step_cov : the odometry from pose ``k`` to ``k + 1`` (n - 1 homogeneous matrices, 3x3
        in 2D, 4x4 in 3D) and its covariance in gtsam's tangent order (2D ``x, y, theta``; 3D
        ``omega, t``), for the right perturbation ``Z Exp(xi)``.
    linked : which steps are measured; an unmeasured one breaks the chain.
    a, b : the closures' ends (pose indices); ``Z``, ``loop_cov``: their measurements ``a_T_b`` and
        covariances.
    bound : on the squared Mahalanobis distance of the cycle.

    Notes
    -----
    With ``P`` the poses composed from the steps, a closure ``a -> b`` (turned so that ``a < b``)
    implies the world correction ``D = P_a Z P_b^-1``; two closures agree when ``E = D_i D_j^-1``
    is the identity.  That is the cycle ``Z_i``, odometry ``b_i -> b_j``, ``Z_j^-1``, odometry
    ``a_j -> a_i``, seen from the world frame.  To first order (with ``D`` and ``E`` near the
    identity), a step's perturbation ``xi_k`` moves every later pose by ``Ad(P_k+1) xi_k`` on the
    left, and a closure's by ``Ad(P_a Z) zeta``; the steps inside one closure's span and not the
    other's enter the cycle once, those inside both cancel.  With the prefix sums
    ``Q[k] = sum_{l < k} Ad(P_l+1) Cov_l Ad(P_l+1)^T``, the cycle's covariance is::

        S = (Q[b_i] - Q[a_i]) + (Q[b_j] - Q[a_j]) - 2 (Q[min b] - Q[max a])^+ + W_i + W_j

    with ``W = Ad(P_a Z) Cov_Z Ad(P_a Z)^T`` and ``(.)^+`` the overlap of the two spans if any.
    The test is ``log(E)^T S^-1 log(E) < bound``, a Mahalanobis distance, hence the same in every
    frame: the world frame (moved to the poses' centroid, which keeps the lever arms short) lets
    ``Q`` be summed once, so a pair costs one small solve.  Pairs whose cycle would cross a break
    of the chain pass.
    """
    from slam.backend.pcm_kernel import pairwise_statistics

    n = steps.shape[-1] - 1
    m = len(a)
    consistent = np.zeros((m, m), bool)
    if m < 2:
        return consistent
    a, b, Z, loop_cov = np.asarray(a).copy(), np.asarray(b).copy(), Z.copy(), loop_cov.copy()
    flip = a > b
    loop_cov[flip] = _inverse_covariance(Z[flip], loop_cov[flip])
    Z[flip], a[flip], b[flip] = invert_rigid(Z[flip]), b[flip], a[flip]
    P = _compose(steps)
    P[:, :n, n] -= P[:, :n, n].mean(axis=0)
    Ad = _adjoint(P[1:])
    Q = np.zeros((len(P), *step_cov.shape[1:]))
    np.cumsum(Ad @ step_cov @ np.swapaxes(Ad, 1, 2), axis=0, out=Q[1:])
    Pa = P[a] @ Z
    D = Pa @ invert_rigid(P[b])
    Ad = _adjoint(Pa)
    U = Q[b] - Q[a] + Ad @ loop_cov @ np.swapaxes(Ad, 1, 2)
    chain = np.concatenate([[0], np.cumsum(~np.asarray(linked, bool))])
    pairwise_statistics(
        np.ascontiguousarray(D[:, :n, :n]), np.ascontiguousarray(D[:, :n, n]), U, Q,
        a.astype(np.int64), b.astype(np.int64), chain[a], chain[b], float(bound), consistent,
    )  # fmt: skip
    return consistent


def _adjoint(T: np.ndarray) -> np.ndarray:
    """gtsam's adjoint maps of poses ``T`` (k, 3, 3) or (k, 4, 4): ``T Exp(xi) = Exp(Ad xi) T``."""
    n = T.shape[-1] - 1
    R, t = T[:, :n, :n], T[:, :n, n]
    if n == 2:
        Ad = np.zeros((len(T), 3, 3))
        Ad[:, :2, :2], Ad[:, 0, 2], Ad[:, 1, 2], Ad[:, 2, 2] = R, t[:, 1], -t[:, 0], 1.0
        return Ad
    skew = np.zeros((len(T), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -t[:, 2], t[:, 1], -t[:, 0]
    skew -= np.swapaxes(skew, 1, 2)
    Ad = np.zeros((len(T), 6, 6))
    Ad[:, :3, :3], Ad[:, 3:, 3:], Ad[:, 3:, :3] = R, R, skew @ R
    return Ad


def _inverse_covariance(Z: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The covariance of ``Z^-1`` when ``Z`` has ``cov`` (right perturbations): ``Ad(Z) cov Ad(Z)^T``."""
    Ad = _adjoint(Z)
    return Ad @ cov @ np.swapaxes(Ad, 1, 2)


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


def unsupported(pg: PoseGraph, consistent: np.ndarray) -> np.ndarray:
    """The closures (indices into ``pg.loop_closures``) that the pairwise test ``consistent``
    (:func:`pcm_consistency`) puts in no consistent pair although it could: each is consistent with
    none of the closures it can be tested against, and some of those are consistent with another.

    PCM's premise is that true closures agree with one another: a true closure passes the test
    against a true partner with the bound's probability (0.99) where the propagated covariance is
    right, so failing every one of ``n`` true partners is a chance of ``0.01^n``, and where the
    propagation is too tight (rotation drift) a true closure still finds some partner (smallGrid3D,
    whose clique keeps 22 of its 173 true closures: every true closure passes against 4 true ones
    at least).  A random false closure agrees with none where the odometry is tight, and nothing
    else may refute it where the map is loose: its innovation is small where the prediction is
    uncertain, and once in, it bends the map (ais2klinik with 30 % false closures: three of them,
    each consistent with none of the 545 closures between the same two sessions, bent the map by
    6.9 % of its extent).  Only pairs whose cycle closes within the chains count (closures between
    the same two odometry chains: the test passes the others untested); a closure none of whose
    testable partners has a consistent partner of its own is not judged (two closures that
    disagree: which one is false, no pair says).
    """
    chain = pg.odometry_chain[np.searchsorted(pg.keys, pg.edges[pg.loop_closures])]
    return unsupported_in_chains(chain, consistent)


def unsupported_in_chains(chains: np.ndarray, consistent: np.ndarray) -> np.ndarray:
    """:func:`unsupported` for closures whose ends lie on the odometry chains ``chains`` (k, 2):
    the closures (indices into ``consistent``'s rows) that no testable pair supports."""
    group = np.unique(np.sort(chains, axis=1), axis=0, return_inverse=True)[1].ravel()
    out = []
    for g in range(int(group.max()) + 1 if len(group) else 0):
        members = np.flatnonzero(group == g)
        # the block of pairs that close within the chains (every pair where there is one chain)
        block = consistent if len(members) == len(chains) else consistent[np.ix_(members, members)]
        support = block.sum(axis=1) - np.diagonal(block)
        supported = support > 0
        if supported.any():
            out.append(members[~supported])
    return np.sort(np.concatenate(out)) if out else np.zeros(0, int)
