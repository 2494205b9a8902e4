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

Only numpy, scipy and gtsam are imported; ``slam optimize`` imports this module only for ``--certify``.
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

if TYPE_CHECKING:
    from slam.backend.posegraph import Result

#: ``S + eta blkdiag(0, I) >= 0`` with ``eta = CERTIFY_TOLERANCE * max diag(S)`` certifies (with the
#: gap below).  On the shared graphs ``lambda_min`` at the optimum is within 3e-14 of 0 and 1e-13
#: certifies too: 1e-10 leaves a margin for rounding, and the lower bound on ``f*`` within 3.1e-4 of f.
CERTIFY_TOLERANCE = 1e-10
#: ... and ``f - tr(Lambda)`` (0 at a critical point) at most this times ``f``, plus ``eta d n``.
GAP_TOLERANCE = 1e-6


@dataclass(frozen=True)
class SESyncProblem:
    """A pose graph in SE-Sync's terms: vertex indices ``0..n-1`` (sorted ids), per edge ``i -> j``
    the measured rotation ``(m, d, d)`` and translation ``(m, d)``, weights ``kappa``, ``tau``."""

    d: int
    n: int
    i: np.ndarray
    j: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    kappa: np.ndarray
    tau: np.ndarray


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
def sesync_problem(pg: PoseGraph, edges: np.ndarray | None = None) -> SESyncProblem:
    """SE-Sync's problem of ``pg``'s edges ``edges`` (default all; e.g. those a robust method
    kept), with SE-Sync's isotropic weights (module docstring)."""
    d = 3 if pg.is3d else 2
    edges = np.arange(len(pg.edges)) if edges is None else np.asarray(edges)
    info = pg.information[edges]
    if pg.is3d:  # gtsam's order: rotation, then translation
        kappa = 3.0 / (2.0 * np.trace(np.linalg.inv(info[:, :3, :3]), axis1=1, axis2=2))
        tau = 3.0 / np.trace(np.linalg.inv(info[:, 3:, 3:]), axis1=1, axis2=2)
    else:  # x, y, theta
        kappa = info[:, 2, 2].copy()
        tau = 2.0 / np.trace(np.linalg.inv(info[:, :2, :2]), axis1=1, axis2=2)
    i, j = np.searchsorted(pg.keys, pg.edges[edges, 0]), np.searchsorted(pg.keys, pg.edges[edges, 1])
    Z = pg.measurements[edges]
    return SESyncProblem(d, len(pg.keys), i, j, Z[:, :d, :d], Z[:, :d, d], kappa, tau)


