"""The "patch" descriptor: a low-resolution pyramid level of the normalized patch.

Seed 001 (Fraundorfer, Bischof and Ober's natural salient patches) finds tentative matches by
normalized cross-correlation of a low-resolution level of the Gaussian pyramid of the 60x60 patches.
Zero-mean, unit-norm pixels of that level turn the NCC of two patches into the dot product of their
descriptors, so a vector index can search them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from landmarks.sift_kernel import sift_descriptors


@dataclass(frozen=True)
class PatchDescriptorParams:
    """Parameters of the patch descriptor.

    Attributes
    ----------
    pyramid_levels : int
        Number of ``pyrDown`` steps from the 60x60 patch (2 gives 15x15 = 225 values).
    """

    pyramid_levels: int = 2


def describe_patch(pixels: np.ndarray, params: PatchDescriptorParams = PatchDescriptorParams()) -> np.ndarray:
    """Unit-norm, zero-mean descriptor of one normalized patch; dot products are NCC values."""
    p = pixels.astype(np.float32)
    for _ in range(params.pyramid_levels):
        p = cv2.pyrDown(p)
    v = p.ravel().astype(np.float64)
    v -= v.mean()
    norm = np.linalg.norm(v)
    return v / norm if norm > 1e-9 else v


def patch_contrast(pixels: np.ndarray) -> float:
    """Standard deviation of the patch grey values (flat patches cannot be matched by NCC)."""
    return float(np.std(pixels))


def describe_patch_sift(pixels: np.ndarray) -> np.ndarray:
    """Gradient-orientation histogram (SIFT, Lowe, IJCV 2004) of one normalized patch, unit norm.

    One 128-D SIFT descriptor (OpenCV's, computed by :func:`landmarks.sift_kernel.sift_descriptors`
    for many patches at once) at the centre of the patch, covering it, in the patch's
    own upright frame: the region's normalization (its local affine frame, seed 001) has already
    removed scale, shear and rotation, as for affine-covariant regions described by SIFT
    (Mikolajczyk & Schmid, IJCV 2004).  The square root of the L1-normalized histogram
    ("RootSIFT", Arandjelovic & Zisserman, CVPR 2012) is returned, so that the dot product of two
    descriptors is the Hellinger kernel of their histograms, 1 for identical patches.  Gradients
    tolerate the illumination and exposure changes between two walks far better than raw grey
    values do (docs/results/loops.md).
    """
    return _root_sift([pixels])[0]


def _root_sift(pixels: Sequence[np.ndarray]) -> np.ndarray:
    # OpenCV's 4x4 grid has cells of 3 * size / 2 pixels (SIFT_DESCR_SCL_FCTR times the
    # keypoint's scale, size / 2): size = n / 6 spreads the grid over the n-pixel patch
    # (landmarks.sift_kernel; a size of 2n/3 would make the grid four times the patch and leave
    # 12 of its 16 cells empty).
    v = sift_descriptors(pixels).astype(np.float64)
    total = v.sum(axis=1, keepdims=True)
    return np.sqrt(v / np.where(total > 0, total, 1.0))


PATCH_DESCRIPTORS = {"patch": (describe_patch, 225), "sift": (describe_patch_sift, 128)}
_BATCHED = {"sift": _root_sift}  # descriptors computed for all the patches at once


def describe_patches(pixels: Sequence[np.ndarray], method: str = "patch") -> np.ndarray:
    """One row per normalized patch: ``"patch"`` (:func:`describe_patch`) or ``"sift"``
    (:func:`describe_patch_sift`); an empty (0, d) array for no patches."""
    try:
        describe, width = PATCH_DESCRIPTORS[method]
    except KeyError:
        raise ValueError(f"{method!r} is not a patch descriptor; choose 'patch' or 'sift'") from None
    if not len(pixels):
        return np.zeros((0, width))
    if method in _BATCHED:
        return _BATCHED[method](pixels)
    return np.stack([describe(p) for p in pixels])
