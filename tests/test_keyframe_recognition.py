"""Keyframe retrieval with affine spatial verification (landmarks.spatial, landmarks.keyframe_recognition)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_dataset

from landmarks.keyframe_recognition import KeyframeRecognizer, KeyframeRecognizerConfig
from landmarks.spatial import affine_consistent, mutual_ratio_matches
from slam.loop_eval import list_images, load_image


def _unit(rows: np.ndarray) -> np.ndarray:
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def _frames(centres: np.ndarray, scale: float = 1.0) -> np.ndarray:
    f = np.tile(np.eye(3), (len(centres), 1, 1))
    f[:, :2, :2] *= scale
    f[:, :2, 2] = centres
    return f


def test_mutual_matches_recover_a_permutation_and_refuse_ambiguity():
    rng = np.random.default_rng(0)
    a = _unit(rng.random((30, 16)))
    perm = rng.permutation(30)
    b = _unit(a[perm] + 0.01 * rng.standard_normal((30, 16)))
    m = mutual_ratio_matches(a, b, ratio=0.9)
    assert len(m) == 30 and np.all(perm[m[:, 1]] == m[:, 0])
    # two copies of every row in b: each nearest neighbour has an equal second, the ratio fails
    twice = np.vstack([b, b])
    assert len(mutual_ratio_matches(a, twice, ratio=0.9)) == 0
    assert mutual_ratio_matches(a[:0], b).shape == (0, 2)


def test_affine_consistency_keeps_the_true_matches_and_drops_the_rest():
    rng = np.random.default_rng(1)
    A = np.array([[1.2, 0.1, 15.0], [-0.05, 1.1, -8.0], [0, 0, 1]])  # a known image-to-image map
    ca = rng.uniform(0, 300, (40, 2))
    cb = ca @ A[:2, :2].T + A[:2, 2]
    fa = _frames(ca)
    fb = A @ fa  # each region's frame moves with the image
    wrong = rng.choice(40, 12, replace=False)
    cb_noisy = cb.copy()
    cb_noisy[wrong] = rng.uniform(0, 300, (12, 2))  # outliers: elsewhere, with their own frames
    fb_noisy = fb.copy()
    fb_noisy[wrong] = _frames(cb_noisy[wrong])
    matches = np.stack([np.arange(40), np.arange(40)], axis=1)
    ok = affine_consistent(ca, fa, cb_noisy, fb_noisy, matches, tolerance=5.0)
    far = np.linalg.norm(cb_noisy - cb, axis=1) > 5.0
    assert np.array_equal(ok, ~far)
    # a hypothesis scaling by 3 is implausible for one place: nothing supports it
    big = np.diag([3.0, 3.0, 1.0]) @ fa
    assert not affine_consistent(ca, fa, ca * 3.0, big, matches, tolerance=5.0).any()
    assert affine_consistent(ca, fa, ca * 3.0, big, matches, tolerance=5.0, max_scale_change=4.0).all()


def test_a_second_model_explains_a_second_plane():
    rng = np.random.default_rng(2)
    ca = rng.uniform(0, 300, (20, 2))
    left, right = np.eye(3), np.array([[1.3, 0, -40.0], [0, 1.3, 5.0], [0, 0, 1]])
    maps = [left if i < 12 else right for i in range(20)]
    cb = np.array([m[:2, :2] @ c + m[:2, 2] for m, c in zip(maps, ca, strict=True)])
    fa = _frames(ca)
    fb = np.array([m @ f for m, f in zip(maps, fa, strict=True)])
    matches = np.stack([np.arange(20), np.arange(20)], axis=1)
    one = affine_consistent(ca, fa, cb, fb, matches, tolerance=3.0)
    two = affine_consistent(ca, fa, cb, fb, matches, tolerance=3.0, models=2)
    assert one.sum() == 12 and two.all()


def test_recogniser_learns_every_region_or_only_those_seen_twice():
    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")[:12]]
    every = KeyframeRecognizer()
    twice = KeyframeRecognizer(KeyframeRecognizerConfig(min_views=2))
    for i, image in enumerate(ref):
        every.add(image, i // 4)
        twice.add(image, i // 4)
    regions = sum(len(k.regions) for k in every.keyframes)
    assert len(every.database) == regions
    assert 0 < len(twice.database) < regions
    for i in (1, 5, 9):
        a = every.query(ref[i])
        assert a.place == i // 4 and a.recognised, a.evidence
        assert a.evidence["frame"] == i
    # a place the caller rules out is never answered
    a = every.query(ref[5], allowed=lambda p: p != 1)
    assert a.place != 1


@pytest.mark.parametrize("bad", ["gabor", "orb"])
def test_unknown_descriptor_is_refused(bad):
    with pytest.raises(ValueError, match="descriptor"):
        KeyframeRecognizer(KeyframeRecognizerConfig(descriptor=bad))
