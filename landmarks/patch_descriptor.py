"""The "patch" descriptor: a low-resolution pyramid level of the normalised patch.

Seed 001 finds tentative matches by normalised cross-correlation of a low-resolution level of the
Gaussian pyramid of the 60x60 patches.  Zero-mean, unit-norm pixels of that level turn the NCC of
two patches into the dot product of their descriptors, so a vector index can search them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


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
    """Unit-norm, zero-mean descriptor of one normalised patch; dot products are NCC values."""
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
