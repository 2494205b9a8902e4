"""Landmark entry points, verification and the location database (real-image figures: test_seed001)."""

import cv2
import numpy as np
import pytest

from landmarks import (
    Landmark,
    LocationDatabase,
    describe_regions,
    detect_regions,
    verify_match,
)
from landmarks.verify import corner_strength, patch_corners


def test_detect_and_describe_entry_points():
    rng = np.random.default_rng(0)
    img = np.full((240, 320), 128, np.uint8)
    for _ in range(40):
        x, y = rng.integers(20, 300), rng.integers(20, 220)
        cv2.rectangle(img, (int(x), int(y)), (int(x) + 8, int(y) + 6), int(rng.integers(0, 255)), -1)
    regions = detect_regions(img, "mst-laf")
    assert regions, "a textured image has salient regions"
    for r in regions:
        assert 0 <= r.center[0] < 320 and 0 <= r.center[1] < 240 and r.scale > 0
    d = describe_regions(img, regions, "patch")
    assert d.shape == (len(regions), 225)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-9)
    # Colour input gives the same regions as its grey version.
    assert len(detect_regions(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))) == len(regions)
    with pytest.raises(ValueError, match="unknown detector 'sift'"):
        detect_regions(img, "sift")
    with pytest.raises(ValueError, match="unknown descriptor"):
        describe_regions(img, regions, "orb")


def test_verification_rejects_a_different_surface():
    rng = np.random.default_rng(3)
    a = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.5)
    b = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.5)
    A = np.array([[0.5, 0, 100], [0, 0.5, 80], [0, 0, 1.0]])
    patch = cv2.warpAffine(a, A[:2], (60, 60), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    same = verify_match(patch, a, A @ np.array([[1, 0, 1.5], [0, 1, -1.0], [0, 0, 1]]))
    other = verify_match(patch, b, A)
    assert same.verified and same.num_points >= 8 and same.mean_ncc > 0.9
    # The refinement recovers the 1.5 / -1 pixel misregistration of the initial frame.
    np.testing.assert_allclose(same.homography, A, atol=0.05)
    assert not other.verified


def test_location_database_query():
    db = LocationDatabase()
    rng = np.random.default_rng(0)
    descs = rng.normal(size=(5, 16))
    descs /= np.linalg.norm(descs, axis=1, keepdims=True)
    for i, d in enumerate(descs):
        db.add(Landmark(id=i, keyframe=i, region=None, patch=None, descriptors=d[None]))
    q = descs[[3, 1]] + 0.01
    hits = db.query(q, min_similarity=0.9, top_k=1)
    assert sorted((h.query_index, h.landmark_index) for h in hits) == [(0, 3), (1, 1)]
    allowed = np.ones(5, bool)
    allowed[3] = False
    assert all(h.landmark_index != 3 for h in db.query(q, min_similarity=0.5, top_k=5, allowed=allowed))
    # A landmark with two views is found through either.
    db.add(Landmark(id=5, keyframe=9, region=None, patch=None, descriptors=np.stack([descs[0], -descs[0]])))
    hit = db.query(-descs[0][None], min_similarity=0.99, top_k=1)
    assert [(h.landmark_index, h.view) for h in hit] == [(5, 1)]
    with pytest.raises(ValueError, match="dimensions"):
        db.add(Landmark(id=9, keyframe=0, region=None, patch=None, descriptors=np.ones((1, 3))))


def test_corner_strength_is_the_structure_tensors_smaller_eigenvalue_over_the_window():
    rng = np.random.default_rng(3)
    patch = cv2.GaussianBlur(rng.uniform(0, 255, (60, 60)).astype(np.float32), (0, 0), 1.5)
    corners = patch_corners(patch)
    # the definition, by numpy: central differences, summed over the 11x11 window of each corner
    gy, gx = np.gradient(patch.astype(np.float64))
    expected = []
    for x, y in np.rint(corners).astype(int):
        wx, wy = gx[y - 5 : y + 6, x - 5 : x + 6], gy[y - 5 : y + 6, x - 5 : x + 6]
        t = np.array([[(wx * wx).sum(), (wx * wy).sum()], [(wx * wy).sum(), (wy * wy).sum()]])
        expected.append(np.linalg.eigvalsh(t)[0])
    np.testing.assert_allclose(corner_strength(patch, corners), expected, rtol=1e-4)
    # grey levels squared: twice the contrast, four times the strength
    np.testing.assert_allclose(corner_strength(2 * patch, corners), 4 * np.array(expected), rtol=1e-4)
    # a blurred copy keeps its Harris corners (relative quality) but not their strength
    blurred = cv2.GaussianBlur(patch, (0, 0), 3.0)
    assert len(patch_corners(blurred)) >= 6
    assert np.median(corner_strength(blurred, patch_corners(blurred))) < 0.1 * np.median(expected)
