"""Pixels that belong to the camera, not the scene: the parts of the image that never change.

A fisheye lens's black rim, a robot's own body in view, a timestamp burnt into the frames: they sit
at the same image position in every frame, so regions detected on them match themselves at that
position in every other frame, in one perfect arrangement at scale 1 -- evidence for every place at
once: with a fisheye lens, verified matches between two unrelated frames of one walk lie mostly on
the lens rim (docs/results/loops.md).  Such pixels are found without labels from the images a
recognizer is given to learn from: over a moving camera's frames a scene pixel changes, a camera
pixel does not.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from landmarks.image import grey
from landmarks.types import Patch

# frames a mask is worth estimating from: with a handful, a scene pixel may not have changed yet
MIN_FIXED_IMAGES = 10


def fixed_pixels(images: Sequence[np.ndarray], relative_std: float = 0.25) -> np.ndarray:
    """Pixels whose grey level hardly changes over ``images`` (frames of a moving camera).

    Parameters
    ----------
    images : sequence of ndarray
        Frames of one camera, all of one size (grey or colour).
    relative_std : float
        A pixel is fixed when its grey level's standard deviation over the frames is below this
        fraction of the median pixel's.  Scene pixels of a moving camera vary by tens of grey
        levels, a lens rim by a few.  The median pixel must be a scene pixel: the camera's pixels
        must be fewer than half of the frame (otherwise the threshold falls to a camera pixel's own
        small variation, and few or none are found).

    Returns
    -------
    ndarray of bool, shape (h, w)
    """
    if len(images) < 2:
        raise ValueError(f"need at least 2 images to tell fixed pixels, got {len(images)}")
    shapes = {np.asarray(im).shape[:2] for im in images}
    if len(shapes) > 1:
        raise ValueError(f"images of different sizes {sorted(shapes)}")
    # running sums (float64) instead of a stack: memory of two images whatever the sequence length
    total = np.zeros(next(iter(shapes)), np.float64)
    squares = np.zeros_like(total)
    for im in images:
        g = grey(im).astype(np.float64)
        total += g
        squares += g * g
    n = len(images)
    std = np.sqrt(np.maximum(squares / n - (total / n) ** 2, 0.0))
    return std < relative_std * float(np.median(std))


def camera_pixels(images: Sequence[np.ndarray], relative_std: float = 0.25) -> np.ndarray | None:
    """:func:`fixed_pixels` of ``images`` when they can tell: at least ``MIN_FIXED_IMAGES`` frames
    of one size; None otherwise (no pixel is taken for the camera's)."""
    sizes = {np.asarray(im).shape[:2] for im in images}
    if len(images) < MIN_FIXED_IMAGES or len(sizes) != 1:
        return None
    return fixed_pixels(images, relative_std)


def fixed_fraction(patch: Patch, fixed: np.ndarray) -> float:
    """Fraction of ``patch``'s pixels (its footprint in the image) that lie on ``fixed`` pixels.

    The part of the footprint outside the image counts as not fixed (the patch sampler repeats
    the border pixels there), so a region hanging over an image corner that is the camera's
    counts only its inside part.
    """
    n = patch.pixels.shape[0]
    inside = cv2.warpAffine(fixed.astype(np.float32), patch.image_T_patch[:2].astype(np.float64), (n, n),
                            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0.0)  # fmt: skip
    return float(inside.mean())