def split_poses(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations ``(n, d, d)`` and translations ``(n, d)`` of homogeneous matrices ``(n, d+1, d+1)``."""
    d = T.shape[-1] - 1
    return T[:, :d, :d].copy(), T[:, :d, d].copy()


def residuals(problem: SESyncProblem, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unweighted rotation ``(m, d, d)`` and translation ``(m, d)`` residuals of every edge."""
    Ri = R[problem.i]
    rot = R[problem.j] - Ri @ problem.rotation
    tra = t[problem.j] - t[problem.i] - np.einsum("kab,kb->ka", Ri, problem.translation)
    return rot, tra


def objective(problem: SESyncProblem, R: np.ndarray, t: np.ndarray) -> float:
    """SE-Sync's cost ``f(R, t)`` (no factor 1/2)."""
    rot, tra = residuals(problem, R, t)
    return float(problem.kappa @ np.sum(rot**2, axis=(1, 2)) + problem.tau @ np.sum(tra**2, axis=1))


def data_matrix(problem: SESyncProblem) -> sp.csr_matrix:
    """``M`` with ``f = tr(X M X^T)``, ``X = [t_1 .. t_n | R_1 .. R_n]``: column ``i`` is ``t_i``,
    columns ``n + d i .. n + d i + d - 1`` are ``R_i``.

    Each edge adds ``kappa A A^T + tau a a^T`` where ``X A = R_j - R_i Rt`` and ``X a = t_j - t_i -
    R_i tt`` select its residuals.
    """
    d, n, m = problem.d, problem.n, len(problem.i)
    ti, tj = problem.i, problem.j
    ri = n + d * problem.i[:, None] + np.arange(d)  # (m, d) columns of R_i
    rj = n + d * problem.j[:, None] + np.arange(d)
    k, w = problem.kappa, problem.tau
    Rt, tt = problem.rotation, problem.translation
    eye = np.broadcast_to(np.eye(d), (m, d, d))
    rows, cols, vals = [], [], []

    def block(r: np.ndarray, c: np.ndarray, v: np.ndarray) -> None:  # (m, a), (m, b), (m, a, b)
        rows.append(np.broadcast_to(r[:, :, None], v.shape).ravel())
        cols.append(np.broadcast_to(c[:, None, :], v.shape).ravel())
        vals.append(v.ravel())

    # rotation residual: identity on R_i and R_j (Rt Rt^T = I), -Rt between them
    block(ri, ri, k[:, None, None] * eye)
    block(rj, rj, k[:, None, None] * eye)
    block(ri, rj, -k[:, None, None] * Rt)
    block(rj, ri, -k[:, None, None] * np.swapaxes(Rt, 1, 2))
    # translation residual a = e_tj - e_ti - E_Ri tt
    one = w[:, None, None] * np.ones((m, 1, 1))
    block(ti[:, None], ti[:, None], one)
    block(tj[:, None], tj[:, None], one)
    block(ti[:, None], tj[:, None], -one)
    block(tj[:, None], ti[:, None], -one)
    block(ri, ri, w[:, None, None] * tt[:, :, None] * tt[:, None, :])
    block(ri, tj[:, None], -w[:, None, None] * tt[:, :, None])
    block(tj[:, None], ri, -w[:, None, None] * tt[:, None, :])
    block(ri, ti[:, None], w[:, None, None] * tt[:, :, None])
    block(ti[:, None], ri, w[:, None, None] * tt[:, None, :])
    N = n + d * n
    M = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), (N, N))
    return M.tocsr()


