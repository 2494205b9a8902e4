"""Innovations and deleted residuals of pose-graph edges, from the joint marginals of their poses.

An edge's *innovation* is its squared Mahalanobis distance from the optimum of a graph without it,
under its own covariance plus that of the prediction (the joint marginal of its two poses), as an
EKF gates a measurement; its *linearized deleted residual*, for an edge inside the graph, is the
same distance to first order at the optimum without it.  Both need the joint marginals of many
edges' poses at once, and the cheapest way to them depends on the graph's size: one sparse or
dense factorization of the information matrix on small graphs, a Bayes-tree query per chunk of
edges on larger ones.  Used by the consensus of ``--robust pcm`` (:mod:`slam.backend.consensus`).
"""

from __future__ import annotations

import gtsam
import numpy as np

from slam.backend.g2o import PoseGraph

#: graphs of at most this many scalar unknowns get their marginals from one sparse LU
#: factorization (:func:`linearized_sparse`) rather than a Bayes-tree query per edge
SPARSE_COVARIANCE_MAX = 5000

#: on larger graphs, the edges whose joint marginals one Bayes-tree query answers (:func:`linearized`):
#: a joint over their poses costs about one pairwise query on torus3D (0.1-0.3 s), where 50 pairwise
#: queries cost 6 s; on a chain-like tree (parking-garage) 50 pairwise queries are cheaper (0.15 s
#: against 0.18 s), and chunks much larger cost more than their pairs on every graph
JOINT_MARGINAL_EDGES = 50


