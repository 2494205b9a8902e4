"""The batched SIFT descriptor equals OpenCV's, patch by patch, byte for byte."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from landmarks.patch_descriptor import describe_patch_sift, describe_patches
from landmarks.sift_kernel import sift_descriptors


def _opencv(pixels: np.ndarray) -> np.ndarray:
    """OpenCV's SIFT of one patch with the keypoint describe_patch_sift defines."""
    n = pixels.shape[0]
    keypoint = cv2.KeyPoint((n - 1) / 2.0, (n - 1) / 2.0, n / 6.0, 0.0)
    _, d = cv2.SIFT_create().compute(np.clip(pixels, 0, 255).astype(np.uint8), [keypoint])
    return d[0]


def _real_patches() -> list[np.ndarray]:
    from conftest import shared_dataset

    from landmarks.recognition.multiscale import detect_at_scales
    from slam.evaluation.loops import list_images, load_image

    root = shared_dataset("corridor-dev")
    patches = []
    for path in list_images(root / "query")[::20] + list_images(root / "ref")[::25]:
        grey = cv2.cvtColor(load_image(path), cv2.COLOR_BGR2GRAY)
        jobs = (("kadir-brady", 1), ("mst-laf", 1), ("mst-laf", 2), ("mst-laf", 3))
        patches += [p.pixels for _, found in detect_at_scales(grey, jobs) for p in found]
    return patches


def test_batched_sift_equals_opencv_on_real_patches():
    patches = _real_patches()
    assert len(patches) > 300
    want = np.stack([_opencv(p) for p in patches])
    got = sift_descriptors(patches)
    np.testing.assert_array_equal(got, want)
    # the descriptor the recognizers use: RootSIFT of the same histograms, batched or one by one
    rows = describe_patches(patches[:40], "sift")
    root = np.sqrt(want[7].astype(np.float64) / want[7].sum())  # RootSIFT of OpenCV's own
    np.testing.assert_array_equal(rows[7], root)
    np.testing.assert_array_equal(describe_patch_sift(patches[7]), root)
    np.testing.assert_allclose(np.linalg.norm(rows, axis=1), 1.0, rtol=1e-12)


@pytest.mark.parametrize("size", [60, 41, 24])
def test_batched_sift_equals_opencv_on_hard_patches(size):
    rng = np.random.default_rng(size)
    ramp = np.add.outer(np.arange(size), np.arange(size)) * (255.0 / (2 * size))
    patches = [
        rng.uniform(-40, 300, (size, size)),  # values outside 0-255, clipped as OpenCV is given them
        np.full((size, size), 128.0),  # flat: no gradient, an all-zero descriptor
        ramp,
        cv2.GaussianBlur(rng.uniform(0, 255, (size, size)), (0, 0), 2.0),
    ]
    mixed = [*patches, rng.uniform(0, 255, (60, 60))]  # two sizes in one call
    want = np.stack([_opencv(p) for p in mixed])
    np.testing.assert_array_equal(sift_descriptors(mixed), want)
    assert not sift_descriptors([patches[1]]).any()
    assert describe_patches([], "sift").shape == (0, 128)


@pytest.mark.parametrize("shape", [(20, 30), (30, 20), (60,), (4, 60, 60)])
def test_a_patch_that_is_not_square_is_refused(shape):
    with pytest.raises(ValueError, match=rf"square, got shape \({shape[0]},"):
        sift_descriptors([np.zeros((60, 60)), np.zeros(shape)])
