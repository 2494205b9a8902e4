"""The trifocal tensor of three views: from cameras, estimated from point triplets, point transfer.

Conventions (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., chapters 15-16)
------------------------------------------------------------------------------------
A tensor is a ``(3, 3, 3)`` array ``T`` with ``T[i, j, k] = T_i^{jk}``: the first index is
covariant (view 1), the second and third contravariant (views 2 and 3).  For cameras
``P1 = [I | 0]``, ``P2 = [A | a4]``, ``P3 = [B | b4]`` (H&Z eq. 15.1)::

    T_i = a_i b4^T - a4 b_i^T          (a_i, b_i: the i-th columns of P2, P3)

so that a point ``x`` in view 1 with any line ``l'`` through its match in view 2 transfers to
``x''^k = x^i l'_j T_i^{jk}`` (incidence relations: H&Z Table 15.1).  ``a4 = e'``, ``b4 = e''``
are the epipoles of camera 1's centre.  The tensor is defined up to scale; functions here
return it with unit Frobenius norm.  Pixel coordinates are arrays of shape (n, 2).

Here: :func:`tensor_from_cameras` (eq. 15.1); :func:`epipoles`, :func:`fundamental_matrices`,
:func:`cameras_from_tensor` (Alg. 15.1); :func:`linear_trifocal` (Alg. 16.1 -- normalization,
4 trilinearities per triplet, SVD -- made geometrically valid by Alg. 16.2's algebraic
minimization through the epipoles); :func:`estimate_trifocal` (it inside RANSAC, Alg. 16.4 /
Alg. 4.5, with local optimization); :func:`transfer_point`, :func:`transfer_error`,
:func:`triplet_errors` (transfer through the line in view 2 perpendicular to the epipolar line,
H&Z Sec. 15.3).  Not here: the Gold Standard (maximum-likelihood) estimate of Alg. 16.3 and
the 6-point minimal solver.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

__all__ = [
    *("cameras_from_tensor", "epipoles", "estimate_trifocal", "fundamental_matrices", "linear_trifocal"),
    *("tensor_from_cameras", "transfer_error", "transfer_point", "triplet_errors"),
]

MIN_TRIPLETS = 7  # 4 equations per triplet, 26 unknowns of the tensor up to scale (H&Z Sec. 16.2)


# ------------------------------------------------------------------------------ validation


def _array(a: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} has non-finite entries")
    return a


def _camera(P: np.ndarray, name: str) -> np.ndarray:
    return _array(P, (3, 4), f"{name} (a 3x4 camera matrix)")


def _points(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1 and x.shape == (2,):
        x = x[None]
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"{name} must be pixel coordinates of shape (n, 2), got shape {x.shape}")
    if not np.isfinite(x).all():
        bad = int((~np.isfinite(x).all(axis=1)).sum())
        raise ValueError(f"{name} has {bad} non-finite point(s)")
    return x


def _triplets(x1, x2, x3, minimum: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b, c = _points(x1, "x1"), _points(x2, "x2"), _points(x3, "x3")
    if not len(a) == len(b) == len(c):
        raise ValueError(f"x1, x2, x3 must hold the same number of points, got {len(a)}, {len(b)}, {len(c)}")
    if len(a) < minimum:
        raise ValueError(f"need at least {minimum} point triplets, got {len(a)}")
    return a, b, c


def _tensor(T: np.ndarray) -> np.ndarray:
    return _array(T, (3, 3, 3), "the trifocal tensor")


def _unit(T: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(T)
    return T / n if n > 0 else T


def _h(x: np.ndarray) -> np.ndarray:
    return np.c_[x, np.ones(len(x))]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _null(M: np.ndarray) -> np.ndarray:
    """Unit right null vector (least-squares) of M."""
    # Thin SVD for tall matrices: the full one would build a (rows x rows) U for nothing.
    return np.linalg.svd(M, full_matrices=M.shape[0] < M.shape[1])[2][-1]


# ------------------------------------------------------------------------------ from cameras


def tensor_from_cameras(P1: np.ndarray, P2: np.ndarray, P3: np.ndarray) -> np.ndarray:
    """Trifocal tensor of three cameras (H&Z eq. 15.1).

    Camera 1 is first moved to ``[I | 0]`` by the 4x4 projective transformation
    ``H = [P1^+ | C1]`` (``C1`` its centre, ``P1 H = [I | 0]``); the tensor depends only on the
    cameras up to such a transformation of 3-space (H&Z Sec. 15.1), and eq. 15.1 applies to
    ``P2 H``, ``P3 H``.

    Parameters
    ----------
    P1, P2, P3 : ndarray, shape (3, 4)
        Camera matrices, e.g. ``K [R | t]`` mapping world points to pixels.

    Returns
    -------
    T : ndarray, shape (3, 3, 3)
        ``T[i, j, k] = T_i^{jk}`` with unit Frobenius norm; all zeros when the three centres
        coincide (there is then no tensor, only homographies between the views).

    Raises
    ------
    ValueError
        If a matrix is not 3x4 and finite, or ``P1`` has rank below 3.
    """
    P1, P2, P3 = _camera(P1, "P1"), _camera(P2, "P2"), _camera(P3, "P3")
    _u, s, vt = np.linalg.svd(P1)
    if s[2] <= 1e-12 * s[0]:
        raise ValueError("P1 has rank below 3: it is not a camera matrix")
    H = np.c_[np.linalg.pinv(P1), vt[-1]]
    A, B = P2 @ H, P3 @ H
    T = np.einsum("ji,k->ijk", A[:, :3], B[:, 3]) - np.einsum("j,ki->ijk", A[:, 3], B[:, :3])
    return _unit(T)


# ------------------------------------------------------------------------------ Alg. 15.1


def epipoles(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Epipoles ``e'`` (view 2) and ``e''`` (view 3) of camera 1's centre (H&Z Alg. 15.1 (i)).

    ``u_i`` and ``v_i`` are the left and right null vectors of ``T_i``; ``e'`` is the common
    perpendicular of the ``u_i`` and ``e''`` that of the ``v_i``.

    Returns
    -------
    e2, e3 : ndarray, shape (3,)
        Unit-norm homogeneous epipoles.
    """
    T = _tensor(T)
    # Batched SVDs (one call for the six null vectors, one for the two epipoles): RANSAC calls
    # this for every sample, and numpy's per-call overhead dominates on 3x3 matrices.
    M = np.concatenate([T.transpose(0, 2, 1), T])  # T_i^T (left null vectors u_i), then T_i (v_i)
    nulls = np.linalg.svd(M)[2][:, -1, :]
    e = np.linalg.svd(np.stack([nulls[:3], nulls[3:]]))[2][:, -1, :]
    return e[0], e[1]


