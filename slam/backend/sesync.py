"""SE-Sync's problem for a pose graph: its cost, its data matrix, and a candidate refined in it.

D. M. Rosen, L. Carlone, A. S. Bandeira, J. J. Leonard, "SE-Sync: A certifiably correct algorithm for
synchronization over the special Euclidean group", IJRR 38(2-3), 2019: pose-graph SLAM with
isotropic noise is

    f(R, t) = sum_ij  kappa_ij ||R_j - R_i Rt_ij||_F^2 + tau_ij ||t_j - t_i - R_i tt_ij||_2^2

(no factor 1/2), ``tr(X M X^T)`` with ``X = [t_1 .. t_n | R_1 .. R_n]`` and the sparse data matrix
``M`` of its eq. 13.  The weights are SE-Sync's own (its g2o reader): in 3D ``tau = 3 / tr(Omega_tt^-1)``
and ``kappa = 3 / (2 tr(Omega_RR^-1))``; in 2D ``tau = 2 / tr(Omega_tt^-1)`` and ``kappa = Omega_thth``.
:func:`refine` takes a gtsam optimum (geodesic residuals, full information) to a critical point of
this cost, where :mod:`slam.backend.certify` checks it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from slam.backend.g2o import PoseGraph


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
    # batched matrix products (k edges x p generators), then the generator axis last
    RiG = Ri[:, None] @ G[None]  # (m, p, d, d)
    J_wj = sk[:, None, None] * np.moveaxis(Rj[:, None] @ G[None], 1, -1).reshape(m, d * d, p)
    J_wi = -sk[:, None, None] * np.moveaxis(RiG @ problem.rotation[:, None], 1, -1).reshape(m, d * d, p)
    J_tw = -st[:, None, None] * np.moveaxis((RiG @ problem.translation[:, None, :, None])[..., 0], 1, -1)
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
        JtJ = (J.T @ J).tocsr()
        gauss_newton = JtJ[free][:, free].tocsc()
        newton = (JtJ + C)[free][:, free].tocsc()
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
