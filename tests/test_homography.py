"""The compiled RANSAC homography (geometry.homography) against OpenCV's on the same points."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from geometry.homography import ransac_homography

H_TRUE = np.array([[1.05, 0.04, 3.0], [-0.03, 0.97, -2.0], [2e-4, -3e-4, 1.0]])


def _points(n: int, outliers: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 60, (n, 2))
    dst = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H_TRUE).reshape(-1, 2) + rng.normal(0, 0.2, (n, 2))
    bad = rng.random(n) < outliers
    dst[bad] += rng.uniform(5, 15, (bad.sum(), 2)) * rng.choice([-1, 1], (bad.sum(), 2))
    return src, dst, ~bad


def _cost(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> float:
    return float(((cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2) - dst) ** 2).sum())


@pytest.mark.parametrize("outliers", [0.0, 0.3, 0.5, 0.6])
def test_recovers_the_homography_and_its_inliers_through_outliers(outliers):
    for seed in range(5):
        src, dst, good = _points(40, outliers, seed)
        H, inliers = ransac_homography(src, dst, 1.5)
        assert H is not None and H[2, 2] == pytest.approx(1.0)
        # every true inlier found, no gross outlier taken
        assert inliers[good].mean() >= 0.95 and not inliers[~good].any()
        corners = np.array([[0, 0], [60, 0], [60, 60], [0, 60]], float).reshape(-1, 1, 2)
        err = np.abs(cv2.perspectiveTransform(corners, H) - cv2.perspectiveTransform(corners, H_TRUE)).max()
        assert err < 0.5
        # at least as good a least-squares fit as OpenCV's refinement of the same inliers
        H_cv, _ = cv2.findHomography(src[inliers], dst[inliers], 0)
        assert _cost(H, src[inliers], dst[inliers]) <= _cost(H_cv, src[inliers], dst[inliers]) * (1 + 1e-6)


def test_equal_inputs_give_equal_results_and_degenerate_ones_none():
    src, dst, _ = _points(30, 0.4, 7)
    a, b = ransac_homography(src, dst, 1.5), ransac_homography(src, dst, 1.5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert ransac_homography(src[:3], dst[:3], 1.5)[0] is None
    line = np.column_stack([np.arange(10.0), 2 * np.arange(10.0)])
    H, inliers = ransac_homography(line, line + 1, 1.5)
    assert H is None and not inliers.any()
