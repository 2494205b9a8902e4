"""A certificate of global optimality for pose graphs, after SE-Sync.

SE-Sync (D. M. Rosen, L. Carlone, A. S. Bandeira, J. J. Leonard, "SE-Sync: A certifiably correct
algorithm for synchronization over the special Euclidean group", IJRR 38(2-3), 2019) writes pose-graph
SLAM with isotropic noise as

    f(R, t) = sum_ij  kappa_ij ||R_j - R_i Rt_ij||_F^2 + tau_ij ||t_j - t_i - R_i tt_ij||_2^2

over rotations ``R_i`` in SO(d) and translations ``t_i`` (``Rt_ij``, ``tt_ij`` the measurement; no
factor 1/2).  With ``X = [t_1 .. t_n | R_1 .. R_n]`` (d x (n + dn)) the cost is ``tr(X M X^T)`` for a
sparse positive semidefinite data matrix ``M`` (its eq. 13, translations not eliminated).  At a
critical point the Lagrange multipliers of the constraints ``R_i^T R_i = I`` are the symmetric
blocks ``Lambda_i = sym(R_i^T (X M)_{R_i})``, and the candidate is a *global* minimizer when

    S = M - blkdiag(0_n, Lambda_1, .., Lambda_n)  is positive semidefinite

(its Theorem 7 via the dual of the semidefinite relaxation, Problem 7; ``S X^T = 0``, and the
constant translation is in the null space too, so ``lambda_min(S)`` is 0 there).  Weak duality gives
more where it fails: for any ``mu`` with ``S - mu blkdiag(0, I) >= 0``, ``f* >= f(candidate) + mu d n``;
:func:`certify` reports that lower bound, with ``mu`` the smallest eigenvalue of the Schur complement
of ``S`` on the rotations (``Q - Lambda`` of the paper, translations eliminated).

The weights are SE-Sync's own (its g2o reader, the information-divergence-minimizing isotropic
approximation of each information matrix): in 3D ``tau = 3 / tr(Omega_tt^-1)`` and
``kappa = 3 / (2 tr(Omega_RR^-1))`` (g2o's rotation block is in the quaternion's vector part); in
2D ``tau = 2 / tr(Omega_tt^-1)`` and ``kappa = Omega_thth``.

A gtsam optimum minimizes a different cost (geodesic residuals, full information), so it is first
refined in SE-Sync's cost by Levenberg-Marquardt on the poses (:func:`refine`).  A candidate that is
not certified is a local minimum (or not converged); :func:`escape` starts again from gtsam's Shonan
rotation averaging (D. M. Rosen's Riemannian staircase in gtsam: F. Dellaert et al., "Shonan rotation
averaging", ECCV 2020) with SE-Sync's rotation weights, the translations solved linearly, refined,
and certified again.

The problem, its cost and the refinement are :mod:`slam.backend.sesync`'s.  Only numpy, scipy and
gtsam are imported; ``slam optimize`` imports this module only for ``--certify``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from slam.backend.g2o import PoseGraph
from slam.backend.sesync import (
    SESyncProblem,
    data_matrix,
    objective,
    refine,
    sesync_problem,
    split_poses,
    stacked,
    translations_for,
)

if TYPE_CHECKING:
    from slam.backend.posegraph import Result

#: ``S + eta blkdiag(0, I) >= 0`` with ``eta = CERTIFY_TOLERANCE * max diag(S)`` certifies (with the
#: gap below).  On the shared graphs ``lambda_min`` at the optimum is within 3e-14 of 0 and 1e-13
#: certifies too: 1e-10 leaves a margin for rounding, and the lower bound on ``f*`` within 3.1e-4 of f.
CERTIFY_TOLERANCE = 1e-10
#: The globally optimal objectives f* of SE-Sync's benchmark graphs in its own cost (Rosen et al.,
#: IJRR 2019, Tables 1-2, four figures), which the tests and benchmarks compare against.
PUBLISHED_OPTIMA = {"intel": 5.235e1, "CSAIL": 3.170e1, "sphere2500": 1.687e3, "parking-garage": 1.263e0,
                    "torus3D": 2.423e4}  # fmt: skip
#: ... and ``f - tr(Lambda)`` (0 at a critical point) at most this times ``f``, plus ``eta d n``.
GAP_TOLERANCE = 1e-6


@dataclass
class Certificate:
    """Outcome of :func:`certify` (and of :func:`escape`, which certifies again).

    ``sesync_objective``: ``f`` at the refined candidate, SE-Sync's cost (Tables 1-2 of the paper).
    ``lambda_min``: smallest eigenvalue of ``S``; ``tolerance``: the certifying bound on ``-lambda_min``.
    ``lower_bound``: where not certified, ``f* >=`` this (weak duality), ``gap_bound`` =
    ``sesync_objective - lower_bound``.  ``gradient_norm``: of the Riemannian gradient relative to the
    Euclidean one (0 at a critical point).  ``seconds``: the refinement and the
    certificate (``refine_seconds`` of it the refinement), ``escape``: how the candidate was reached.
    """

    certified: bool
    lambda_min: float
    tolerance: float
    sesync_objective: float
    initial_objective: float
    lower_bound: float
    gap_bound: float
    gradient_norm: float
    refine_iterations: int
    refine_seconds: float
    seconds: float
    escape: str = "none"
    rotations: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    translations: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def summary(self) -> dict:
        """The JSON figures of ``slam optimize --certify`` (no arrays; an unknown figure is ``None``)."""
        figures = {
            "certified": self.certified,
            "lambda_min": self.lambda_min,
            "certify_tolerance": self.tolerance,
            "sesync_objective": self.sesync_objective,
            "sesync_objective_unrefined": self.initial_objective,
            "sesync_lower_bound": self.lower_bound,
            "duality_gap_bound": self.gap_bound,
            "gradient_norm": self.gradient_norm,
            "refine_iterations": self.refine_iterations,
            "refine_seconds": self.refine_seconds,
            "certify_seconds": self.seconds,
            "escape": self.escape,
        }
        return {k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in figures.items()}


# -------------------------------------------------------------------------------------- problem
def _multipliers(
    problem: SESyncProblem, M: sp.csr_matrix, R: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, float]:
    """``Lambda_i = sym(R_i^T (X M)_{R_i})`` ``(n, d, d)``, and the norm of the Riemannian gradient
    relative to the Euclidean one (0 at a critical point)."""
    n = problem.n
    XM = np.asarray((M @ stacked(R, t).T).T)  # M is symmetric
    blocks = np.stack(np.split(XM[:, n:], n, axis=1))  # (n, d, d): (X M)_{R_i}
    L = np.swapaxes(R, 1, 2) @ blocks
    Lam = 0.5 * (L + np.swapaxes(L, 1, 2))
    riemannian = np.sqrt(np.sum(XM[:, :n] ** 2) + np.sum((blocks - R @ Lam) ** 2))
    return Lam, float(riemannian / max(np.linalg.norm(XM), 1e-300))


def certificate_matrix(
    problem: SESyncProblem, R: np.ndarray, t: np.ndarray
) -> tuple[sp.csr_matrix, np.ndarray, float]:
    """``S = M - blkdiag(0_n, Lambda)`` at the candidate ``(R, t)``, ``Lambda`` and the relative
    Riemannian gradient norm (:func:`_multipliers`)."""
    d, n = problem.d, problem.n
    M = data_matrix(problem)
    Lam, gradient = _multipliers(problem, M, R, t)
    idx = n + d * np.arange(n)[:, None] + np.arange(d)
    rows = np.broadcast_to(idx[:, :, None], Lam.shape).ravel()
    cols = np.broadcast_to(idx[:, None, :], Lam.shape).ravel()
    return (M - sp.csr_matrix((Lam.ravel(), (rows, cols)), M.shape)).tocsr(), Lam, gradient


def _negative_pivots(A: sp.spmatrix) -> int:
    """Eigenvalues of the symmetric ``A`` below zero, by Sylvester's law of inertia: the signs of
    the pivots of a symmetric-mode LU (diagonal pivots only: ``P^T A P = L D L^T``)."""
    lu = spla.splu(
        A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    return int(np.sum(lu.U.diagonal() < 0))


def _smallest_eigenvalue(S: sp.csr_matrix, below: float) -> float:
    """The eigenvalue of ``S`` nearest ``below``, which lies at or below every eigenvalue and close
    to the smallest: shift-invert Lanczos converges in a few steps there, where plain Lanczos on
    the clustered small end does not.  NaN if it does not converge (the verdict is the inertia's)."""
    try:
        value = spla.eigsh(
            S.tocsc(), k=1, sigma=below, which="LM", return_eigenvectors=False, tol=1e-10, maxiter=500
        )
    except spla.ArpackNoConvergence:
        return float("nan")
    return float(value[0])


def _bisect_negative(holds, lo: float, hi: float, ratio: float) -> float:
    """The largest ``mu`` found in ``[lo, hi]`` (both negative) for which ``holds(mu)``, given that
    ``holds(lo)`` and not ``holds(hi)``: bisection of ``log(-mu)``, so that a bracket of ten decades
    narrows to ``lo / hi <= ratio`` in a handful of tests (each one sparse LU)."""
    while lo / hi > ratio:
        mid = -np.sqrt(lo * hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo


def _negative_floor(holds, above: float, start: float) -> float | None:
    """A negative ``mu <= start`` for which ``holds(mu)``, going down by decades of 8 from ``start``
    (``start`` itself if it holds); None if 30 decades do not reach one."""
    mu = min(start, 8 * above)
    for _ in range(30):
        if holds(mu):
            return mu
        mu *= 8
    return None


def _just_below_smallest(S: sp.csr_matrix, above: float, floor: float) -> float:
    """A shift ``sigma`` with ``lambda_min(S)`` in ``[sigma, sigma / 1.3]``, given a value ``above`` it
    (``lambda_min < above < 0``) and Gershgorin's ``floor`` below it, by the inertia of ``S - sigma I``
    (no negative pivot: ``lambda_min >= sigma``).  Far below ``lambda_min`` the shift-invert
    eigenvalues crowd together and Lanczos barely converges, so the shift is brought close first."""
    identity = sp.identity(S.shape[0], format="csr")
    return _bisect_negative(lambda mu: _negative_pivots(S - mu * identity) == 0, floor, above, 1.3)


def _rotation_gap(problem: SESyncProblem, S: sp.csr_matrix, above: float, start: float) -> float:
    """A ``mu`` at most the smallest eigenvalue of the Schur complement of ``S`` on the rotations
    (``Q - Lambda``), i.e. with ``S - mu blkdiag(0, I) >= 0``, found by that matrix's inertia (no
    negative pivot once vertex 0's translation, the gauge, is dropped); ``above`` is a ``mu`` known
    to fail, ``start`` a first guess below (``lambda_min(S)``'s floor).  Within 4 % of the best
    such ``mu``; ``-inf`` (no bound) if none is found."""
    rotations = sp.diags(np.r_[np.zeros(problem.n), np.ones(problem.d * problem.n)])

    def holds(mu: float) -> bool:
        return _negative_pivots((S - mu * rotations)[1:, 1:]) == 0

    lo = _negative_floor(holds, above, start)
    return -np.inf if lo is None else _bisect_negative(holds, lo, above, 1.04)


def certify(
    problem: SESyncProblem,
    R: np.ndarray,
    t: np.ndarray,
    *,
    refine_iterations: int = 10,
    tolerance: float = CERTIFY_TOLERANCE,
) -> Certificate:
    """Refine ``(R, t)`` in SE-Sync's cost (at most ``refine_iterations`` steps, 0: none) and
    certify it.  From a gtsam optimum the refinement converges in 2-9 steps on the shared graphs; a
    candidate still moving after 10 is far from any critical point and is not certified anyway.

    With ``eta = tolerance`` times the largest diagonal entry of ``S``: ``S + eta blkdiag(0, I)``
    positive semidefinite is decided by its inertia (no negative pivot); then ``Lambda - eta I`` is
    dual feasible, ``f* >= tr(Lambda) - eta d n`` (weak duality), and ``lambda_min(S) >= -eta``.  The
    candidate is certified when ``f`` is within ``GAP_TOLERANCE * f + eta d n`` of ``tr(Lambda)`` (at
    a critical point they are equal).  ``lambda_min`` is computed by shift-invert Lanczos from a
    point known to lie below it.  Where the test fails, ``Lambda + mu I`` is dual feasible, with
    ``mu`` the smallest eigenvalue of the Schur complement of ``S`` on the rotations, and
    ``f* >= tr(Lambda) + mu d n``.
    """
    t0 = time.perf_counter()
    initial = objective(problem, R, t)
    iterations = 0
    if refine_iterations > 0:
        R, t, iterations = refine(problem, R, t, max_iterations=refine_iterations)
    refined = time.perf_counter()
    f = objective(problem, R, t)
    S, Lam, gradient = certificate_matrix(problem, R, t)
    eta = tolerance * float(S.diagonal().max())
    # S + eta blkdiag(0, I) >= 0 makes Lambda - eta I dual feasible.  The constant translation is
    # in its null space; without vertex 0's translation the rest is positive semidefinite iff it is.
    shift = sp.diags(np.r_[np.zeros(problem.n), np.full(problem.d * problem.n, eta)])
    psd = _negative_pivots((S + shift)[1:, 1:]) == 0
    dual = float(np.trace(Lam, axis1=1, axis2=2).sum())
    if psd:
        lam, lower = _smallest_eigenvalue(S, -eta), dual - eta * problem.d * problem.n
    else:
        # Gershgorin: no eigenvalue lies below the smallest diagonal entry minus its row's others
        diagonal = S.diagonal()
        off = np.asarray(abs(S).sum(axis=1)).ravel() - np.abs(diagonal)
        floor = min(float(np.min(diagonal - off)), -eta) * 1.01
        sigma = _just_below_smallest(S, -eta, floor)
        lam = _smallest_eigenvalue(S, sigma)
        lower = dual + min(_rotation_gap(problem, S, -eta, sigma), 0.0) * problem.d * problem.n
    lower = min(lower, f)  # f is an upper bound on f*; rounding can leave the dual a hair above
    certified = psd and f - dual <= GAP_TOLERANCE * abs(f) + eta * problem.d * problem.n
    return Certificate(
        bool(certified), lam, eta, f, initial, lower, f - lower, gradient, iterations, refined - t0,
        time.perf_counter() - t0, rotations=R, translations=t,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------- escape
def shonan_rotations(problem: SESyncProblem, max_rank: int = 10) -> np.ndarray:
    """Rotations from gtsam's Shonan averaging (a Riemannian staircase from rank d + 1, certified
    in the rotation-only problem), with SE-Sync's rotation weights: ``kappa ||R_j - R_i Rt||^2`` is
    Shonan's cost with an isotropic sigma ``1 / sqrt(2 kappa)``."""
    d = problem.d
    if d == 2:
        raise ValueError("Shonan averaging is used for 3D graphs here; 2D graphs escape by 'chordal'")
    measurements = gtsam.BinaryMeasurementsRot3()
    for i, j, Rt, k in zip(
        problem.i.tolist(), problem.j.tolist(), problem.rotation, problem.kappa, strict=True
    ):
        sigma = 1.0 / np.sqrt(2.0 * k)
        measurements.append(
            gtsam.BinaryMeasurementRot3(i, j, gtsam.Rot3(Rt), gtsam.noiseModel.Isotropic.Sigma(3, sigma))
        )
    params = gtsam.ShonanAveragingParameters3(gtsam.LevenbergMarquardtParams.CeresDefaults())
    shonan = gtsam.ShonanAveraging3(measurements, params)
    values, _ = shonan.run(shonan.initializeRandomly(), d + 1, max_rank)
    return np.array([values.atRot3(k).matrix() for k in range(problem.n)])


ESCAPES = ("shonan", "chordal")


def escape(
    pg: PoseGraph, method: str = "shonan", edges: np.ndarray | None = None
) -> tuple[Certificate, Result]:
    """A start away from a local minimum: the certificate of gtsam's optimum from there, and that
    optimum (:class:`slam.backend.posegraph.Result`, ``init`` ``escape:METHOD``).

    ``shonan``: Shonan rotation averaging (:func:`shonan_rotations`, SE-Sync's rotation weights,
    certified in the rotation-only problem) and the best translations for those rotations;
    ``chordal``: gtsam's chordal relaxation of the rotations and a Gauss-Newton step on the poses
    (:func:`slam.backend.posegraph.initialize`).  Then Levenberg-Marquardt in gtsam's cost over the
    edges ``edges`` (default all), and :func:`certify_values`; ``Certificate.escape`` is ``method``,
    its ``seconds`` include the escape.
    """
    from slam.backend.posegraph import initialize, optimize_from

    if method not in ESCAPES:
        raise ValueError(f"unknown escape {method!r} ({', '.join(ESCAPES)})")
    t0 = time.perf_counter()
    if method == "shonan":
        problem = sesync_problem(pg, edges)
        R = shonan_rotations(problem)
        start = gtsam_values(pg, R, translations_for(problem, R))
    else:
        start, _ = initialize(pg, "chordal", edges)
    result = optimize_from(pg, start, edges, init=f"escape:{method}")
    cert = certify_values(pg, result.values, edges)
    cert.escape, cert.seconds = method, time.perf_counter() - t0
    return cert, result


def certify_values(pg: PoseGraph, values: gtsam.Values, edges: np.ndarray | None = None) -> Certificate:
    """:func:`certify` the gtsam estimate ``values`` of ``pg`` (edges ``edges``, default all)."""
    from slam.backend.posegraph import poses

    R, t = split_poses(poses(values, pg.is3d))
    return certify(sesync_problem(pg, edges), R, t)


def gtsam_values(pg: PoseGraph, R: np.ndarray, t: np.ndarray) -> gtsam.Values:
    """The poses ``(R, t)`` as gtsam values under ``pg``'s keys (to continue in gtsam's cost)."""
    d = R.shape[-1]
    T = np.tile(np.eye(d + 1), (len(R), 1, 1))
    T[:, :d, :d], T[:, :d, d] = R, t
    from slam.backend.g2o import gtsam_pose

    values = gtsam.Values()
    for k, M in zip(pg.keys.tolist(), T, strict=True):
        values.insert(k, gtsam_pose(pg.is3d, M))
    return values
