"""The compiled inner loops of PCM's two pairwise tests: one statistic per pair of closures.

PCM tests every pair of loop closures, ``m (m - 1) / 2`` cycles: 1.3e8 on a 10,000-pose city grid
with 50 % false closures.  numpy would allocate temporaries per operation per block of pairs; these
loops allocate nothing per pair (the adjoint test ran about 20x faster than numpy, the per-axis one
6x: 15 s -> 2.4 s on the city grid with 30 %; ``docs/results/robust.md``).  numba compiles them once
and caches the machine code beside this file; the rows run on all cores.

:func:`pairwise_statistics`, the adjoint test, is prepared by
:func:`slam.backend.pcm.pairwise_consistent`, which documents the quantities; for every pair
``i < j`` it evaluates::

    E = D_i D_j^-1                      (rotation R_i R_j^T, translation t_i - R_i R_j^T t_j)
    xi = tangent of E                   (gtsam's order: 2D [x, y, theta], 3D [omega, t])
    S = U_i + U_j - 2 (Q[hi] - Q[lo])   (hi = min(b_i, b_j), lo = max(a_i, a_j), if hi > lo)
    consistent = xi^T S^-1 xi < bound

:func:`per_axis_consistency`, the default test, is documented by
:func:`slam.backend.pcm.pcm_consistency` and below.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

# OpenMP or numba's own pool before TBB: an older TBB (pulled in by other packages) makes numba
# warn on every first parallel call, and the choice does not change the result.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


@njit(cache=True, inline="always")
def _rotation_vector(R: np.ndarray, out: np.ndarray) -> None:
    """The axis-angle vector of the 3x3 rotation ``R`` (log map), written to ``out[0:3]``."""
    cos = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    angle = math.acos(cos)
    wx, wy, wz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    if angle < 1e-6:
        scale = 0.5
    elif math.pi - angle < 1e-4:
        # near pi the skew part vanishes: the axis is the column of R + I of largest norm
        k = 0
        best = -1.0
        for c in range(3):
            norm = (R[0, c] + (c == 0)) ** 2 + (R[1, c] + (c == 1)) ** 2 + (R[2, c] + (c == 2)) ** 2
            if norm > best:
                best, k = norm, c
        n = math.sqrt(best)
        out[0] = angle * (R[0, k] + (k == 0)) / n
        out[1] = angle * (R[1, k] + (k == 1)) / n
        out[2] = angle * (R[2, k] + (k == 2)) / n
        return
    else:
        scale = angle / (2.0 * math.sin(angle))
    out[0], out[1], out[2] = scale * wx, scale * wy, scale * wz


@njit(cache=True, inline="always")
def _cycle(R: np.ndarray, t: np.ndarray, i: int, j: int, RE: np.ndarray, tE: np.ndarray) -> None:
    """``E = D_i D_j^-1`` of the world corrections ``D = (R, t)``: its rotation ``R_i R_j^T`` to
    ``RE``, its translation ``t_i - RE t_j`` to ``tE``."""
    k = R.shape[1]
    for r in range(k):
        for c in range(k):
            v = 0.0
            for q in range(k):
                v += R[i, r, q] * R[j, c, q]
            RE[r, c] = v
    for r in range(k):
        v = t[i, r]
        for c in range(k):
            v -= RE[r, c] * t[j, c]
        tE[r] = v


@njit(cache=True, inline="always")
def _cycle_2d(R: np.ndarray, t: np.ndarray, i: int, j: int) -> tuple[float, float, float, float]:
    """:func:`_cycle` in 2D, in scalars: cosine and sine of ``R_i R_j^T``, then ``t_i - R_E t_j``."""
    ci, si, cj, sj = R[i, 0, 0], R[i, 1, 0], R[j, 0, 0], R[j, 1, 0]
    c, s = ci * cj + si * sj, si * cj - ci * sj
    return c, s, t[i, 0] - (c * t[j, 0] - s * t[j, 1]), t[i, 1] - (s * t[j, 0] + c * t[j, 1])


@njit(cache=True, inline="always")
def _cycle_variance(var: np.ndarray, cum: np.ndarray, a: np.ndarray, b: np.ndarray, i: int, j: int) -> float:
    """The per-axis test's variance of the cycle of closures ``i`` and ``j``: theirs, plus the
    odometry steps' between their ends (``cum``: the steps' prefix sums)."""
    return var[i] + var[j] + abs(cum[b[i]] - cum[b[j]]) + abs(cum[a[i]] - cum[a[j]])


@njit(cache=True, inline="always")
def _mahalanobis(S: np.ndarray, x: np.ndarray, d: int) -> float:
    """``x^T S^-1 x`` by an in-place Cholesky factorization of the symmetric ``S`` (d x d);
    infinity when ``S`` is not positive definite."""
    for k in range(d):
        diag = S[k, k]
        for p in range(k):
            diag -= S[k, p] * S[k, p]
        if diag <= 0.0:
            return math.inf
        S[k, k] = math.sqrt(diag)
        for r in range(k + 1, d):
            v = S[r, k]
            for p in range(k):
                v -= S[r, p] * S[k, p]
            S[r, k] = v / S[k, k]
    total = 0.0
    for k in range(d):  # forward substitution L y = x; the statistic is |y|^2
        v = x[k]
        for p in range(k):
            v -= S[k, p] * x[p]
        x[k] = v / S[k, k]
        total += x[k] * x[k]
    return total


@njit(parallel=True, cache=True)
def pairwise_statistics(
    R: np.ndarray,
    t: np.ndarray,
    U: np.ndarray,
    Q: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    chain_a: np.ndarray,
    chain_b: np.ndarray,
    bound: float,
    consistent: np.ndarray,
) -> None:
    """Fill the symmetric boolean ``consistent`` (m, m) (diagonal left as is) for closures with
    world corrections ``D = (R, t)`` (k = 2 or 3), per-closure covariances ``U`` (m, d, d), odometry
    prefix sums ``Q`` (n + 1, d, d) and ends ``a < b``.  A pair whose ends lie on different
    odometry chains (``chain_a``, ``chain_b``) closes no testable cycle and counts as consistent.
    """
    m = R.shape[0]
    # rows r and m - 1 - r together: row i tests the m - 1 - i closures after it, so each task
    # has m - 1 pairs and the cores get equal shares
    for r in prange((m + 1) // 2):
        _rows(r, R, t, U, Q, a, b, chain_a, chain_b, bound, consistent)
        if m - 1 - r != r:
            _rows(m - 1 - r, R, t, U, Q, a, b, chain_a, chain_b, bound, consistent)
    _mirror_upper(consistent)


@njit(parallel=True, cache=True)
def _mirror_upper(M: np.ndarray, tile: int = 64) -> None:
    """Copy the strict upper triangle of the square ``M`` onto its lower one, tile by tile: a
    column written element by element misses the cache at every row."""
    n = M.shape[0]
    tiles = (n + tile - 1) // tile
    for ti in prange(tiles):
        for tj in range(ti, tiles):
            for i in range(ti * tile, min(n, (ti + 1) * tile)):
                for j in range(max(i + 1, tj * tile), min(n, (tj + 1) * tile)):
                    M[j, i] = M[i, j]


@njit(cache=True)
def _rows(i, R, t, U, Q, a, b, chain_a, chain_b, bound, consistent) -> None:
    """The pairs ``(i, j)``, ``j > i``, of :func:`pairwise_statistics`."""
    if R.shape[1] == 2:
        _rows_2d(i, R, t, U, Q, a, b, chain_a, chain_b, bound, consistent)
        return
    m = R.shape[0]
    k = R.shape[1]
    d = U.shape[1]
    S = np.empty((d, d))
    x = np.empty(d)
    RE = np.empty((k, k))
    tE = np.empty(k)
    for j in range(i + 1, m):
        if chain_a[i] != chain_a[j] or chain_b[i] != chain_b[j]:
            consistent[i, j] = True
            continue
        _cycle(R, t, i, j, RE, tE)  # 3D here: 2D went to _rows_2d
        _rotation_vector(RE, x)
        for r in range(3):
            x[3 + r] = tE[r]
        lo = max(a[i], a[j])
        hi = min(b[i], b[j])
        for r in range(d):
            for c in range(r + 1):
                v = U[i, r, c] + U[j, r, c]
                if hi > lo:
                    v -= 2.0 * (Q[hi, r, c] - Q[lo, r, c])
                S[r, c] = v
        consistent[i, j] = _mahalanobis(S, x, d) < bound


@njit(cache=True)
def _rows_2d(i, R, t, U, Q, a, b, chain_a, chain_b, bound, consistent) -> None:
    """:func:`_rows` in 2D, written out in scalars: the covariance's six entries, its LDL^T
    factorization and the forward substitution (a city-sized graph has 1e8 pairs)."""
    m = R.shape[0]
    for j in range(i + 1, m):
        if chain_a[i] != chain_a[j] or chain_b[i] != chain_b[j]:
            consistent[i, j] = True
            continue
        c, s, x0, x1 = _cycle_2d(R, t, i, j)
        x2 = math.atan2(s, c)
        s00 = U[i, 0, 0] + U[j, 0, 0]
        s10 = U[i, 1, 0] + U[j, 1, 0]
        s11 = U[i, 1, 1] + U[j, 1, 1]
        s20 = U[i, 2, 0] + U[j, 2, 0]
        s21 = U[i, 2, 1] + U[j, 2, 1]
        s22 = U[i, 2, 2] + U[j, 2, 2]
        lo = max(a[i], a[j])
        hi = min(b[i], b[j])
        if hi > lo:
            s00 -= 2.0 * (Q[hi, 0, 0] - Q[lo, 0, 0])
            s10 -= 2.0 * (Q[hi, 1, 0] - Q[lo, 1, 0])
            s11 -= 2.0 * (Q[hi, 1, 1] - Q[lo, 1, 1])
            s20 -= 2.0 * (Q[hi, 2, 0] - Q[lo, 2, 0])
            s21 -= 2.0 * (Q[hi, 2, 1] - Q[lo, 2, 1])
            s22 -= 2.0 * (Q[hi, 2, 2] - Q[lo, 2, 2])
        d0 = s00
        if d0 <= 0.0:
            consistent[i, j] = False
            continue
        l10, l20 = s10 / d0, s20 / d0
        d1 = s11 - l10 * s10
        if d1 <= 0.0:
            consistent[i, j] = False
            continue
        l21 = (s21 - l20 * s10) / d1
        d2 = s22 - l20 * s20 - l21 * l21 * d1
        if d2 <= 0.0:
            consistent[i, j] = False
            continue
        z1 = x1 - l10 * x0
        z2 = x2 - l20 * x0 - l21 * z1
        consistent[i, j] = x0 * x0 / d0 + z1 * z1 / d1 + z2 * z2 / d2 < bound


@njit(parallel=True, cache=True)
def per_axis_consistency(
    R: np.ndarray,
    t: np.ndarray,
    p: np.ndarray,
    var_r: np.ndarray,
    var_t: np.ndarray,
    cum_r: np.ndarray,
    cum_t: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    chain_a: np.ndarray,
    chain_b: np.ndarray,
    bound: float,
    consistent: np.ndarray,
) -> None:
    """Fill the symmetric boolean ``consistent`` (m, m) (diagonal left as is) with the per-axis
    test of :func:`slam.backend.pcm.pcm_consistency`, for every pair ``i < j``::

        E = D_i D_j^-1                        (rotation R_E, translation t_E; angle theta)
        t_i = R_E p_i + t_E - p_i             (the cycle's translation seen from a_i; t_j alike)
        var = var_i + var_j + |cum[b_i] - cum[b_j]| + |cum[a_i] - cum[a_j]|   (rotation, translation)
        consistent = theta^2 / var_r + |t|^2 / var_t < bound, seen from a_i and from a_j

    ``D = (R, t)`` are the closures' world corrections (k = 2 or 3), ``p`` the positions of their
    first ends ``a`` (``a < b``), ``cum_r``, ``cum_t`` prefix sums of the odometry steps' variances.
    A pair whose ends lie on different odometry chains (``chain_a``, ``chain_b``) closes no
    testable cycle and counts as consistent.
    """
    m = R.shape[0]
    angle = np.empty(m)  # 2D: each correction's angle, so that a pair's is a difference
    for i in range(m):
        angle[i] = math.atan2(R[i, 1, 0], R[i, 0, 0])
    for r in prange((m + 1) // 2):  # rows r and m - 1 - r: equal work per task
        _per_axis_row(r, R, t, p, angle, var_r, var_t, cum_r, cum_t, a, b, chain_a, chain_b, bound,
                      consistent)  # fmt: skip
        if m - 1 - r != r:
            _per_axis_row(m - 1 - r, R, t, p, angle, var_r, var_t, cum_r, cum_t, a, b, chain_a, chain_b,
                          bound, consistent)  # fmt: skip
    _mirror_upper(consistent)


@njit(cache=True)
def _per_axis_row(
    i, R, t, p, angle, var_r, var_t, cum_r, cum_t, a, b, chain_a, chain_b, bound, consistent
) -> None:
    """The pairs ``(i, j)``, ``j > i``, of :func:`per_axis_consistency`."""
    m, k = R.shape[0], R.shape[1]
    if k == 2:
        _per_axis_row_2d(i, R, t, p, angle, var_r, var_t, cum_r, cum_t, a, b, chain_a, chain_b, bound,
                         consistent)  # fmt: skip
        return
    RE = np.empty((k, k))
    tE = np.empty(k)
    for j in range(i + 1, m):
        if chain_a[i] != chain_a[j] or chain_b[i] != chain_b[j]:
            consistent[i, j] = True
            continue
        _cycle(R, t, i, j, RE, tE)  # 3D here: 2D went to _per_axis_row_2d
        theta = math.acos(min(1.0, max(-1.0, 0.5 * (RE[0, 0] + RE[1, 1] + RE[2, 2] - 1.0))))
        vr = _cycle_variance(var_r, cum_r, a, b, i, j)
        vt = _cycle_variance(var_t, cum_t, a, b, i, j)
        rotation = theta * theta / vr
        ti = 0.0
        tj = 0.0
        for r in range(k):
            ui = tE[r] - p[i, r]
            uj = tE[r] - p[j, r]
            for c in range(k):
                ui += RE[r, c] * p[i, c]
                uj += RE[r, c] * p[j, c]
            ti += ui * ui
            tj += uj * uj
        consistent[i, j] = rotation + max(ti, tj) / vt < bound


@njit(cache=True)
def _per_axis_row_2d(
    i, R, t, p, angle, var_r, var_t, cum_r, cum_t, a, b, chain_a, chain_b, bound, consistent
) -> None:
    """:func:`_per_axis_row` in 2D, in scalars."""
    m = R.shape[0]
    pix, piy = p[i, 0], p[i, 1]
    for j in range(i + 1, m):
        if chain_a[i] != chain_a[j] or chain_b[i] != chain_b[j]:
            consistent[i, j] = True
            continue
        c, s, ex, ey = _cycle_2d(R, t, i, j)
        theta = abs(angle[i] - angle[j])  # E's angle, wrapped into [0, pi]
        if theta > math.pi:
            theta = 2.0 * math.pi - theta
        vr = _cycle_variance(var_r, cum_r, a, b, i, j)
        vt = _cycle_variance(var_t, cum_t, a, b, i, j)
        uix = c * pix - s * piy + ex - pix
        uiy = s * pix + c * piy + ey - piy
        pjx, pjy = p[j, 0], p[j, 1]
        ujx = c * pjx - s * pjy + ex - pjx
        ujy = s * pjx + c * pjy + ey - pjy
        translation = max(uix * uix + uiy * uiy, ujx * ujx + ujy * ujy)
        consistent[i, j] = theta * theta / vr + translation / vt < bound