def fundamental_matrices(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``F21`` and ``F31`` from the tensor (H&Z Alg. 15.1 (ii)).

    ``F21 = [e']_x [T1, T2, T3] e''`` and ``F31 = [e'']_x [T1^T, T2^T, T3^T] e'``, so that
    ``x2^T F21 x1 = 0`` and ``x3^T F31 x1 = 0`` for corresponding points.
    """
    T = _tensor(T)
    e2, e3 = epipoles(T)
    F31 = _skew(e3) @ np.einsum("ijk,j->ki", T, e2)
    return _f21(T, e2, e3), F31


def _f21(T: np.ndarray, e2: np.ndarray, e3: np.ndarray) -> np.ndarray:
    return _skew(e2) @ np.einsum("ijk,k->ji", T, e3)


def cameras_from_tensor(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A projective camera triple with tensor ``T`` (H&Z Alg. 15.1 (iii)).

    ``P1 = [I | 0]``, ``P2 = [[T1, T2, T3] e'' | e']``,
    ``P3 = [(e'' e''^T - I)[T1^T, T2^T, T3^T] e' | e'']`` with unit epipoles.
    """
    T = _tensor(T)
    e2, e3 = epipoles(T)
    P1 = np.eye(3, 4)
    P2 = np.c_[np.einsum("ijk,k->ji", T, e3), e2]
    P3 = np.c_[(np.outer(e3, e3) - np.eye(3)) @ np.einsum("ijk,j->ki", T, e2), e3]
    return P1, P2, P3


# ------------------------------------------------------------------------------ transfer


def _sampson(F: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """First-order geometric (Sampson) distance of ``x2^T F x1 = 0`` in pixels (H&Z eq. 11.9)."""
    Fx1 = h1 @ F.T
    Ftx2 = h2 @ F
    num = np.sum(h2 * Fx1, axis=1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(num) / np.sqrt(den)


def _transfer(T: np.ndarray, F21: np.ndarray, e2: np.ndarray, h1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Transfer without validation or correction; NaN where the construction degenerates."""
    le = h1 @ F21.T  # epipolar lines of x1 in view 2
    # The line through x2 perpendicular to the epipolar line (a, b, c) is (b, -a, -b x + a y).
    lp = np.stack([le[:, 1], -le[:, 0], -le[:, 1] * x2[:, 0] + le[:, 0] * x2[:, 1]], axis=1)
    x3h = np.einsum("ni,nj,ijk->nk", h1, lp, T)
    scale = np.linalg.norm(le[:, :2], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = x3h[:, :2] / x3h[:, 2:3]
    # Degenerate: x1 at the epipole of view 1 (no epipolar line); l' through e' (x2 at e': the
    # plane of l' contains camera 1's centre and every point of the ray goes to e''); x3h ~ 0;
    # a transferred point at infinity.
    nl, nh = np.linalg.norm(lp, axis=1), np.linalg.norm(h1, axis=1)
    bad = (scale <= 1e-10 * np.linalg.norm(F21) * nh) | ~np.isfinite(out).all(axis=1)
    bad |= np.abs(lp @ e2) <= 1e-12 * nl * np.linalg.norm(e2)
    bad |= np.linalg.norm(x3h, axis=1) <= 1e-14 * nl * nh
    out[bad] = np.nan
    return out


def _correct(F21: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Optimal correction (H&Z Alg. 12.1) by ``cv2.correctMatches``; raw points where it fails.

    OpenCV's sixth-degree solver asserts on a vanishing leading coefficient (e.g. a pair already
    on its epipolar lines in special positions); such pairs are retried one by one and left as
    they are if they fail again.
    """
    try:
        c1, c2 = cv2.correctMatches(F21, a.reshape(1, -1, 2), b.reshape(1, -1, 2))
        c1, c2 = c1.reshape(-1, 2), c2.reshape(-1, 2)
    except cv2.error:
        c1, c2 = a.copy(), b.copy()
        for n in range(len(a)):
            try:
                p, q = cv2.correctMatches(F21, a[n].reshape(1, 1, 2), b[n].reshape(1, 1, 2))
                c1[n], c2[n] = p.ravel(), q.ravel()
            except cv2.error:
                pass
    bad = ~(np.isfinite(c1).all(axis=1) & np.isfinite(c2).all(axis=1))
    c1[bad], c2[bad] = a[bad], b[bad]
    return c1, c2


def transfer_point(T: np.ndarray, x1: np.ndarray, x2: np.ndarray, correct: bool = True) -> np.ndarray:
    """Transfer points from views 1 and 2 to view 3 (H&Z Sec. 15.3, Table 15.1).

    ``x''^k = x^i l'_j T_i^{jk}`` with ``l'`` the line through ``x2`` perpendicular to the
    epipolar line ``F21 x1`` of ``x1`` in view 2: that line never contains the epipolar line
    (the degenerate choice), and transfers the point of the epipolar line closest to ``x2``.

    Parameters
    ----------
    T : ndarray, shape (3, 3, 3)
        Trifocal tensor, ``T[i, j, k] = T_i^{jk}``.
    x1, x2 : ndarray, shape (n, 2)
        Corresponding pixels in views 1 and 2.
    correct : bool
        First move ``(x1, x2)`` to the nearest pair satisfying ``x2^T F21 x1 = 0`` exactly, by
        the optimal triangulation correction (H&Z Alg. 12.1, ``cv2.correctMatches``), as H&Z
        recommend before transfer.  Without it (faster), the error of ``x2`` across its epipolar
        line is ignored and that of ``x1`` is not reduced.

    Returns
    -------
    x3 : ndarray, shape (n, 2)
        Transferred pixels in view 3; NaN where the transfer is undefined (``x1`` at the epipole
        of view 1, ``x2`` at ``e'``, a point transferred to infinity).

    Raises
    ------
    ValueError
        On shapes other than (n, 2) or (3, 3, 3), different point counts, non-finite values.
    """
    T = _tensor(T)
    a, b = _points(x1, "x1"), _points(x2, "x2")
    if len(a) != len(b):
        raise ValueError(f"x1 and x2 must hold the same number of points, got {len(a)} and {len(b)}")
    if len(a) == 0:
        return np.zeros((0, 2))
    e2, e3 = epipoles(T)
    F21 = _f21(T, e2, e3)
    if correct:
        a, b = _correct(F21, a, b)
    return _transfer(T, F21, e2, _h(a), b)


def transfer_error(
    T: np.ndarray, x1: np.ndarray, x2: np.ndarray, x3: np.ndarray, correct: bool = True
) -> np.ndarray:
    """Distance in pixels between :func:`transfer_point` of ``(x1, x2)`` and ``x3``; NaN where undefined."""
    a, b, c = _triplets(x1, x2, x3)
    return np.linalg.norm(transfer_point(T, a, b, correct=correct) - c, axis=1)


def triplet_errors(
    T: np.ndarray, x1: np.ndarray, x2: np.ndarray, x3: np.ndarray, correct: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """The two pixel errors by which a triplet can violate the tensor.

    The transfer error (view 3) cannot see an error of ``x2`` across its epipolar line (the
    transfer line runs across it), so the Sampson distance of ``(x1, x2)`` to ``F21`` (H&Z
    eq. 11.9) is returned beside it.

    Returns
    -------
    transfer : ndarray, shape (n,)
        :func:`transfer_error`, pixels (NaN where undefined).
    epipolar : ndarray, shape (n,)
        Sampson distance of ``(x1, x2)``, pixels.
    """
    T = _tensor(T)
    a, b, c = _triplets(x1, x2, x3)
    F21, _ = fundamental_matrices(T)
    return transfer_error(T, a, b, c, correct=correct), _sampson(F21, _h(a), _h(b))


# ------------------------------------------------------------------------------ Alg. 16.1


def _normalizer(x: np.ndarray) -> np.ndarray:
    """Isotropic scaling (H&Z Sec. 4.4.4): centroid to the origin, mean distance sqrt(2)."""
    c = x.mean(axis=0)
    d = np.linalg.norm(x - c, axis=1).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _skews(h: np.ndarray) -> np.ndarray:
    """[x]_x of every row of h (n, 3) -> (n, 3, 3)."""
    S = np.zeros((len(h), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -h[:, 2], h[:, 1], -h[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = h[:, 2], -h[:, 1], h[:, 0]
    return S


def _design(h1: np.ndarray, h2: np.ndarray, h3: np.ndarray) -> np.ndarray:
    """The point-point-point trilinearities (H&Z Table 15.1, Sec. 16.2), 4 rows per triplet: (n, 4, 27).

    ``[x']_x (sum_i x^i T_i) [x'']_x = 0``; its entries (s, t) with s, t in {1, 2} are the four
    independent equations when ``x'`` and ``x''`` have third coordinate 1.
    """
    S2, S3 = _skews(h2)[:, :2, :], _skews(h3)[:, :, :2]
    rows = np.einsum("ni,nsq,nrt->nstiqr", h1, S2, S3)
    return rows.reshape(len(h1), 4, 27)


def _valid_from_epipoles(A: np.ndarray, e2: np.ndarray, e3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimize ``|A t|`` over tensors ``T_i = a_i e3^T - e2 b_i^T`` with ``|t| = 1`` (H&Z Alg. 16.2).

    ``t = E p`` for the 18 entries ``p`` of the camera matrices; with ``E = U D V^T`` of rank 15
    (``a_i -> a_i + w_i e2``, ``b_i -> b_i + w_i e3`` leave ``T`` unchanged), the minimizer is
    ``t = U' y`` with ``y`` the smallest right singular vector of ``A U'`` (Alg. A5.6).
    Returns the tensor (unit norm) and the residual vector ``A t``.
    """
    E = np.zeros((3, 3, 3, 18))
    I3 = np.eye(3)
    E[..., :9] = np.einsum("ia,jb,k->ijkba", I3, I3, e3).reshape(3, 3, 3, 9)  # a_i^j: p[j*3 + i]
    E[..., 9:] = -np.einsum("j,kc,id->ijkcd", e2, I3, I3).reshape(3, 3, 3, 9)  # b_i^k: p[9 + k*3 + i]
    E = E.reshape(27, 18)
    U, s, _ = np.linalg.svd(E, full_matrices=False)
    Ur = U[:, s > 1e-10 * s[0]]
    y = _null(A @ Ur)
    t = Ur @ y
    return t.reshape(3, 3, 3), A @ t


def _algebraic(A: np.ndarray, refine: bool) -> np.ndarray:
    """Linear solution of A t = 0, then geometric validity through its epipoles (Alg. 16.1-16.2)."""
    if refine and len(A) > 27:
        # |A t| = |S V^T t| for A = U S V^T: the same objective on a 27x27 matrix, whatever the
        # point count (numpy's QR of tall matrices was far slower than the thin SVD here).
        _, sv, vt = np.linalg.svd(A, full_matrices=False)
        A = sv[:, None] * vt
    T0 = _null(A).reshape(3, 3, 3)
    e2, e3 = epipoles(T0)
    T, _ = _valid_from_epipoles(A, e2, e3)
    if refine:
        # Alg. 16.2 (iii): vary the epipoles to minimize the algebraic error; the residual is
        # invariant to their scale, which Levenberg-Marquardt's damping copes with.
        def residual(p: np.ndarray) -> np.ndarray:
            return _valid_from_epipoles(A, p[:3] / np.linalg.norm(p[:3]), p[3:] / np.linalg.norm(p[3:]))[1]

        sol = least_squares(residual, np.r_[e2, e3], method="lm", xtol=1e-12, ftol=1e-12, max_nfev=200)
        if np.linalg.norm(sol.fun) < np.linalg.norm(residual(np.r_[e2, e3])):
            p = sol.x
            T, _ = _valid_from_epipoles(A, p[:3] / np.linalg.norm(p[:3]), p[3:] / np.linalg.norm(p[3:]))
    return T


def _denormalize(That: np.ndarray, N1: np.ndarray, N2: np.ndarray, N3: np.ndarray) -> np.ndarray:
    """Undo the normalization (Alg. 16.1 (iv)): ``T_i^{jk} = N1^r_i (N2^-1)^j_s (N3^-1)^k_t T^_r^{st}``."""
    T = np.einsum("ri,js,kt,rst->ijk", N1, np.linalg.inv(N2), np.linalg.inv(N3), That)
    return _unit(T)


def linear_trifocal(
    x1: np.ndarray, x2: np.ndarray, x3: np.ndarray, refine_epipoles: bool = True
) -> np.ndarray:
    """Normalized linear estimate of the tensor from >= 7 triplets (H&Z Alg. 16.1 with Alg. 16.2).

    (i) each view's points are normalized (centroid 0, mean distance sqrt(2)); (ii) the 4
    independent point-point-point trilinearities of each triplet are stacked into ``A t = 0``
    and solved by SVD;
    (iii) the epipoles are retrieved from that tensor and the tensor re-solved linearly with them
    fixed, which makes it geometrically valid (it comes from three cameras), optionally with the
    epipoles refined by Levenberg-Marquardt on the algebraic error ``|A t|`` (Alg. 16.2);
    (iv) denormalization.

    Parameters
    ----------
    x1, x2, x3 : ndarray, shape (n, 2)
        Corresponding pixels in the three views, n >= 7.
    refine_epipoles : bool
        Iterate over the epipoles (the full algebraic minimization); otherwise one re-solve.

    Returns
    -------
    T : ndarray, shape (3, 3, 3)
        Unit Frobenius norm.

    Raises
    ------
    ValueError
        Fewer than 7 triplets, shapes other than (n, 2), different counts, non-finite points.
    """
    a, b, c = _triplets(x1, x2, x3, MIN_TRIPLETS)
    N = [_normalizer(x) for x in (a, b, c)]
    h = [_h(x) @ n.T for x, n in zip((a, b, c), N, strict=True)]
    A = _design(*h).reshape(-1, 27)
    return _denormalize(_algebraic(A, refine_epipoles), *N)


# ------------------------------------------------------------------------------ RANSAC


def _ransac_errors(T: np.ndarray, h1: np.ndarray, x2: np.ndarray, x3: np.ndarray) -> np.ndarray:
    """Per-triplet error for RANSAC: the larger of the (uncorrected) transfer and epipolar errors."""
    e2, e3 = epipoles(T)
    F21 = _f21(T, e2, e3)
    transfer = np.linalg.norm(_transfer(T, F21, e2, h1, x2) - x3, axis=1)
    err = np.maximum(transfer, _sampson(F21, h1, _h(x2)))
    err[~np.isfinite(err)] = np.inf
    return err


def _samples_needed(w: float, confidence: float, cap: int) -> int:
    """``log(1 - confidence) / log(1 - w^7)`` samples (H&Z Alg. 4.5), at most ``cap``."""
    p = w**MIN_TRIPLETS
    if p >= 1:
        return 0
    if p < 1e-12:
        return cap
    return int(min(cap, np.ceil(np.log(1 - confidence) / np.log1p(-p))))


def estimate_trifocal(
    x1: np.ndarray,
    x2: np.ndarray,
    x3: np.ndarray,
    threshold: float = 1.5,
    confidence: float = 0.999,
    max_iterations: int = 2000,
    seed: int = 0,
    refine_epipoles: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust tensor from point triplets: Alg. 16.1 inside RANSAC (H&Z Alg. 16.4, Sec. 4.7).

    Each hypothesis is the normalized linear, epipole-re-solved tensor of 7 random triplets
    (Alg. 16.1 needs 7; H&Z's minimal 6-point solver is not used).  A triplet is an inlier when
    both its transfer error in view 3 and its Sampson distance to ``F21`` are within
    ``threshold`` pixels (:func:`triplet_errors`, uncorrected for speed).  The number of samples
    adapts to the best inlier ratio ``w`` so far, ``N = log(1 - confidence) / log(1 - w^7)``
    (Alg. 4.5); each new best is re-fitted on its inliers (local optimization).  The best
    hypothesis is re-estimated from all its inliers with the epipoles refined, and the inliers
    recomputed, until their set stops growing (at most 5 rounds).

    Parameters
    ----------
    x1, x2, x3 : ndarray, shape (n, 2)
        Corresponding pixels in the three views, n >= 7.
    threshold : float
        Inlier distance in pixels.  The default suits Lucas-Kanade tracks, whose true triplets
        err by well under a pixel.  Points with noise of their own in every view need a wider
        threshold: their true triplets err by about twice that noise (e.g. 2.5 px for 0.5 px
        noise; docs/results/trifocal.md).
    confidence : float
        Probability that at least one sample is outlier-free.
    max_iterations : int
        Cap on the number of samples.
    seed : int
        Seed of the numpy generator drawing the samples.  The result is reproducible up to
        floating-point rounding, which OpenBLAS may vary with memory alignment: a re-run can
        flip the flag of a triplet that lies right at the threshold.
    refine_epipoles : bool
        Final fit by the iterative algebraic minimization (Alg. 16.2) rather than one re-solve.

    Returns
    -------
    T : ndarray, shape (3, 3, 3)
        Unit Frobenius norm.
    inlier_mask : ndarray of bool, shape (n,)

    Raises
    ------
    ValueError
        Fewer than 7 triplets, bad shapes or non-finite points, bad parameters.
    """
    a, b, c = _triplets(x1, x2, x3, MIN_TRIPLETS)
    if not threshold > 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    n = len(a)
    N = [_normalizer(x) for x in (a, b, c)]
    hn = [_h(x) @ m.T for x, m in zip((a, b, c), N, strict=True)]
    rows = _design(*hn)  # (n, 4, 27), normalized coordinates
    h1 = _h(a)
    rng = np.random.default_rng(seed)
    best = np.zeros(n, bool)
    best_T = None
    needed, it = max_iterations, 0
    while it < min(needed, max_iterations):
        it += 1
        sample = rng.choice(n, MIN_TRIPLETS, replace=False)
        try:
            T = _denormalize(_algebraic(rows[sample].reshape(-1, 27), refine=False), *N)
        except np.linalg.LinAlgError:
            continue
        inliers = _ransac_errors(T, h1, b, c) <= threshold
        if inliers.sum() > best.sum():
            # Local optimization (Chum et al.'s LO-RANSAC): a 7-triplet solution is noisy, so a
            # good sample finds only part of the inliers; re-fitting on them finds the rest and
            # lets the adaptive sample count fall as it should.
            for _ in range(3):
                if inliers.sum() <= MIN_TRIPLETS:
                    break
                T_lo = _denormalize(_algebraic(rows[inliers].reshape(-1, 27), refine=False), *N)
                inl_lo = _ransac_errors(T_lo, h1, b, c) <= threshold
                if inl_lo.sum() <= inliers.sum():
                    break
                T, inliers = T_lo, inl_lo
            best, best_T = inliers, T
            w = best.sum() / n
            needed = _samples_needed(w, confidence, max_iterations)
    if best_T is None or best.sum() < MIN_TRIPLETS:
        raise ValueError(
            f"RANSAC found no tensor with {MIN_TRIPLETS} inliers among {n} triplets "
            f"within {threshold} px after {it} samples"
        )
    T = best_T
    for _ in range(5):
        T_new = _denormalize(_algebraic(rows[best].reshape(-1, 27), refine=refine_epipoles), *N)
        inliers = _ransac_errors(T_new, h1, b, c) <= threshold
        if inliers.sum() < best.sum():
            break
        grown = inliers.sum() > best.sum()
        T, best = T_new, inliers
        if not grown:
            break
    return T, best
