"""Robust homographies between small point sets, RANSAC compiled.

The patch verification (:mod:`landmarks.verify`) fits a homography to 10-40 corner shifts, of
which typically half are wrong (a correlation peak on the wrong texture), several times per
tentative match and thousands of times a sequence.  OpenCV's ``findHomography(..., RANSAC)``
solves each 4-point hypothesis by an eigen-decomposition of its own (a 9x9 system) and costs
1-3 ms a fit at that outlier share.  Here the same algorithm runs compiled (numba): uniform
4-point samples whose triangles keep their orientation, each solved as an 8x8 linear system, the
inlier count deciding (ties: the smaller squared error), the number of hypotheses adapting to the
best inlier share for the given confidence; then the winner's inliers refined as OpenCV refines
them (linear least squares, then Levenberg-Marquardt on the distance in the second image) and
refitted until its inliers are the points it was fitted to.  About a fifteenth of the time; other
samples than OpenCV's, so on ambiguous point sets other inliers (``docs/benchmarks.md``, 16).

Fischler and Bolles, "Random sample consensus", CACM 24(6), 1981; Hartley and Zisserman,
*Multiple View Geometry*, 2nd ed., Alg. 4.2 (normalisation) and Alg. 4.6 (adaptive RANSAC).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Levenberg-Marquardt iterations of the final fit at most (OpenCV's refinement runs 10)
REFINE_ITERATIONS = 10
#: refits on the refined homography's inliers at most
REFIT_ROUNDS = 3


@njit(cache=True)
def _normalizer(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley's normalisation (Alg. 4.2): ``points`` moved to centroid 0 and mean distance
    sqrt(2), and the similarity (3, 3) that does it."""
    n = len(points)
    cx, cy = points[:, 0].mean(), points[:, 1].mean()
    spread = 0.0
    for m in range(n):
        spread += math.sqrt((points[m, 0] - cx) ** 2 + (points[m, 1] - cy) ** 2)
    spread /= n
    scale = math.sqrt(2.0) / spread if spread > 0 else 1.0
    out = np.empty_like(points)
    out[:, 0] = (points[:, 0] - cx) * scale
    out[:, 1] = (points[:, 1] - cy) * scale
    T = np.array([[scale, 0.0, -scale * cx], [0.0, scale, -scale * cy], [0.0, 0.0, 1.0]])
    return out, T


