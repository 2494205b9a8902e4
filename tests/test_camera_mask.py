"""The camera's fixed pixels (landmarks.recognition.camera_mask) and the regions the recognizers drop
on them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from landmarks.recognition.bow import OrbBowConfig, OrbBowRecognizer, extract_orb
from landmarks.recognition.camera_mask import MIN_FIXED_IMAGES, fixed_fraction, fixed_pixels
from landmarks.recognition.keyframe import KeyframeRecognizer, KeyframeRecognizerConfig
from landmarks.types import Patch
from slam.evaluation.loops import list_images, load_image


def _ring_frames(n: int = 12, shape: tuple[int, int] = (60, 80)) -> tuple[list[np.ndarray], np.ndarray]:
    """A moving scene (noise) seen through a lens whose black rim never changes."""
    h, w = shape
    y, x = np.mgrid[:h, :w]
    rim = np.hypot(x - w / 2, y - h / 2) > 0.6 * h  # a quarter of the frame: the scene fills most
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(n):
        im = rng.integers(0, 256, shape).astype(np.uint8)
        im[rim] = 3
        frames.append(im)
    return frames, rim


def _patch(x0: float, y0: float, side: float) -> Patch:
    """A 60x60 patch covering the square of ``side`` pixels at (x0, y0)."""
    s = side / 60.0
    return Patch(np.zeros((60, 60), np.float32), np.array([[s, 0, x0], [0, s, y0], [0, 0, 1.0]]))


def test_fixed_pixels_are_the_rim_that_never_changes():
    frames, rim = _ring_frames()
    assert np.array_equal(fixed_pixels(frames), rim)
    # colour frames of the same camera give the same mask
    colour = [np.repeat(f[:, :, None], 3, axis=2) for f in frames]
    assert np.array_equal(fixed_pixels(colour), rim)


def test_fixed_fraction_is_the_share_of_the_patch_on_fixed_pixels():
    fixed = fixed_pixels(_ring_frames()[0])
    assert fixed_fraction(_patch(30, 20, 12), fixed) == 0.0  # the middle of the lens
    assert fixed_fraction(_patch(0, 0, 8), fixed) == 1.0  # a corner, outside the lens
    half = fixed_fraction(_patch(0, 0, 24), fixed)  # across the rim at the top left
    assert 0.2 < half < 0.8
    # outside the image is not the camera: of a 12x12 patch hanging over the corner only its 2x2
    # pixels inside the image count as fixed
    assert fixed_fraction(_patch(-10, -10, 12), fixed) == pytest.approx(4 / 144, abs=0.02)


def test_fixed_pixels_refuse_too_few_or_mixed_images():
    frames, _ = _ring_frames()
    with pytest.raises(ValueError, match="at least 2 images"):
        fixed_pixels(frames[:1])
    with pytest.raises(ValueError, match="different sizes"):
        fixed_pixels([frames[0], np.zeros((10, 10), np.uint8)])


def test_corridor_fisheye_rim_is_found_and_its_regions_are_dropped():
    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")]
    fixed = fixed_pixels(ref)
    h, w = fixed.shape
    # the lens's dark surround: the image corners (but the top left one, where the lens barrel
    # reflects the light); the scene: the middle of the lens
    assert fixed[-8:, -8:].all() and fixed[:8, -8:].all() and fixed[-8:, :8].all()
    assert not fixed[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4].any()
    assert 0.05 < fixed.mean() < 0.3  # measured 0.11
    masked, plain = KeyframeRecognizer(), KeyframeRecognizer(KeyframeRecognizerConfig(max_fixed_fraction=1.0))
    masked.fit(ref)
    plain.fit(ref)
    image = ref[36]
    kept, every = masked.describe(image), plain.describe(image)
    on_rim = [fixed_fraction(p, fixed) > 0.2 for p in every.patches]
    assert any(on_rim) and len(kept) == len(every) - sum(on_rim)
    assert all(fixed_fraction(p, fixed) <= 0.2 for p in kept.patches)
    # too few frames to tell the camera from the scene: every region is kept
    few = KeyframeRecognizer()
    few.fit(ref[: MIN_FIXED_IMAGES - 1])
    assert len(few.describe(image)) == len(every)


def test_orb_baseline_can_keep_its_features_off_the_camera_pixels():
    # a moving scene (noise) with a textured part of the robot fixed in the middle of the view
    rng = np.random.default_rng(1)
    body = np.zeros((120, 160), bool)
    body[40:80, 60:110] = True
    texture = rng.integers(0, 256, body.sum()).astype(np.uint8)
    frames = []
    for _ in range(12):
        im = rng.integers(0, 256, body.shape).astype(np.uint8)
        im[body] = texture
        frames.append(im)
    assert np.array_equal(fixed_pixels(frames), body)
    distance = cv2.distanceTransform((~body).astype(np.uint8), cv2.DIST_L2, 5)
    plain = extract_orb(frames[0])
    x, y = np.round(plain.points).astype(int).T
    assert (distance[y, x] == 0).sum() > 10  # corners on the body
    masked = OrbBowRecognizer(OrbBowConfig(fixed_margin=8))
    masked.fit(frames)
    kept = masked.describe(frames[0])
    x, y = np.round(kept.points).astype(int).T
    assert len(kept) > 0 and (distance[y, x] > 7).all()  # none within 8 px of it
    # the default keeps every feature
    default = OrbBowRecognizer()
    default.fit(frames)
    assert len(default.describe(frames[0])) == len(plain)
