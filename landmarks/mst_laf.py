"""Salient regions as clusters of interest points, normalised by local affine frames.

A first implementation of the landmark detector of Fraundorfer, Bischof and Ober, "Natural,
Salient Image Patches for Robot Localization" (seed 001):

1. interest points: the local standard deviation (3x3) of the logarithmic Harris cornerness,
   cornerness <= 1 set to zero; the ``num_points`` highest pixels are kept (Sec. 2.3);
2. clustering: a minimum spanning tree over the points, split by removing *inconsistent* edges,
   those longer than a local, self-adaptive threshold (Zahn; Sec. 2.1);
3. local affine frame: an ellipse from the covariance of each cluster, and the affine map taking
   it to the unit circle; the region is resampled into a 60x60 patch (Sec. 2.2).

The unit circle leaves a rotation free.  This implementation fixes it by keeping the image's
vertical direction vertical in the patch (the Cholesky factor of the ellipse matrix): a
robot-mounted camera is upright, and an upright frame keeps look-alike regions of different
orientation apart, which a rotation-invariant frame would merge.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from landmarks.types import Patch, Region

DETECTOR_NAME = "mst-laf"


@dataclass(frozen=True)
class MstLafParams:
    """Parameters of the MST/LAF detector.

    Attributes
    ----------
    num_points : int
        N, the number of interest points kept per image (the paper leaves N open). Scaled with
        the image area relative to 320x240.
    harris_k : float
        Harris and Stephens' constant.
    derivative_sigma, integration_sigma : float
        Gaussian scales of the structure tensor, in pixels.
    nms_radius : int
        If > 0, interest points must be local maxima of the cornerness variation in a window of
        this radius.  0 (default) keeps the raw top-N pixels as in the paper; the clustering
        below relies on their density.
    knn : int
        k, the neighbours whose mean distance gives a node's local edge threshold (Zahn rule).
    inconsistency_factor : float
        An MST edge is inconsistent when longer than this factor times the local threshold T
        (mean distance to the k nearest neighbours) of both its end nodes; 1 is the paper's rule.
    min_cluster_size : int
        Clusters with fewer points are dropped.
    min_radius, max_radius_fraction : float
        Accepted region radius: at least ``min_radius`` pixels, at most this fraction of the
        image height.
    max_elongation : float
        Largest accepted ratio of the ellipse axes.
    ellipse_scale : float
        The region ellipse is the covariance ellipse scaled by this factor (2 covers a uniform
        cluster; more adds context around it).
    patch_size : int
        Side of the normalised patch (60 in the paper).
    """

    num_points: int = 3000
    harris_k: float = 0.04
    derivative_sigma: float = 1.0
    integration_sigma: float = 1.5
    nms_radius: int = 0
    knn: int = 10
    inconsistency_factor: float = 1.0
    min_cluster_size: int = 8
    min_radius: float = 6.0
    max_radius_fraction: float = 0.3
    max_elongation: float = 4.0
    ellipse_scale: float = 2.5
    patch_size: int = 60


def cornerness_variation(image: np.ndarray, params: MstLafParams = MstLafParams()) -> np.ndarray:
    """Local standard deviation (3x3) of the log Harris cornerness, as float32 (H, W)."""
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


def interest_points(image: np.ndarray, params: MstLafParams = MstLafParams()) -> np.ndarray:
    """The N strongest cornerness-variation pixels, (n, 2) as (x, y)."""
    v = cornerness_variation(image, params)
    border = 4
    v[:border, :] = 0
    v[-border:, :] = 0
    v[:, :border] = 0
    v[:, -border:] = 0
    if params.nms_radius > 0:
        size = 2 * params.nms_radius + 1
        local_max = cv2.dilate(v, np.ones((size, size), np.uint8))
        v = np.where((v >= local_max) & (v > 0), v, 0.0)
    n = round(params.num_points * image.size / (320 * 240))
    flat = v.ravel()
    n = min(n, int(np.count_nonzero(flat)))
    if n == 0:
        return np.zeros((0, 2))
    idx = np.argpartition(-flat, n - 1)[:n]
    ys, xs = np.unravel_index(idx, v.shape)
    return np.stack([xs, ys], axis=1).astype(float)


def mst_clusters(points: np.ndarray, params: MstLafParams = MstLafParams()) -> list[np.ndarray]:
    """Zahn clustering: indices of the points of each cluster of at least ``min_cluster_size``."""
    n = len(points)
    if n < max(params.min_cluster_size, 2):
        return []
    k = min(params.knn, n - 1)
    tree = cKDTree(points)
    # The MST of the k-NN graph equals the full MST's edges between near points, and long
    # edges are cut anyway; the sparse graph keeps this O(n log n).
    dist, nbr = tree.query(points, k=k + 1)
    dist, nbr = dist[:, 1:], nbr[:, 1:]
    local = dist.mean(axis=1)
    rows = np.repeat(np.arange(n), k)
    graph = coo_matrix((dist.ravel() + 1e-9, (rows, nbr.ravel())), shape=(n, n)).tocsr()
    mst = minimum_spanning_tree(graph).tocoo()
    limit = params.inconsistency_factor * np.maximum(local[mst.row], local[mst.col])
    keep = mst.data <= limit
    forest = coo_matrix((np.ones(keep.sum()), (mst.row[keep], mst.col[keep])), shape=(n, n))
    _, labels = connected_components(forest, directed=False)
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    return [c for c in np.split(order, splits) if len(c) >= params.min_cluster_size]


def detect(image: np.ndarray, params: MstLafParams | None = None) -> list[Region]:
    """Detect MST/LAF regions in a grey image.

    Parameters
    ----------
    image : ndarray, shape (H, W), uint8
        Grey image.
    params : MstLafParams, optional
        Defaults follow seed 001 where it gives values.

    Returns
    -------
    list of Region
        Regions with ``center`` (x, y) and ``scale`` (radius, pixels) in image coordinates.
    """
    params = params or MstLafParams()
    points = interest_points(image, params)
    regions = []
    max_radius = params.max_radius_fraction * image.shape[0]
    for cluster in mst_clusters(points, params):
        pts = points[cluster]
        center = pts.mean(axis=0)
        cov = np.cov(pts.T) + np.eye(2) * 0.25
        shape = cov * params.ellipse_scale**2
        evals = np.linalg.eigvalsh(shape)
        radius = float(np.sqrt(np.sqrt(evals[0] * evals[1])))
        if radius < params.min_radius or radius > max_radius:
            continue
        if np.sqrt(evals[1] / evals[0]) > params.max_elongation:
            continue
        regions.append(
            Region(
                center=center, shape=shape, scale=radius, saliency=float(len(cluster)), detector=DETECTOR_NAME
            )
        )
    regions.sort(key=lambda r: -r.saliency)
    return regions


def normalise(image: np.ndarray, region: Region, patch_size: int = 60) -> Patch:
    """Resample ``region`` into an upright ``patch_size`` square (its ellipse -> inscribed circle)."""
    m = np.linalg.cholesky(region.shape)  # lower triangular: keeps the vertical axis vertical
    half = patch_size / 2.0
    c = (patch_size - 1) / 2.0
    a = m / half
    image_T_patch = np.eye(3)
    image_T_patch[:2, :2] = a
    image_T_patch[:2, 2] = region.center - a @ np.array([c, c])
    src = image
    zoom_out = np.sqrt(abs(np.linalg.det(a)))
    if zoom_out > 1.5:  # anti-alias before shrinking a large region
        src = cv2.GaussianBlur(image, (0, 0), 0.5 * zoom_out)
    pixels = cv2.warpAffine(
        src.astype(np.float32),
        image_T_patch[:2],
        (patch_size, patch_size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return Patch(pixels=pixels, image_T_patch=image_T_patch)
