"""Core landmark types: detected regions, normalized patches, learned landmarks."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Region:
    """A salient image region.

    Attributes
    ----------
    center : ndarray, shape (2,)
        (x, y) in the input image's pixel coordinates.
    shape : ndarray, shape (2, 2)
        Ellipse matrix ``S``: the region is ``{x : (x - c)^T S^-1 (x - c) <= 1}`` (covariance-like,
        in pixels squared).
    scale : float
        Radius in pixels (geometric mean of the ellipse semi-axes).
    saliency : float
        Detector score, larger is more salient.
    detector : str
        Name of the method that found it.
    """

    center: np.ndarray
    shape: np.ndarray
    scale: float
    saliency: float
    detector: str


@dataclass
class Patch:
    """A region resampled into a canonical frame.

    Attributes
    ----------
    pixels : ndarray, shape (n, n), float32
        The normalized patch (60x60 by default, seed 001).
    image_T_patch : ndarray, shape (3, 3)
        Affine map from patch pixel coordinates to image pixel coordinates.
    """

    pixels: np.ndarray
    image_T_patch: np.ndarray

    def to_image(self, xy_patch: np.ndarray) -> np.ndarray:
        """Map patch coordinates (n, 2) to image coordinates (n, 2)."""
        p = np.atleast_2d(xy_patch)
        return p @ self.image_T_patch[:2, :2].T + self.image_T_patch[:2, 2]


@dataclass
class Landmark:
    """A learned salient-patch landmark.

    Attributes
    ----------
    id : int
        Unique within a map.
    keyframe : int
        Keyframe id in which it was first seen (its anchor).
    region : Region
        The region in the anchor keyframe.
    patch : Patch
        Normalized patch in the anchor keyframe.
    descriptors : ndarray, shape (k, d)
        Unit-norm descriptors for the location database, one per view in which a detected
        region matched (row 0: the anchor view).
    view_transforms : ndarray, shape (k, 3, 3)
        For each descriptor row, the map from anchor-patch coordinates into the patch frame of
        the region it describes (identity for row 0): a query region matching row r gives the
        initial anchor-patch-to-image map ``query.image_T_patch @ view_transforms[r]``.
    observations : dict[int, ndarray]
        Keyframe id -> region centre (x, y) where the landmark was re-found.
    points_patch : ndarray, shape (m, 2)
        Verified interior points in patch coordinates.
    points_3d : ndarray, shape (m, 3)
        The same points triangulated, in the anchor camera frame (empty until known).
    place : str
        Optional place label of the sequence.
    distinctive : bool
        False once a look-alike of it is found elsewhere in the database.
    """

    id: int
    keyframe: int
    region: Region
    patch: Patch
    descriptors: np.ndarray
    view_transforms: np.ndarray = field(default_factory=lambda: np.eye(3)[None])
    observations: dict[int, np.ndarray] = field(default_factory=dict)
    points_patch: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    points_3d: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    place: str = ""
    distinctive: bool = True
