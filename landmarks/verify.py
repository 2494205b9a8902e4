"""Verification of a tentative region match by iterative homography refinement.

Seed 001 (Fraundorfer, Bischof and Ober's natural salient patches), Sec. 3: Harris corners are
detected in the normalized patch of one region.  The other image is resampled into the same
canonical frame through the current patch-to-image homography ``G``; if the normalization were
exact, every corner would sit at the same patch coordinate in both.  Each round searches, for every
corner, the position of highest normalized cross-correlation of its window within a small search
window, refined to sub-pixel by a parabola through the correlation peak; a homography re-estimated
(RANSAC) from the moved points is composed into ``G``.  The accumulated displacement ``D`` (sum over
corners) must shrink; iteration stops when it no longer improves.  A match is verified when enough
corners end with a high correlation and a small residual displacement.  Before the first round the
whole patch is correlated over a wider range of shifts, because interest-point clusters are not
exactly repeatable and their centres move.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class VerifyParams:
    """Parameters of the verification.

    Attributes
    ----------
    max_corners : int
        Harris corners detected in the reference patch.
    corner_quality : float
        ``qualityLevel`` of ``cv2.goodFeaturesToTrack`` (relative to the strongest corner).
    window : int
        Half-size of the correlation window around each corner, in patch pixels.
    search : int
        Half-size of the search window of each corner, in patch pixels.
    max_iterations : int
        Refinement rounds at most.
    min_ncc : float
        Correlation a corner needs to count as verified.
    max_residual : float
        Displacement (patch pixels) a verified corner may still show after the last round.
    min_points : int
        Verified corners a match needs.
    min_homography_points : int
        Fewer points (or points spread less than 8 patch pixels across) update the frame by an
        affine map instead of a homography.
    search_radius : int
        Before refining, the whole patch is correlated over shifts of up to this many patch
        pixels, so that a region whose centre moved (interest-point clusters are not exactly
        repeatable) starts from the best translation.
    """

    max_corners: int = 40
    corner_quality: float = 0.01
    window: int = 5
    search: int = 4
    max_iterations: int = 6
    min_ncc: float = 0.8
    max_residual: float = 1.0
    min_points: int = 6
    min_homography_points: int = 12
    search_radius: int = 20


@dataclass
class MatchResult:
    """Outcome of verifying one region pair.

    Attributes
    ----------
    verified : bool
        Whether the match passed.
    homography : ndarray, shape (3, 3)
        Refined map from reference-patch coordinates to the other image's pixel coordinates.
    displacement : float
        D, the accumulated corner displacement of the last round (patch pixels).
    num_points : int
        Number of verified corners.
    mean_ncc : float
        Their mean normalized cross-correlation.
    points_patch : ndarray, shape (m, 2)
        Verified corners in reference-patch coordinates.
    points_image : ndarray, shape (m, 2)
        Their positions in the other image.
    point_indices : ndarray of int, shape (m,)
        Indices of the verified corners in the corner list that was verified.
    """

    verified: bool
    homography: np.ndarray
    displacement: float
    num_points: int
    mean_ncc: float
    points_patch: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    points_image: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


def patch_corners(pixels: np.ndarray, params: VerifyParams = VerifyParams()) -> np.ndarray:
    """Harris corners (m, 2) of a normalized patch, away from its border."""
    margin = params.window + 2
    mask = np.zeros(pixels.shape, np.uint8)
    mask[margin:-margin, margin:-margin] = 1
    pts = cv2.goodFeaturesToTrack(
        np.asarray(pixels, dtype=np.float32),
        maxCorners=params.max_corners,
        qualityLevel=params.corner_quality,
        minDistance=3,
        mask=mask,
        blockSize=3,
        useHarrisDetector=True,
    )
    return np.zeros((0, 2)) if pts is None else pts.reshape(-1, 2).astype(np.float64)


def corner_strength(pixels: np.ndarray, corners: np.ndarray, window: int = VerifyParams.window) -> np.ndarray:
    """How well each corner's correlation window can be placed: the smaller eigenvalue of the
    structure tensor summed over the window.

    A window matched between two views with independent noise of standard deviation sigma in
    each pixel is placed at best with covariance ``2 sigma^2 T^-1``, ``T`` the tensor (the
    Cramer-Rao bound of a window's translation: Foerstner 1987, Shi & Tomasi 1994), so a corner
    whose smaller eigenvalue is ``lambda`` is placed to no better than ``sigma * sqrt(2 / lambda)``
    along its weakest direction: a bound below which a corner cannot be verified, not one above
    which it will be (in a patch upsampled from a small region the noise of neighbouring pixels
    is correlated, and the bound is the more lenient).  Harris corners of a blurred or upsampled
    patch are found all the same (``goodFeaturesToTrack``'s quality is relative to the patch's
    strongest corner), but seldom pass :func:`verify_match`'s residual test.

    Parameters
    ----------
    pixels : ndarray, shape (n, n)
        The patch (grey levels).
    corners : ndarray, shape (m, 2)
        Corners (x, y) at least ``window`` pixels from the border (:func:`patch_corners`).
    window : int
        Half-size of the correlation window (:attr:`VerifyParams.window`).

    Returns
    -------
    ndarray, shape (m,)
        The eigenvalue at each corner, in grey levels squared (gradients by central differences).
    """
    side = 2 * window + 1
    # OpenCV scales the [-1, 0, 1] derivatives by 1 / side (float input), i.e. the summed tensor
    # by 1 / side^2 and the central differences' 1/2 by 2: undone here
    strength = cv2.cornerMinEigenVal(np.ascontiguousarray(pixels, dtype=np.float32), side, ksize=1)
    c = np.rint(np.asarray(corners, dtype=np.float64).reshape(-1, 2)).astype(int)
    inside = (c >= window).all(axis=1) & (c < np.array(strength.shape[::-1]) - window).all(axis=1)
    if not inside.all():
        raise ValueError(f"corners within {window} px of the patch border: {c[~inside][:3].tolist()}")
    return strength[c[:, 1], c[:, 0]].astype(np.float64) * (side * side / 4.0)


def _ncc_search(ref: np.ndarray, wide: np.ndarray, pts: np.ndarray, half: int, radius: int):
    """Best-correlation displacement of each corner's window, to sub-pixel, and its NCC.

    ``wide`` is the other image resampled in the patch frame with a border of ``radius``
    pixels, so patch coordinate p sits at ``p + radius`` in it.  Compiled
    (:func:`landmarks.ncc_kernel.ncc_search`): the verification's hot loop.
    """
    from landmarks.ncc_kernel import ncc_search

    pts = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
    return ncc_search(np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(wide, np.float32), pts,
                      int(half), int(radius))  # fmt: skip


def _warp(image: np.ndarray, G: np.ndarray, size: int) -> np.ndarray:
    return cv2.warpPerspective(
        image, G, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )


def _translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _min_spread(points: np.ndarray) -> float:
    """Standard deviation of ``points`` (n, 2) along their narrowest direction: the square root of
    the smaller eigenvalue of their covariance (closed form for 2x2; called once per refinement
    round, where ``numpy.cov`` and ``eigvalsh`` cost more than the fit)."""
    d = points - points.mean(axis=0)
    n = len(points) - 1
    a, b, c = (d[:, 0] @ d[:, 0]) / n, (d[:, 0] @ d[:, 1]) / n, (d[:, 1] @ d[:, 1]) / n
    smallest = 0.5 * (a + c) - np.hypot(0.5 * (a - c), b)
    return float(np.sqrt(max(smallest, 0.0)))


def _fit_update(src: np.ndarray, dst: np.ndarray, min_homography_points: int) -> np.ndarray | None:
    """RANSAC homography from well-spread points, else an affine map (fewer degrees of freedom).

    A homography fitted to a few clustered points extrapolates badly to the rest of the patch;
    over a small planar patch the affine approximation is what seed 001's frame assumes anyway.
    """
    from geometry.homography import ransac_homography  # compiled (numba): imported when first needed

    spread = _min_spread(src) if len(src) > 2 else 0.0
    if len(src) >= min_homography_points and spread >= 8.0:
        H, _ = ransac_homography(src, dst, 1.5)
        return H
    A, _ = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=1.5)
    return None if A is None else np.vstack([A, [0.0, 0.0, 1.0]])


def _coarse_align(ref: np.ndarray, image: np.ndarray, G: np.ndarray, radius: int) -> np.ndarray:
    """Compose into ``G`` the patch translation (within ``radius``) that correlates best."""
    if radius <= 0:
        return G
    size = ref.shape[0]
    wide = _warp(image, G @ _translation(-radius, -radius), size + 2 * radius)
    score = cv2.matchTemplate(wide, ref, cv2.TM_CCOEFF_NORMED)
    _, best, _, (x, y) = cv2.minMaxLoc(score)
    if not np.isfinite(best):
        return G
    return G @ _translation(x - radius, y - radius)


def verify_match(
    reference_patch: np.ndarray,
    image: np.ndarray,
    patch_to_image: np.ndarray,
    params: VerifyParams | None = None,
    corners: np.ndarray | None = None,
) -> MatchResult:
    """Verify that ``reference_patch`` shows the same planar surface as ``image`` near a region.

    Parameters
    ----------
    reference_patch : ndarray, shape (n, n), float32
        Normalized patch of the reference region (e.g. a landmark).
    image : ndarray, shape (H, W)
        The other image (float32 or uint8).
    patch_to_image : ndarray, shape (3, 3)
        Initial map from patch coordinates into ``image``: the other region's normalization.
    params : VerifyParams, optional
    corners : ndarray, shape (m, 2), optional
        Corners of ``reference_patch``, if already known.

    Returns
    -------
    MatchResult
    """
    params = params or VerifyParams()
    size = reference_patch.shape[0]
    ref = np.ascontiguousarray(reference_patch, dtype=np.float32)  # read only: no copy of a float32 patch
    img = np.asarray(image, dtype=np.float32)  # no copy of an image that is float32 already
    pts = patch_corners(ref, params) if corners is None else np.asarray(corners, float)
    G = _coarse_align(ref, img, np.asarray(patch_to_image, dtype=np.float64), params.search_radius)
    failed = MatchResult(False, G, float("inf"), 0, 0.0)
    if len(pts) < params.min_points:
        return failed
    r = params.search

    def measure(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wide = _warp(img, G @ _translation(-r, -r), size + 2 * r)
        return _ncc_search(ref, wide, pts, params.window, r)

    best_D = float("inf")
    measured = False  # whether (shift, ncc) were measured at the current G
    for _ in range(params.max_iterations):
        shift, ncc = measure(G)
        ok = ncc >= params.min_ncc
        if ok.sum() < params.min_points:
            return failed
        D = float(np.linalg.norm(shift[ok], axis=1).sum())
        if D >= best_D * 0.98 or D < 0.05 * ok.sum():
            measured = True
            break
        best_D = D
        H = _fit_update(pts[ok], pts[ok] + shift[ok], params.min_homography_points)
        if H is None:
            return failed
        G = G @ H
    if not measured:  # the rounds ran out after an update: measure where it left G
        shift, ncc = measure(G)
    residual = np.linalg.norm(shift, axis=1)
    good = (ncc >= params.min_ncc) & (residual <= params.max_residual)
    n = int(good.sum())
    pts_img = (
        cv2.perspectiveTransform(pts[good].reshape(-1, 1, 2), G).reshape(-1, 2) if n else np.zeros((0, 2))
    )
    return MatchResult(
        verified=n >= params.min_points,
        homography=G,
        displacement=float(residual[good].sum()) if n else float("inf"),
        num_points=n,
        mean_ncc=float(ncc[good].mean()) if n else 0.0,
        points_patch=pts[good],
        points_image=pts_img,
        point_indices=np.flatnonzero(good),
    )
