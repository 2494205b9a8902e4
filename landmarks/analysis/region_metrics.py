"""Measures of detectors and descriptors against ground truth: repeatability and ROC AUC.

Pure functions over regions and arrays, shared by the tests and the benchmarks so that the
figures of ``docs/results/seed000.md`` and the floors the tests assert come from one definition.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from landmarks.types import Region

__all__ = [
    "Repeatability",
    "Separation",
    "homography_pairs",
    "local_scale",
    "map_points",
    "mapped_regions",
    "repeatability",
    "roc_auc",
    "separation",
    "track_regions",
]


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


def _mapped_inside(
    regions: list[Region], H: np.ndarray, shape_b: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres and radii of ``regions`` mapped by ``H``, and the indices of those whose mapped
    window lies wholly inside an image of shape ``shape_b``."""
    c = np.array([r.center for r in regions], np.float64)
    mapped = map_points(H, c)
    mr = np.array([r.scale for r in regions], np.float64) * local_scale(H, c)
    h, w = shape_b
    inside = (
        (mapped[:, 0] - mr >= 0)
        & (mapped[:, 1] - mr >= 0)
        & (mapped[:, 0] + mr <= w - 1)
        & (mapped[:, 1] + mr <= h - 1)
    )
    return mapped, mr, np.flatnonzero(inside)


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
    mapped, mr, idx = _mapped_inside(regions_a, H, shape_b)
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


@dataclass(frozen=True)
class Separation:
    """Distances of true correspondences against non-correspondences (seed 000, sec. 4.3).

    Attributes
    ----------
    match_mean, match_max : float
        Of the true correspondences.
    non_match_mean, non_match_min : float
        Of the non-correspondences.
    auc : float
        ROC AUC of telling them apart by the distance (1: every match closer than every
        non-match; 0.5: chance).
    matches, non_matches : int
        How many of each.
    """

    match_mean: float
    match_max: float
    non_match_mean: float
    non_match_min: float
    auc: float
    matches: int
    non_matches: int


def separation(match_distances: np.ndarray, non_match_distances: np.ndarray) -> Separation:
    """Seed 000's figures (mean and max of matches, mean and min of non-matches) and ROC AUC."""
    pos = np.asarray(match_distances, np.float64).ravel()
    neg = np.asarray(non_match_distances, np.float64).ravel()
    auc = roc_auc(pos, neg)
    return Separation(
        float(pos.mean()), float(pos.max()), float(neg.mean()), float(neg.min()), auc, len(pos), len(neg)
    )


def homography_pairs(
    regions_a: list[Region],
    regions_b: list[Region],
    H: np.ndarray,
    shape_b: tuple[int, int],
    max_distance: float,
    max_scale_ratio: float = 1.3,
) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """True and false region pairs ``(i, j)`` of images A and B under the homography ``H``.

    True: ``j`` is the counterpart of ``i`` by the rule of :func:`repeatability`.  False: ``i`` is
    visible in B and the windows of ``H c_i`` and ``c_j`` do not overlap
    (``|H c_i - c_j| > r_i s_i + r_j``).
    """
    rep = repeatability(regions_a, regions_b, H, shape_b, max_distance, max_scale_ratio)
    if not regions_a or not regions_b:
        return [], []
    mapped, mr, idx = _mapped_inside(regions_a, H, shape_b)
    cb = np.array([r.center for r in regions_b], np.float64)
    rb = np.array([r.scale for r in regions_b], np.float64)
    true = [(int(i), int(j)) for i, j in zip(idx, rep.matches, strict=True) if j >= 0]
    false = []
    for i in idx:
        d = np.linalg.norm(cb - mapped[i], axis=1)
        false += [(int(i), int(j)) for j in np.flatnonzero(d > mr[i] + rb)]
    return true, false


def mapped_regions(regions: list[Region], H: np.ndarray) -> list[Region]:
    """The regions carried into another image by the homography ``H``: centre ``H c``, radius
    ``r s`` with ``s`` the local scale of ``H`` at ``c`` (circles stay circles)."""
    if not regions:
        return []
    c = np.array([r.center for r in regions], np.float64)
    mc, s = map_points(H, c), local_scale(H, c)
    return [
        Region(mc[i], np.eye(2) * (r.scale * s[i]) ** 2, float(r.scale * s[i]), r.saliency, r.detector)
        for i, r in enumerate(regions)
    ]


def track_regions(
    image_a: np.ndarray,
    image_b: np.ndarray,
    regions: list[Region],
    ring: float = 0.7,
    max_fb_error: float = 1.0,
    min_ring_points: int = 6,
) -> tuple[list[Region], np.ndarray]:
    """Follow regions from image A into image B with pyramidal Lucas–Kanade (ground truth by
    tracking for sequences without homographies).

    The centre and 12 points on a ring of ``ring`` x the radius are tracked forward and back;
    a region is followed when its centre and at least ``min_ring_points`` ring points come back
    within ``max_fb_error`` pixels.  Its radius in B is scaled by the median ratio of the ring
    points' distances to the centre.

    Returns
    -------
    regions_b : list of Region
        The followed regions in B (one per input region; meaningless where ``ok`` is False).
    ok : ndarray of bool
    """
    if not regions:
        return [], np.zeros(0, bool)
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    pts = []
    for r in regions:
        pts.append(r.center[None])
        pts.append(r.center + ring * r.scale * unit)
    p0 = np.concatenate(pts).astype(np.float32).reshape(-1, 1, 2)
    lk = {"winSize": (21, 21), "maxLevel": 3}
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(image_a, image_b, p0, None, **lk)
    p2, st2, _ = cv2.calcOpticalFlowPyrLK(image_b, image_a, p1, None, **lk)
    good = (
        (st1.ravel() == 1)
        & (st2.ravel() == 1)
        & (np.linalg.norm((p2 - p0).reshape(-1, 2), axis=1) <= max_fb_error)
    )
    p1 = p1.reshape(-1, 13, 2)
    good = good.reshape(-1, 13)
    out, ok = [], np.zeros(len(regions), bool)
    for i, r in enumerate(regions):
        c = p1[i, 0].astype(np.float64)
        ringb = p1[i, 1:][good[i, 1:]]
        scale = r.scale
        if good[i, 0] and len(ringb) >= min_ring_points:
            ok[i] = True
            scale = float(r.scale * np.median(np.linalg.norm(ringb - c, axis=1) / (ring * r.scale)))
        out.append(Region(c, np.eye(2) * scale**2, scale, r.saliency, r.detector))
    return out, ok
