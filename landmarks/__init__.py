"""Salient-patch landmarks: detection, description, verification and the location database.

Public entry points (see DESIGN.md): :func:`detect_regions`, :func:`describe_regions`,
:func:`extract_patches` and :class:`LocationDatabase`.
"""

from __future__ import annotations

import numpy as np

from landmarks import mst_laf
from landmarks.affine_frame import normalise
from landmarks.database import LocationDatabase, TentativeMatch
from landmarks.location import LocationDecision, LocationDecisionParams, decide_location
from landmarks.patch_descriptor import describe_patch
from landmarks.types import Landmark, Patch, Region
from landmarks.verify import MatchResult, VerifyParams, verify_match

DETECTORS = {"mst-laf": mst_laf.detect}
DESCRIPTORS = ("patch",)

__all__ = [
    "DESCRIPTORS",
    "DETECTORS",
    "Landmark",
    "LocationDatabase",
    "LocationDecision",
    "LocationDecisionParams",
    "MatchResult",
    "Patch",
    "Region",
    "TentativeMatch",
    "VerifyParams",
    "decide_location",
    "describe_regions",
    "detect_regions",
    "extract_patches",
    "verify_match",
]


def _grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3:
        import cv2

        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"expected a grey (H, W) or colour (H, W, 3) image, got shape {image.shape}")
    return image


def detect_regions(image: np.ndarray, method: str = "mst-laf", params: object | None = None) -> list[Region]:
    """Detect salient regions.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Grey or BGR image.
    method : {"mst-laf"}
        Detector (``"kadir-brady"`` joins with seed 000's issue).
    params : optional
        The detector's parameters dataclass; its defaults are the paper's values.

    Returns
    -------
    list of Region
        ``center`` (x, y) and ``scale`` (radius, pixels) in the input image's coordinates.
    """
    try:
        detector = DETECTORS[method]
    except KeyError:
        raise ValueError(f"unknown detector {method!r}; choose one of {sorted(DETECTORS)}") from None
    return detector(_grey(image), params)


def extract_patches(image: np.ndarray, regions: list[Region], patch_size: int = 60) -> list[Patch]:
    """Normalise each region's local affine frame into an upright ``patch_size`` square."""
    grey = _grey(image)
    return [normalise(grey, r, patch_size) for r in regions]


def describe_regions(image: np.ndarray, regions: list[Region], method: str = "patch") -> np.ndarray:
    """One descriptor row per region (unit norm; dot products are similarities)."""
    if method not in DESCRIPTORS:
        raise ValueError(f"unknown descriptor {method!r}; choose one of {list(DESCRIPTORS)}")
    patches = extract_patches(image, regions)
    if not patches:
        return np.zeros((0, 225))
    return np.stack([describe_patch(p.pixels) for p in patches])
