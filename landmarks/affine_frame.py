"""Local affine frames: a cluster's ellipse, normalized to a circle in a 60x60 patch.

Seed 001 (Fraundorfer, Bischof and Ober's natural salient patches), Sec. 2.2: the ellipse comes
from the covariance of the cluster's points; the affine map taking it to the
unit circle, scaled to the patch, resamples the region into a fixed-size patch in which
corresponding planar regions of different views can be compared directly.

The unit circle leaves a rotation free.  Two choices are offered:

- ``"upright"`` (default): the image's vertical direction stays vertical in the patch (the
  Cholesky factor of the ellipse matrix).  A robot-mounted camera is upright, so this is exact for
  it, costs nothing, and keeps look-alike structures of different orientation apart;
- ``"gradient"``: the patch is rotated so that its dominant gradient orientation (the peak of a
  36-bin magnitude-weighted histogram) points along +x, for hand-held or rolling cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from geometry.compat import renamed_attributes
from landmarks.types import Patch, Region

ORIENTATIONS = ("upright", "gradient")


@dataclass(frozen=True)
class AffineFrameParams:
    """Parameters of the local affine frame.

    Attributes
    ----------
    ellipse_scale : float
        The region ellipse is the points' covariance ellipse scaled by this factor (2 just covers
        a uniform cluster; more adds context).
    patch_size : int
        Side of the normalized patch (60 in the paper).
    orientation : {"upright", "gradient"}
        How the rotation left free by the circle is fixed.
    """

    ellipse_scale: float = 2.5
    patch_size: int = 60
    orientation: str = "upright"


def ellipses_from_clusters(
    points: np.ndarray, clusters: list[np.ndarray], scale: float = 2.5
) -> tuple[np.ndarray, np.ndarray]:
    """Centre (C, 2) and ellipse matrix (C, 2, 2) of every cluster (indices into ``points``): the
    cluster's covariance times ``scale**2``, with a quarter-pixel variance added so that a cluster
    along one pixel row has an ellipse.  All clusters at once: a frame has hundreds, and a
    ``numpy.cov`` per cluster cost more than the clustering's arithmetic."""
    if not clusters:
        return np.zeros((0, 2)), np.zeros((0, 2, 2))
    sizes = np.array([len(c) for c in clusters])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    pts = np.asarray(points, dtype=float)[np.concatenate(clusters)]
    centres = np.add.reduceat(pts, starts, axis=0) / sizes[:, None]
    d = pts - np.repeat(centres, sizes, axis=0)
    outer = d[:, :, None] * d[:, None, :]
    cov = np.add.reduceat(outer, starts, axis=0) / (sizes - 1)[:, None, None] + np.eye(2) * 0.25
    return centres, cov * scale**2


def dominant_orientation(pixels: np.ndarray) -> float:
    """Angle (radians) of the peak of the magnitude-weighted gradient orientation histogram.

    36 bins, smoothed, and the peak interpolated by a parabola through it and its neighbours.
    """
    gx = cv2.Sobel(pixels, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(pixels, cv2.CV_32F, 0, 1, ksize=3)
    mag, ang = cv2.cartToPolar(gx, gy)
    hist, edges = np.histogram(ang, bins=36, range=(0, 2 * np.pi), weights=mag)
    hist = np.convolve(np.r_[hist[-1], hist, hist[0]], [0.25, 0.5, 0.25], mode="valid")
    k = int(np.argmax(hist))
    left, mid, right = hist[k - 1], hist[k], hist[(k + 1) % len(hist)]
    den = left - 2 * mid + right
    offset = 0.5 * (left - right) / den if den < 0 else 0.0  # parabola through the peak
    return float(edges[k] + (0.5 + offset) * (edges[1] - edges[0]))


def patch_frame(region: Region, patch_size: int = 60, rotation: float = 0.0) -> np.ndarray:
    """3x3 affine map from patch pixels to image pixels: the patch's inscribed circle -> the ellipse."""
    m = np.linalg.cholesky(region.shape)  # lower triangular: keeps the vertical axis vertical
    if rotation:
        c, s = np.cos(rotation), np.sin(rotation)
        m = m @ np.array([[c, -s], [s, c]])
    half = patch_size / 2.0
    centre = (patch_size - 1) / 2.0
    a = m / half
    image_T_patch = np.eye(3)
    image_T_patch[:2, :2] = a
    image_T_patch[:2, 2] = region.center - a @ np.array([centre, centre])
    return image_T_patch


def resample(
    image: np.ndarray, image_T_patch: np.ndarray, patch_size: int = 60, image_float: np.ndarray | None = None
) -> np.ndarray:
    """The patch (float32) seen through ``image_T_patch``, low-passed when it shrinks the image.

    ``image_float``: ``image`` as float32, when the caller resamples many patches of one image
    (converting the whole image costs more than the warp of a patch).
    """
    zoom_out = np.sqrt(abs(np.linalg.det(image_T_patch[:2, :2])))
    if zoom_out > 1.5:  # anti-alias before shrinking a large region
        src = cv2.GaussianBlur(image, (0, 0), 0.5 * zoom_out).astype(np.float32)
    else:
        src = image.astype(np.float32) if image_float is None else image_float
    return cv2.warpAffine(
        src,
        image_T_patch[:2],
        (patch_size, patch_size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def normalize(
    image: np.ndarray,
    region: Region,
    patch_size: int = 60,
    orientation: str = "upright",
    image_float: np.ndarray | None = None,
) -> Patch:
    """Resample ``region`` into a ``patch_size`` square in which its ellipse is the inscribed circle.

    ``image_float``: ``image`` as float32, if the caller has it (:func:`resample`).
    """
    if orientation not in ORIENTATIONS:
        raise ValueError(f"unknown orientation {orientation!r}; choose one of {ORIENTATIONS}")
    image_T_patch = patch_frame(region, patch_size)
    pixels = resample(image, image_T_patch, patch_size, image_float)
    if orientation == "gradient":
        image_T_patch = patch_frame(region, patch_size, dominant_orientation(pixels))
        pixels = resample(image, image_T_patch, patch_size, image_float)
    return Patch(pixels=pixels, image_T_patch=image_T_patch)


__getattr__ = renamed_attributes(__name__, {"normalise": "normalize"})