def stacked(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``X = [t_1 .. t_n | R_1 .. R_n]`` (d x (n + dn))."""
    return np.hstack([t.T, np.concatenate(list(R), axis=1)]) if len(R) else t.T


# ------------------------------------------------------------------------------------ refinement
def _generators(d: int) -> np.ndarray:
    """Basis of so(d): ``(p, d, d)``, p = 3 in 3D (hat of e_x, e_y, e_z), 1 in 2D."""
    if d == 2:
        return np.array([[[0.0, -1.0], [1.0, 0.0]]])
    G = np.zeros((3, 3, 3))
    for a, (b, c) in enumerate(((1, 2), (2, 0), (0, 1))):
        G[a, c, b], G[a, b, c] = 1.0, -1.0
    return G


def _exp(omega: np.ndarray, d: int) -> np.ndarray:
    """Rotation matrices ``Exp(omega)`` (Rodrigues in 3D, the angle in 2D), ``omega`` (n, p)."""
    if d == 2:
        c, s = np.cos(omega[:, 0]), np.sin(omega[:, 0])
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    theta = np.linalg.norm(omega, axis=1)[:, None, None]
    K = np.einsum("np,pab->nab", omega, _generators(3))
    small = theta < 1e-8
    a = np.where(small, 1.0, np.sin(theta) / np.where(small, 1.0, theta))
    b = np.where(small, 0.5, (1 - np.cos(theta)) / np.where(small, 1.0, theta**2))
    return np.eye(3) + a * K + b * K @ K


def _jacobian(problem: SESyncProblem, R: np.ndarray) -> sp.csr_matrix:
    """Jacobian of the weighted residuals (rotation entries, then translation, per edge) in the
    increments ``[dt_i, omega_i]`` of every pose (``t_i + dt_i``, ``R_i Exp(omega_i)``)."""
    d, m = problem.d, len(problem.i)
    G = _generators(d)
    p = len(G)
    b = d + p  # unknowns per pose
    sk, st = np.sqrt(problem.kappa), np.sqrt(problem.tau)
    Ri, Rj = R[problem.i], R[problem.j]
    # d(R_j Exp(w_j)) = R_j G ;  d(R_i Exp(w_i) Rt) = R_i G Rt ;  d(R_i Exp(w_i) tt) = R_i G tt
    J_wj = sk[:, None, None] * np.einsum("kab,pbc->kacp", Rj, G).reshape(m, d * d, p)
    J_wi = -sk[:, None, None] * np.einsum("kab,pbc,kcd->kadp", Ri, G, problem.rotation).reshape(m, d * d, p)
    J_tw = -st[:, None, None] * np.einsum("kab,pbc,kc->kap", Ri, G, problem.translation)
    eye = st[:, None, None] * np.eye(d)
    e = d * d + d  # residuals per edge
    row0 = e * np.arange(m)[:, None]
    rR, rt = row0 + np.arange(d * d), row0 + d * d + np.arange(d)
    ci_t, cj_t = b * problem.i[:, None] + np.arange(d), b * problem.j[:, None] + np.arange(d)
    ci_w, cj_w = ci_t[:, :1] + d + np.arange(p), cj_t[:, :1] + d + np.arange(p)
    parts = [(rR, cj_w, J_wj), (rR, ci_w, J_wi), (rt, ci_w, J_tw), (rt, cj_t, eye), (rt, ci_t, -eye)]
    rows = np.concatenate([np.broadcast_to(r[:, :, None], v.shape).ravel() for r, _, v in parts])
    cols = np.concatenate([np.broadcast_to(c[:, None, :], v.shape).ravel() for _, c, v in parts])
    vals = np.concatenate([v.ravel() for _, _, v in parts])
    return sp.csr_matrix((vals, (rows, cols)), (e * m, b * problem.n))


def _weighted_residuals(problem: SESyncProblem, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    rot, tra = residuals(problem, R, t)
    m, d = len(problem.i), problem.d
    r = np.sqrt(problem.kappa)[:, None] * rot.reshape(m, d * d)
    return np.hstack([r, np.sqrt(problem.tau)[:, None] * tra]).ravel()


def _curvature(problem: SESyncProblem, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``sum_k rho_k Hess(rho_k)`` in every pose's rotation increment, ``(n, p, p)``: the part of the
    Hessian that Gauss-Newton leaves out.  Without it the steps converge linearly, slowly on large
    graphs whose lowest modes are as soft as this term; each residual is a sum of one function of
    each pose, so the term is block diagonal (``d^2 Exp / dw_a dw_b = (G_a G_b + G_b G_a) / 2``)."""
    G = _generators(problem.d)
    Sab = 0.5 * (np.einsum("aij,bjk->abik", G, G) + np.einsum("bij,ajk->abik", G, G))
    rot, tra = residuals(problem, R, t)
    k, w = problem.kappa[:, None, None], problem.tau[:, None]
    # <r, R_j S> = <R_j^T r, S>;  <r, R_i S Rt> = <R_i^T r Rt^T, S>;  <r_t, R_i S tt> = <R_i^T r_t tt^T, S>
    Aj = k * (np.swapaxes(R[problem.j], 1, 2) @ rot)
    Ai = -k * (np.swapaxes(R[problem.i], 1, 2) @ rot @ np.swapaxes(problem.rotation, 1, 2))
    Ai -= np.einsum("kba,kb,kc->kac", R[problem.i], w * tra, problem.translation)
    A = np.zeros((problem.n, problem.d, problem.d))
    np.add.at(A, problem.j, Aj)
    np.add.at(A, problem.i, Ai)
    return np.einsum("nij,abij->nab", A, Sab)


def _solve_spd(H: sp.spmatrix, g: np.ndarray) -> np.ndarray:
    """``H x = g`` for a symmetric ``H``: LU with diagonal pivots in a fill-reducing symmetric order
    (a Cholesky in all but name; scipy has no sparse Cholesky)."""
    lu = spla.splu(
        H.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    return lu.solve(g)


def refine(
    problem: SESyncProblem, R: np.ndarray, t: np.ndarray, max_iterations: int = 100, tolerance: float = 1e-13
) -> tuple[np.ndarray, np.ndarray, int]:
    """A local minimum of SE-Sync's cost from ``(R, t)``: Newton's method on the poses, damped as
    Levenberg-Marquardt (pose 0 fixed: the cost is invariant to a rigid motion), until the relative
    decrease is below ``tolerance``.  Returns the rotations, translations and iterations taken."""
    d, n = problem.d, problem.n
    p = 1 if d == 2 else 3
    b = d + p
    free = np.arange(b, b * n)
    rot_rows = (b * np.arange(n)[:, None, None] + d + np.arange(p)[:, None]).repeat(p, 2)
    rot_cols = np.swapaxes(rot_rows, 1, 2)
    f, lam, it = objective(problem, R, t), 1e-8, 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        J = _jacobian(problem, R)
        g = (J.T @ _weighted_residuals(problem, R, t))[free]
        C = sp.csr_matrix(
            (_curvature(problem, R, t).ravel(), (rot_rows.ravel(), rot_cols.ravel())), (b * n, b * n)
        )
        gauss_newton = (J.T @ J).tocsc()[free][:, free]
        newton = (J.T @ J + C).tocsc()[free][:, free]
        diag = np.maximum(gauss_newton.diagonal(), 1e-12)
        improved = False
        while not improved and lam < 1e12:
            # Newton's step first (quadratic convergence); where its model fails (a rotation that
            # only its translations hold, turned far), Gauss-Newton's, which descends; then damping.
            for H in (newton, gauss_newton):
                delta = np.zeros(b * n)
                delta[free] = _solve_spd(H + sp.diags(lam * diag), -g)
                delta = delta.reshape(n, b)
                R_new, t_new = R @ _exp(delta[:, d:], d), t + delta[:, :d]
                f_new = objective(problem, R_new, t_new)
                if f_new <= f:
                    improved, lam = True, max(lam / 10, 1e-12)
                    break
            else:
                lam = max(lam * 10, 1e-6)
        if not improved:
            break
        decrease = (f - f_new) / max(f, 1e-300)
        R, t, f = R_new, t_new, f_new
        if decrease < tolerance:
            break
    return R, t, it


def translations_for(problem: SESyncProblem, R: np.ndarray) -> np.ndarray:
    """The translations minimizing ``f`` for fixed rotations ``R`` (a weighted Laplacian solve, t_0 = 0)."""
    m, n = len(problem.i), problem.n
    B = sp.csr_matrix(
        (
            np.concatenate([np.ones(m), -np.ones(m)]),
            (np.tile(np.arange(m), 2), np.concatenate([problem.j, problem.i])),
        ),
        (m, n),
    )
    c = np.einsum("kab,kb->ka", R[problem.i], problem.translation)
    W = sp.diags(problem.tau)
    L = (B.T @ W @ B).tocsc()[1:, 1:]
    t = np.zeros((n, problem.d))
    t[1:] = spla.splu(L).solve(np.asarray(B.T @ (W @ c))[1:])
    return t


# ----------------------------------------------------------------------------------- certificate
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
    """The eigenvalue of ``S`` nearest ``below``, which lies at or below every eigenvalue: shift-invert
    Lanczos converges in a few steps there, where plain Lanczos on the clustered small end does not."""
    try:
        value = spla.eigsh(S.tocsc(), k=1, sigma=below, which="LM", return_eigenvectors=False, tol=1e-10)
    except spla.ArpackNoConvergence:  # the verdict is the inertia's; the figure is then unknown
        return float("nan")
    return float(value[0])


def _rotation_gap(problem: SESyncProblem, S: sp.csr_matrix) -> float:
    """Smallest eigenvalue of the Schur complement of ``S`` on the rotations (``Q - Lambda``): the
    largest ``mu`` with ``S - mu blkdiag(0, I) >= 0``.  Lanczos (to 1e-8), so numerical, not a
    proof; ``-inf`` (no bound) where it does not converge, because a Ritz value lies above it."""
    n = problem.n
    Stt, Str, Srr = S[:n, :n].tocsc(), S[:n, n:].tocsc(), S[n:, n:].tocsc()
    ground = spla.splu(Stt[1:, 1:])  # S_tt is a weighted Laplacian: ground vertex 0

    def matvec(x: np.ndarray) -> np.ndarray:
        y = np.zeros(n)
        y[1:] = ground.solve(np.asarray(Str @ x).ravel()[1:])
        return Srr @ x - Str.T @ y

    op = spla.LinearOperator(Srr.shape, matvec=matvec, dtype=float)
    try:
        return float(spla.eigsh(op, k=1, which="SA", return_eigenvectors=False, tol=1e-8, maxiter=20000)[0])
    except spla.ArpackNoConvergence:
        return -np.inf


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
        lam = _smallest_eigenvalue(S, min(float(np.min(diagonal - off)), -eta) * 1.01)
        lower = dual + min(_rotation_gap(problem, S), 0.0) * problem.d * problem.n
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
