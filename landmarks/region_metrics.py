"""Measures of detectors and descriptors against ground truth: repeatability and ROC AUC.

Pure functions over regions and arrays, shared by the tests and the benchmarks so that the
figures of ``docs/seed000.md`` and the floors the tests assert come from one definition.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from landmarks.types import Region

__all__ = ["Repeatability", "local_scale", "map_points", "repeatability", "roc_auc"]


@dataclass(frozen=True)
class Repeatability:
    """Result of :func:`repeatability`.

    Attributes
    ----------
    share : float
        ``repeated / visible`` (NaN when no region is visible).
    repeated : int
        Regions of image A with a counterpart in image B.
    visible : int
        Regions of image A whose mapped window lies inside image B.
    matches : ndarray, shape (visible,), int
        For each visible region, the index of its counterpart in B, or -1.
    """

    share: float
    repeated: int
    visible: int
    matches: np.ndarray


def map_points(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply the homography ``H`` (3, 3) to points (n, 2)."""
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(pts, np.asarray(H, np.float64)).reshape(-1, 2)


def local_scale(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Linear scale ``sqrt|det J|`` of the homography at each point (n, 2): how radii change."""
    p = np.asarray(points, np.float64)
    den = p @ H[2, :2] + H[2, 2]
    x = map_points(H, p)
    # J = (A - x h^T) / den with A the upper-left 2x2 and h the first two entries of row 3
    a = H[:2, :2][None] - x[:, :, None] * H[2, :2][None, None, :]
    det = np.linalg.det(a) / den**2
    return np.sqrt(np.abs(det))


def repeatability(
    regions_a: list[Region],
    regions_b: list[Region],
    H: np.ndarray,
    shape_b: tuple[int, int],
    max_distance: float,
    max_scale_ratio: float = 1.3,
) -> Repeatability:
    """Share of the regions of image A found again in image B under the homography ``H`` (A -> B).

    The rule: region ``i`` of A is *visible* when its window mapped into B (centre ``H c_i``,
    radius ``r_i * s_i`` with ``s_i`` the local scale of ``H`` at ``c_i``) lies inside B; it is
    *repeated* when some region ``j`` of B has ``|H c_i - c_j| <= max_distance`` (pixels of B) and
    ``max(r_i s_i, r_j) / min(r_i s_i, r_j) < max_scale_ratio``.

    Parameters
    ----------
    regions_a, regions_b : list of Region
    H : ndarray, shape (3, 3)
        Maps pixels of A to pixels of B.
    shape_b : (height, width)
        Size of image B.
    max_distance : float
        Largest centre distance, pixels of B.
    max_scale_ratio : float
        Largest ratio of the mapped and the detected radius (exclusive).
    """
    if not regions_a:
        return Repeatability(float("nan"), 0, 0, np.zeros(0, int))
    ca = np.array([r.center for r in regions_a], np.float64)
    ra = np.array([r.scale for r in regions_a], np.float64)
    mapped = map_points(H, ca)
    mr = ra * local_scale(H, ca)
    h, w = shape_b
    inside = (
        (mapped[:, 0] - mr >= 0) & (mapped[:, 1] - mr >= 0) & (mapped[:, 0] + mr <= w - 1)
        & (mapped[:, 1] + mr <= h - 1)
    )
    idx = np.flatnonzero(inside)
    matches = np.full(len(idx), -1)
    if regions_b and len(idx):
        cb = np.array([r.center for r in regions_b], np.float64)
        rb = np.array([r.scale for r in regions_b], np.float64)
        d = np.linalg.norm(mapped[idx, None] - cb[None], axis=2)
        ratio = np.maximum(mr[idx, None], rb[None]) / np.minimum(mr[idx, None], rb[None])
        ok = (d <= max_distance) & (ratio < max_scale_ratio)
        d = np.where(ok, d, np.inf)
        best = np.argmin(d, axis=1)
        matches = np.where(np.isfinite(d[np.arange(len(idx)), best]), best, -1)
    repeated = int((matches >= 0).sum())
    share = repeated / len(idx) if len(idx) else float("nan")
    return Repeatability(share, repeated, len(idx), matches)


def roc_auc(positives: np.ndarray, negatives: np.ndarray) -> float:
    """Area under the ROC curve when *smaller* scores mean "same" (distances).

    The probability that a random positive scores below a random negative, ties counting one
    half (the Mann–Whitney statistic).
    """
    pos = np.asarray(positives, np.float64).ravel()
    neg = np.asarray(negatives, np.float64).ravel()
    if not len(pos) or not len(neg):
        raise ValueError(f"ROC AUC needs positives and negatives, got {len(pos)} and {len(neg)}")
    allv = np.concatenate([pos, neg])
    order = np.argsort(allv, kind="mergesort")
    ranks = np.empty(len(allv))
    ranks[order] = np.arange(1, len(allv) + 1)
    # average ranks over ties
    _, inv, counts = np.unique(allv, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=ranks)
    ranks = (sums / counts)[inv]
    u = ranks[len(pos) :].sum() - len(neg) * (len(neg) + 1) / 2  # negatives ranked above positives
    return float(u / (len(pos) * len(neg)))
