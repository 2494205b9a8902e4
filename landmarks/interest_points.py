"""Interest points from the variation of the Harris cornerness.

Seed 001 (Fraundorfer, Bischof and Ober's natural salient patches), Sec. 2.3: for every pixel the
structure tensor gives the Harris and Stephens cornerness R; values R <= 1 are set to zero and the
rest replaced by log R; the standard deviation of that log cornerness over a 3x3 mask is the
interest value, and the N highest pixels are the interest points.  Pixels whose cornerness varies
over several orders of magnitude in a small neighbourhood are selected without any global threshold
on the cornerness itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class InterestPointParams:
    """Parameters of the cornerness-variation interest points.

    Attributes
    ----------
    num_points : int
        N, interest points per 320x240 image; scaled with the image area (the paper leaves N
        open: 3000 at 320x240, 4 % of the pixels, lets the clusters of one textured structure
        join up).
    harris_k : float
        Harris and Stephens' constant.
    derivative_sigma, integration_sigma : float
        Gaussian scales of the structure tensor's derivatives and of its integration, pixels.
    nms_radius : int
        If > 0, points must be local maxima within this radius.  0 (default) keeps the raw
        top-N pixels as in the paper; the clustering relies on their density.
    border : int
        Pixels this close to the image border are never interest points.
    """

    num_points: int = 3000
    harris_k: float = 0.04
    derivative_sigma: float = 1.0
    integration_sigma: float = 1.5
    nms_radius: int = 0
    border: int = 4


def cornerness_variation(image: np.ndarray, params: InterestPointParams | None = None) -> np.ndarray:
    """Local standard deviation (3x3) of the log Harris cornerness, float32 (H, W)."""
    params = params or InterestPointParams()
    img = image.astype(np.float32)
    if params.derivative_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), params.derivative_sigma)
    ix = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    iy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    s = params.integration_sigma
    ixx = cv2.GaussianBlur(ix * ix, (0, 0), s)
    iyy = cv2.GaussianBlur(iy * iy, (0, 0), s)
    ixy = cv2.GaussianBlur(ix * iy, (0, 0), s)
    r = ixx * iyy - ixy * ixy - params.harris_k * (ixx + iyy) ** 2
    logr = np.where(r > 1.0, np.log(np.maximum(r, 1.0)), 0.0).astype(np.float32)
    mean = cv2.blur(logr, (3, 3))
    mean_sq = cv2.blur(logr * logr, (3, 3))
    return np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))


def interest_points(image: np.ndarray, params: InterestPointParams | None = None) -> np.ndarray:
    """The N pixels of highest cornerness variation, (n, 2) as (x, y)."""
    params = params or InterestPointParams()
    v = cornerness_variation(image, params)
    b = params.border
    v[:b, :] = 0
    v[-b:, :] = 0
    v[:, :b] = 0
    v[:, -b:] = 0
    if params.nms_radius > 0:
        size = 2 * params.nms_radius + 1
        local_max = cv2.dilate(v, np.ones((size, size), np.uint8))
        v = np.where((v >= local_max) & (v > 0), v, 0.0)
    flat = v.ravel()
    n = min(round(params.num_points * image.size / (320 * 240)), int(np.count_nonzero(flat)))
    if n == 0:
        return np.zeros((0, 2))
    # The n highest values, ties at the n-th broken by raster order, and the points in raster
    # order: argpartition alone picks among ties and orders its result by the sort's SIMD
    # implementation (AVX2 and AVX-512 builds of numpy differ), and the clustering's kNN graph
    # follows the order of the points.
    kth = _nth_largest(flat, n)
    above = np.flatnonzero(flat > kth)
    idx = np.concatenate([above, np.flatnonzero(flat == kth)[: n - above.size]])
    idx.sort()
    ys, xs = np.unravel_index(idx, v.shape)
    return np.stack([xs, ys], axis=1).astype(float)


def _nth_largest(values: np.ndarray, n: int) -> float:
    """The ``n``-th largest of ``values`` (1-D), exactly.

    A partition of the whole image (3 x 10^5 values) is most of the detector's selection time;
    every value at least the n-th largest is above a bound taken from a 1-in-16 sample at twice the
    rank, so only those (a few times n) are partitioned; a bound of 0 lets only the positive values
    through.  When fewer than n pass (a sample unlike the image), the whole array is partitioned.
    """
    stride = 16
    sample = values[::stride]
    rank = min(len(sample), 2 * n // stride + 1)
    if len(values) > 4 * n and rank < len(sample):
        bound = np.partition(sample, len(sample) - rank)[len(sample) - rank]
        # Flat images (upsampled ones most) have most cornerness at 0, the bound too: the
        # positive values then hold the n-th largest whenever there are n of them; a partition
        # of the whole array among hundreds of thousands of equal zeros is slow.
        above = values[values > 0] if bound == 0 else values[values >= bound]
        if len(above) >= n:
            return float(np.partition(above, len(above) - n)[len(above) - n])
    return float(np.partition(values, len(values) - n)[len(values) - n])
