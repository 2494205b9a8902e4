"""Salient-patch landmarks: detection, description, verification and the location database.

Public entry points (see docs/architecture.md): :func:`detect_regions`,
:func:`describe_regions`, :func:`extract_patches` and :class:`LocationDatabase`.

Two methods of each kind, one from each of the two papers this toolkit starts from: seed 001's
(Fraundorfer, Bischof and Ober's natural salient patches) ``"mst-laf"`` regions with the ``"patch"``
descriptor (unit norm, dot products are NCC), and seed 000's (Kadir–Brady salient regions with Gabor
descriptors) ``"kadir-brady"`` regions with the ``"gabor"`` descriptor (48 Gabor texture features,
compared by :func:`landmarks.gabor.gabor_distance` with the alphas of a reference set;
:mod:`landmarks.analysis.distinctiveness`, :mod:`landmarks.analysis.reliability` and
:mod:`landmarks.classify` hold the rest of seed 000's method).
"""

from __future__ import annotations

import numpy as np

from geometry.compat import alias_modules, renamed_attributes
from landmarks import gabor, kadir_brady, mst_laf
from landmarks.affine_frame import normalize
from landmarks.database import LocationDatabase, TentativeMatch
from landmarks.image import grey
from landmarks.location import LocationDecision, LocationDecisionParams, decide_location
from landmarks.patch_descriptor import describe_patches
from landmarks.recognition.place import PlaceAnswer
from landmarks.types import Landmark, Patch, Region
from landmarks.verify import MatchResult, VerifyParams, verify_match

DETECTORS = {"mst-laf": mst_laf.detect, "kadir-brady": kadir_brady.detect}
DESCRIPTORS = ("patch", "gabor", "sift")

# old module -> new module, for outside scripts written against the flat layout
MOVED_MODULES = {
    "landmarks.keyframe_recognition": "landmarks.recognition.keyframe",
    "landmarks.spatial": "landmarks.recognition.spatial",
    "landmarks.camera_mask": "landmarks.recognition.camera_mask",
    "landmarks.bow": "landmarks.recognition.bow",
    "landmarks.bow_vocabulary": "landmarks.recognition.bow_vocabulary",
    "landmarks.place": "landmarks.recognition.place",
    "landmarks.distinctiveness": "landmarks.analysis.distinctiveness",
    "landmarks.reliability": "landmarks.analysis.reliability",
    "landmarks.region_metrics": "landmarks.analysis.region_metrics",
}
alias_modules(MOVED_MODULES)
__getattr__ = renamed_attributes(__name__, {"normalise": "normalize"})

__all__ = [
    "DESCRIPTORS",
    "DETECTORS",
    "Landmark",
    "LocationDatabase",
    "LocationDecision",
    "LocationDecisionParams",
    "MatchResult",
    "Patch",
    "PlaceAnswer",
    "Region",
    "TentativeMatch",
    "VerifyParams",
    "decide_location",
    "describe_regions",
    "detect_regions",
    "extract_patches",
    "verify_match",
]


def detect_regions(image: np.ndarray, method: str = "mst-laf", params: object | None = None) -> list[Region]:
    """Detect salient regions.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Grey or BGR image.
    method : {"mst-laf", "kadir-brady"}
        Detector: seed 001's interest-point clusters (:mod:`landmarks.mst_laf`) or seed 000's
        scale saliency (:mod:`landmarks.kadir_brady`, circular regions).
    params : optional
        The detector's parameters dataclass (``MstLafParams`` or ``KadirBradyParams``); its
        defaults are the paper's values.

    Returns
    -------
    list of Region
        ``center`` (x, y) and ``scale`` (radius, pixels) in the input image's coordinates.
    """
    try:
        detector = DETECTORS[method]
    except KeyError:
        raise ValueError(f"unknown detector {method!r}; choose one of {sorted(DETECTORS)}") from None
    return detector(grey(image), params)


def extract_patches(image: np.ndarray, regions: list[Region], patch_size: int = 60) -> list[Patch]:
    """Normalize each region's local affine frame into an upright ``patch_size`` square."""
    g = grey(image)
    g_float = g.astype(np.float32)  # once, not per patch
    return [normalize(g, r, patch_size, image_float=g_float) for r in regions]


def describe_regions(
    image: np.ndarray, regions: list[Region], method: str = "patch", params: object | None = None
) -> np.ndarray:
    """One descriptor row per region.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Grey or BGR image, the one the regions' coordinates refer to (full resolution).
    regions : list of Region
    method : {"patch", "gabor", "sift"}
        ``"patch"``: seed 001's 15x15 level of the 60x60 normalized patch, zero-mean and unit
        norm (225 values; dot products are NCC similarities).  ``"gabor"``: seed 000's 48
        Manjunath–Ma features (:mod:`landmarks.gabor`); compare them with
        :func:`landmarks.gabor.gabor_distance` (smaller is more alike), never by dot products.
        ``"sift"``: not from the seeds: a RootSIFT histogram of the normalized patch
        (:func:`landmarks.patch_descriptor.describe_patch_sift`, 128 values, dot products are
        similarities), robust to the lighting changes between two walks.
    params : GaborParams, optional
        Parameters of the ``"gabor"`` descriptor.

    Returns
    -------
    ndarray, shape (len(regions), 225), (len(regions), 48) or (len(regions), 128)
    """
    if method not in DESCRIPTORS:
        raise ValueError(f"unknown descriptor {method!r}; choose one of {list(DESCRIPTORS)}")
    if method == "gabor":
        return gabor.describe(grey(image), regions, params)
    return describe_patches([p.pixels for p in extract_patches(image, regions)], method)
