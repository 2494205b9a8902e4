"""Image conventions shared by the landmark methods."""

from __future__ import annotations

import cv2
import numpy as np


def grey(image: np.ndarray, *, require_uint8: bool = False) -> np.ndarray:
    """The (H, W) grey image of a grey or BGR colour image.

    Raises ValueError for any other shape, and (with ``require_uint8``) for a non-8-bit image.
    """
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"expected a grey (H, W) or colour (H, W, 3) image, got shape {image.shape}")
    if require_uint8 and image.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit image, got {image.dtype}")
    return image
