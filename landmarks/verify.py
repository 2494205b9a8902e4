"""Verification of a tentative region match by iterative homography refinement (seed 001, Sec. 3).

Corners are detected in the normalised patch of one region.  The other image is resampled into
the same canonical frame through the current patch-to-image homography ``G``; if the
normalisation were exact, every corner would sit at the same patch coordinate in both.  Each
round measures, by area-based sub-pixel matching (pyramidal Lucas-Kanade on the patches), how far
every corner really moved, re-estimates a homography from the moved points, and composes it into
``G``.  The accumulated displacement ``D`` (sum over corners) must shrink; iteration stops when it
no longer improves.  A match is verified when enough corners end with a high normalised
cross-correlation and a small residual displacement.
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
    max_iterations : int
        Refinement rounds at most.
    min_ncc : float
        Correlation a corner needs to count as verified.
    max_residual : float
        Displacement (patch pixels) a verified corner may still show after the last round.
    min_points : int
        Verified corners a match needs.
    max_shift : float
        Corners that move further than this in one round are treated as lost.
    search_radius : int
        Before refining, the whole patch is correlated over shifts of up to this many patch
        pixels, so that a region whose centre moved (interest-point clusters are not exactly
        repeatable) starts from the best translation.
    """

    max_corners: int = 40
    corner_quality: float = 0.01
    window: int = 5
    max_iterations: int = 6
    min_ncc: float = 0.8
    max_residual: float = 1.0
    min_points: int = 6
    max_shift: float = 8.0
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
        Their mean normalised cross-correlation.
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
    """Harris corners (m, 2) of a normalised patch, away from its border."""
    margin = params.window + 2
    mask = np.zeros(pixels.shape, np.uint8)
    mask[margin:-margin, margin:-margin] = 1
    pts = cv2.goodFeaturesToTrack(
        pixels.astype(np.float32),
        maxCorners=params.max_corners,
        qualityLevel=params.corner_quality,
        minDistance=3,
        mask=mask,
        blockSize=3,
        useHarrisDetector=True,
    )
    return np.zeros((0, 2)) if pts is None else pts.reshape(-1, 2).astype(np.float64)


def _window_ncc(a: np.ndarray, b: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray, half: int) -> np.ndarray:
    """NCC of the (2*half+1)^2 windows of ``a`` around ``pts_a`` and of ``b`` around ``pts_b``."""
    size = 2 * half + 1
    out = np.empty(len(pts_a))
    for k, (pa, pb) in enumerate(zip(pts_a, pts_b, strict=True)):
        wa = cv2.getRectSubPix(a, (size, size), (float(pa[0]), float(pa[1]))).ravel()
        wb = cv2.getRectSubPix(b, (size, size), (float(pb[0]), float(pb[1]))).ravel()
        wa = wa - wa.mean()
        wb = wb - wb.mean()
        den = np.sqrt((wa @ wa) * (wb @ wb))
        out[k] = wa @ wb / den if den > 1e-6 else 0.0
    return out


def _warp(image: np.ndarray, G: np.ndarray, size: int) -> np.ndarray:
    return cv2.warpPerspective(
        image, G, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )


def _translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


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
        Normalised patch of the reference region (e.g. a landmark).
    image : ndarray, shape (H, W)
        The other image (float32 or uint8).
    patch_to_image : ndarray, shape (3, 3)
        Initial map from patch coordinates into ``image``: the other region's normalisation.
    params : VerifyParams, optional
    corners : ndarray, shape (m, 2), optional
        Corners of ``reference_patch``, if already known.

    Returns
    -------
    MatchResult
    """
    params = params or VerifyParams()
    size = reference_patch.shape[0]
    ref = reference_patch.astype(np.float32)
    img = image.astype(np.float32)
    pts = patch_corners(ref, params) if corners is None else np.asarray(corners, float)
    G = np.asarray(patch_to_image, dtype=np.float64).copy()
    failed = MatchResult(False, G, float("inf"), 0, 0.0)
    if len(pts) < params.min_points:
        return failed
    lk = dict(winSize=(2 * params.window + 1, 2 * params.window + 1), maxLevel=1,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
    ref8 = np.clip(ref, 0, 255).astype(np.uint8)
    G = _coarse_align(ref, img, G, params.search_radius)
    best_D = float("inf")
    p0 = pts.astype(np.float32).reshape(-1, 1, 2)
    for _ in range(params.max_iterations):
        warped = _warp(img, G, size)
        p1, status, _ = cv2.calcOpticalFlowPyrLK(ref8, np.clip(warped, 0, 255).astype(np.uint8), p0, None, **lk)
        shift = np.linalg.norm(p1.reshape(-1, 2) - pts, axis=1)
        ok = (status.ravel() == 1) & (shift < params.max_shift)
        if ok.sum() < params.min_points:
            return failed
        D = float(shift[ok].sum())
        if D >= best_D * 0.98 or D < 0.05 * ok.sum():
            break
        best_D = D
        H, inl = cv2.findHomography(pts[ok], p1.reshape(-1, 2)[ok], cv2.RANSAC, 1.5)
        if H is None:
            return failed
        G = G @ H
    warped = _warp(img, G, size)
    p1, status, _ = cv2.calcOpticalFlowPyrLK(ref8, np.clip(warped, 0, 255).astype(np.uint8), p0, None, **lk)
    p1 = p1.reshape(-1, 2)
    residual = np.linalg.norm(p1 - pts, axis=1)
    ncc = _window_ncc(ref, warped, pts, pts, params.window)
    good = (status.ravel() == 1) & (residual <= params.max_residual) & (ncc >= params.min_ncc)
    n = int(good.sum())
    mean_ncc = float(ncc[good].mean()) if n else 0.0
    pts_img = cv2.perspectiveTransform(pts[good].reshape(-1, 1, 2), G).reshape(-1, 2) if n else np.zeros((0, 2))
    return MatchResult(
        verified=n >= params.min_points,
        homography=G,
        displacement=float(residual[good].sum()) if n else float("inf"),
        num_points=n,
        mean_ncc=mean_ncc,
        points_patch=pts[good],
        points_image=pts_img,
        point_indices=np.flatnonzero(good),
    )