@njit(cache=True)
def _solve8(A: np.ndarray, b: np.ndarray) -> bool:
    """``b`` <- the solution of the 8x8 system ``A x = b`` (Gaussian elimination, partial
    pivoting; ``A`` is overwritten); False when ``A`` is singular."""
    n = 8
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if abs(A[p, c]) < 1e-10:
            return False
        if p != c:
            for k in range(n):
                A[c, k], A[p, k] = A[p, k], A[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for k in range(c, n):
                A[r, k] -= f * A[c, k]
            b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        acc = b[c]
        for k in range(c + 1, n):
            acc -= A[c, k] * b[k]
        b[c] = acc / A[c, c]
    return True


@njit(cache=True)
def _turn(p: np.ndarray, i: int, j: int, k: int) -> float:
    return (p[j, 0] - p[i, 0]) * (p[k, 1] - p[i, 1]) - (p[j, 1] - p[i, 1]) * (p[k, 0] - p[i, 0])


@njit(cache=True)
def _map(h: np.ndarray, x: float, y: float) -> tuple[float, float, float]:
    """``H (x, y)`` and the homogeneous scale ``w``; NaN and ``w = 0`` where H sends the point
    to infinity (compiled division by zero raises)."""
    w = h[6] * x + h[7] * y + 1.0
    if w == 0.0:
        return np.nan, np.nan, 0.0
    return (h[0] * x + h[1] * y + h[2]) / w, (h[3] * x + h[4] * y + h[5]) / w, w


@njit(cache=True)
def _error2(h: np.ndarray, x: float, y: float, u: float, v: float) -> float:
    """Squared distance from ``H (x, y)`` to ``(u, v)``; infinite at infinity."""
    pu, pv, w = _map(h, x, y)
    if w == 0.0:
        return np.inf
    du, dv = pu - u, pv - v
    return du * du + dv * dv


@njit(cache=True)
def _best_consensus(
    src: np.ndarray, dst: np.ndarray, limit2: float, confidence: float, max_iterations: int, seed: int
) -> np.ndarray:
    """The inliers of the best 4-point hypothesis (normalised coordinates, squared threshold)."""
    np.random.seed(seed)  # noqa: NPY002 (numba compiles the legacy API only; its state is numba's own)
    n = len(src)
    best = np.zeros(n, np.bool_)
    inlier = np.zeros(n, np.bool_)
    best_count, best_cost = 0, np.inf
    A = np.empty((8, 8))
    h = np.empty(8)
    idx = np.empty(4, np.int64)
    needed, drawn = max_iterations, 0
    while drawn < needed:
        drawn += 1
        for a in range(4):
            while True:
                idx[a] = np.random.randint(n)  # noqa: NPY002
                if idx[a] not in idx[:a]:
                    break
        # a sample whose triangles flip orientation (or are flat) fits no homography of a patch
        ok = True
        for a in range(4):
            i, j, k = idx[a], idx[(a + 1) % 4], idx[(a + 2) % 4]
            ts, td = _turn(src, i, j, k), _turn(dst, i, j, k)
            if ts * td <= 0.0:
                ok = False
                break
        if not ok:
            continue
        for a in range(4):
            x, y = src[idx[a], 0], src[idx[a], 1]
            u, v = dst[idx[a], 0], dst[idx[a], 1]
            A[a, 0], A[a, 1], A[a, 2], A[a, 3], A[a, 4], A[a, 5], A[a, 6], A[a, 7] = (
                x,
                y,
                1.0,
                0.0,
                0.0,
                0.0,
                -u * x,
                -u * y,
            )
            A[a + 4, 0], A[a + 4, 1], A[a + 4, 2] = 0.0, 0.0, 0.0
            A[a + 4, 3], A[a + 4, 4], A[a + 4, 5], A[a + 4, 6], A[a + 4, 7] = x, y, 1.0, -v * x, -v * y
            h[a], h[a + 4] = u, v
        if not _solve8(A, h):
            continue
        count, cost = 0, 0.0
        for m in range(n):
            e2 = _error2(h, src[m, 0], src[m, 1], dst[m, 0], dst[m, 1])
            inlier[m] = e2 <= limit2
            if inlier[m]:
                count += 1
                cost += e2
        if count > best_count or (count == best_count and cost < best_cost):
            best_count, best_cost = count, cost
            best[:] = inlier
            share = count / n
            if share >= 1.0:
                needed = drawn
            else:
                enough = math.log(1.0 - confidence) / math.log(1.0 - share**4)
                needed = min(max_iterations, int(math.ceil(enough)))  # noqa: RUF046 (numba: float ceil)
    return best


@njit(cache=True)
def _refine(src: np.ndarray, dst: np.ndarray, use: np.ndarray, iterations: int) -> np.ndarray:
    """The homography (8 entries, ``h33 = 1``) of least squared distance from ``H @ src`` to
    ``dst`` over the points ``use``: linear least squares, then Levenberg-Marquardt on the
    geometric error (what ``cv2.findHomography(..., 0)`` does; its call costs more than the
    whole consensus here)."""
    JtJ = np.zeros((8, 8))
    Jtr = np.zeros(8)
    h = np.zeros(8)
    # the linear system of the DLT with h33 = 1, in normal equations
    for m in range(len(src)):
        if not use[m]:
            continue
        x, y, u, v = src[m, 0], src[m, 1], dst[m, 0], dst[m, 1]
        rows = ((x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, u), (0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, v))
        for row in rows:
            for i in range(8):
                Jtr[i] += row[i] * row[8]
                for j in range(8):
                    JtJ[i, j] += row[i] * row[j]
    h[:] = Jtr
    if not _solve8(JtJ.copy(), h):
        return np.full(8, np.nan)
    lam = 1e-3
    J = np.empty((2, 8))
    trial = np.empty(8)

    def cost(hh: np.ndarray) -> float:
        c = 0.0
        for m in range(len(src)):
            if use[m]:
                c += _error2(hh, src[m, 0], src[m, 1], dst[m, 0], dst[m, 1])
        return c

    current = cost(h)
    for _ in range(iterations):
        JtJ[:] = 0.0
        Jtr[:] = 0.0
        for m in range(len(src)):
            if not use[m]:
                continue
            x, y = src[m, 0], src[m, 1]
            pu, pv, w = _map(h, x, y)
            if w == 0.0:
                continue
            ru, rv = pu - dst[m, 0], pv - dst[m, 1]
            J[:] = 0.0
            J[0, 0], J[0, 1], J[0, 2], J[0, 6], J[0, 7] = x / w, y / w, 1.0 / w, -pu * x / w, -pu * y / w
            J[1, 3], J[1, 4], J[1, 5], J[1, 6], J[1, 7] = x / w, y / w, 1.0 / w, -pv * x / w, -pv * y / w
            for i in range(8):
                Jtr[i] += J[0, i] * ru + J[1, i] * rv
                for j in range(8):
                    JtJ[i, j] += J[0, i] * J[0, j] + J[1, i] * J[1, j]
        for i in range(8):
            JtJ[i, i] *= 1.0 + lam
        step = Jtr.copy()
        if not _solve8(JtJ, step):
            break
        trial[:] = h - step
        c = cost(trial)
        if c < current:
            improvement = current - c
            h[:] = trial
            current = c
            lam *= 0.1
            if improvement < 1e-12 * (1.0 + current):
                break
        else:
            lam *= 10.0
    return h


@njit(cache=True, nogil=True)
def _ransac(
    src: np.ndarray, dst: np.ndarray, threshold: float, confidence: float, max_iterations: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ransac_homography` compiled whole (its numpy calls cost more than the consensus)."""
    n = len(src)
    H = np.full((3, 3), np.nan)
    src_n, Ts = _normalizer(src)
    dst_n, Td = _normalizer(dst)
    # the threshold in dst's normalised units (the normalisation is a similarity of scale Td[0, 0])
    limit2 = (threshold * Td[0, 0]) ** 2
    best = _best_consensus(src_n, dst_n, limit2, confidence, max_iterations, seed)
    if best.sum() < 4:
        return H, np.zeros(n, np.bool_)
    # refit until the inliers of the fit are the points it was fitted to (local optimisation;
    # OpenCV's RANSAC refines once and returns the sample's inliers, which the fit may not keep)
    used = best
    h = np.full(8, np.nan)
    for _ in range(REFIT_ROUNDS):
        h = _refine(src_n, dst_n, used, REFINE_ITERATIONS)
        if not np.isfinite(h).all():
            return H, np.zeros(n, np.bool_)
        now = np.zeros(n, np.bool_)
        for m in range(n):
            now[m] = _error2(h, src_n[m, 0], src_n[m, 1], dst_n[m, 0], dst_n[m, 1]) <= limit2
        if (now == used).all() or now.sum() < 4:
            break
        used = now
    Hn = np.ones(9)
    Hn[:8] = h
    H = np.linalg.inv(Td) @ Hn.reshape(3, 3) @ Ts
    return H / H[2, 2], used


def ransac_homography(
    src: np.ndarray,
    dst: np.ndarray,
    threshold: float,
    confidence: float = 0.995,
    max_iterations: int = 2000,
    seed: int = 0,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Homography mapping ``src`` to ``dst`` robustly, as ``cv2.findHomography(..., cv2.RANSAC)``.

    Parameters
    ----------
    src, dst : ndarray, shape (n, 2)
        Corresponding points, n >= 4.
    threshold : float
        Largest distance (in ``dst``'s units) from ``H @ src`` to ``dst`` of an inlier.
    confidence : float
        Probability that at least one all-inlier sample is drawn; sets the number of hypotheses
        from the best inlier share so far (OpenCV's default 0.995).
    max_iterations : int
        Hypotheses at most (OpenCV's default 2000).
    seed : int
        Of the sampling: equal inputs give equal results.

    Returns
    -------
    H : ndarray, shape (3, 3), or None
        Normalised so that ``H[2, 2] == 1``; None when no sample gives a homography.
    inliers : ndarray of bool, shape (n,)
        The points ``H`` was fitted to: those within ``threshold`` of its mapping (unless three
        refits did not settle).
    """
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    n = len(src)
    none = np.zeros(n, bool)
    if n < 4:
        return None, none
    H, inliers = _ransac(src, dst, threshold, confidence, max_iterations, seed)
    return (H, inliers) if np.isfinite(H).all() else (None, none)