def linearized(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    edges: np.ndarray,
    memo: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whitened Jacobians ``A`` (k, d, 2d), residuals ``e`` (k, d) of ``edges`` at ``values``, and
    the joint marginal covariances ``S`` (k, 2d, 2d) of their two poses under ``graph`` (``values``
    its optimum), blocks in each factor's key order.

    Graphs of at most :data:`SPARSE_COVARIANCE_MAX` unknowns: :func:`linearized_sparse`.  On larger
    ones ``gtsam.Marginals`` answers from the Bayes tree of one factorization of ``graph``, one joint
    over the poses of :data:`JOINT_MARGINAL_EDGES` edges at a time (a sparse LU of the information
    matrix solving for the same columns was slower: 12 s for 100 edges on torus3D), or, where
    gtsam's Cholesky calls the system indeterminate although it is only poorly conditioned
    (ais2klinik's 15,115 poses, clean), :func:`linearized_sparse` (2.4 s for 100 edges there).
    """
    d = pg.dim
    if len(pg.keys) * d <= SPARSE_COVARIANCE_MAX:
        return linearized_sparse(pg, graph, values, edges, memo)
    try:
        marginals = gtsam.Marginals(graph, values)
    except RuntimeError:
        # gtsam's Cholesky also calls a system indeterminate that is only poorly conditioned (a
        # 15,000-pose chain: poses tens of metres uncertain beside a gauge of 1 mm); SuperLU's
        # pivots decide, and it raises where poses are free indeed
        return linearized_sparse(pg, graph, values, edges, memo)
    A = np.empty((len(edges), d, 2 * d))
    e = np.empty((len(edges), d))
    S = np.empty((len(edges), 2 * d, 2 * d))
    for start in range(0, len(edges), JOINT_MARGINAL_EDGES):
        chunk = edges[start : start + JOINT_MARGINAL_EDGES].tolist()
        joint = marginals.jointMarginalCovariance(gtsam.KeyVector(np.unique(pg.edges[chunk]).tolist()))
        for i, k in enumerate(chunk, start):
            factor = pg.graph.at(k)
            A[i], e[i] = factor.linearize(values).jacobian()
            a, b = factor.keys()
            S[i] = np.block([[joint.at(a, a), joint.at(a, b)], [joint.at(b, a), joint.at(b, b)]])
    return A, e, S


def linearized_sparse(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    edges: np.ndarray,
    memo: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`linearized` from one sparse LU factorization of the information matrix of ``graph``
    at ``values``, solved for the columns of the edges' poses only: on a graph of a few thousand
    unknowns that costs less than a Bayes-tree query per edge (about 2.5 ms each on smallGrid3D)
    and far less than the whole dense inverse (4 s on CSAIL's 3135 unknowns, one core).  Where
    the edges touch most poses, most of the inverse is wanted and one dense inversion is cheaper
    than as many sparse solves.  ``memo`` keeps the last dense inverse with its graph and values,
    for the next call on the same pair (the admission and then the prune of one map)."""
    import scipy.sparse as sp  # here: ``slam optimize`` without pcm does not load scipy
    import scipy.sparse.linalg as spl
    from scipy.linalg import lapack

    d = pg.dim
    n = len(pg.keys) * d

    def information() -> sp.csc_matrix:
        # gtsam's triplets (1-based; the last column is the right-hand side), poses in key order
        rows, cols, vals = graph.linearize(values).sparseJacobian_()
        keep = cols <= n
        J = sp.csc_matrix((vals[keep], (rows[keep] - 1, cols[keep] - 1)), shape=(int(rows.max()), n))
        return (J.T @ J).tocsc()

    A = np.empty((len(edges), d, 2 * d))
    e = np.empty((len(edges), d))
    pose_pairs = np.empty((len(edges), 2), int)
    for i, k in enumerate(edges.tolist()):
        factor = pg.graph.at(k)
        A[i], e[i] = factor.linearize(values).jacobian()
        pose_pairs[i] = np.searchsorted(pg.keys, factor.keys())
    involved, slot = np.unique(pose_pairs, return_inverse=True)
    columns = (involved[:, None] * d + np.arange(d)).ravel()
    # each edge's 2d unknowns: the rows and columns of its block of H^-1
    unknowns = (pose_pairs[:, :, None] * d + np.arange(d)).reshape(len(edges), 2 * d)
    known = memo is not None and memo.get("graph") is graph and memo.get("values") is values
    try:
        if known or 2 * len(columns) > n:  # most of the inverse is needed: one dense inversion
            if known:
                inverse = memo["inverse"]
            else:
                factor, info = lapack.dpotrf(information().toarray(), lower=1)
                if info == 0:
                    inverse, info = lapack.dpotri(factor, lower=1, overwrite_c=1)  # H^-1's lower half
                if info != 0:
                    raise np.linalg.LinAlgError(f"dpotrf/dpotri: info {info}")
                if memo is not None:
                    memo.update(graph=graph, values=values, inverse=inverse)
            # the edges' blocks read from the lower triangle (H^-1 is symmetric)
            i, j = unknowns[:, :, None], unknowns[:, None, :]
            S = inverse[np.maximum(i, j), np.minimum(i, j)]
        else:
            unit = np.zeros((n, len(columns)))
            unit[columns, np.arange(len(columns))] = 1.0
            # H is symmetric positive definite: a symmetric ordering and no pivoting (SuperLU's
            # advice for such matrices) fill less than the default's column ordering
            lu = spl.splu(
                information(), "MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
            )
            solved = lu.solve(unit)[columns]  # the rows and columns of the involved poses
            local = (slot.reshape(-1, 2)[:, :, None] * d + np.arange(d)).reshape(len(edges), 2 * d)
            S = solved[local[:, :, None], local[:, None, :]]
    except (RuntimeError, np.linalg.LinAlgError) as exc:  # as gtsam.Marginals: poses left free
        raise RuntimeError("indeterminate system") from exc
    if not np.isfinite(S).all():
        raise RuntimeError("indeterminate system")
    return A, e, S


def innovations(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    edges: np.ndarray,
    sign: float,
    memo: dict | None = None,
) -> np.ndarray:
    """``e^T (I + sign * A S A^T)^-1 e`` for ``edges`` (see :func:`linearized`).

    ``sign`` +1: the innovation of an edge that is not in ``graph``; -1: the linearized deleted
    residual of an edge that is.  Empty where ``graph`` leaves poses free (no marginals).
    """
    if not len(edges):
        return np.zeros(0)
    try:
        A, e, S = linearized(pg, graph, values, edges, memo)
    except RuntimeError:  # gtsam: an indeterminate system, poses left free by the kept closures
        return np.zeros(0)
    M = np.eye(pg.dim) + sign * A @ S @ np.swapaxes(A, 1, 2)
    return np.einsum("ki,ki->k", e, np.linalg.solve(M, e[..., None])[..., 0])
