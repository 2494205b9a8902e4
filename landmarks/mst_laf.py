"""The "mst-laf" detector: clusters of interest points, normalized by local affine frames.

Seed 001, Fraundorfer, Bischof and Ober, "Natural, Salient Image Patches for Robot Localization":

1. interest points from the variation of the log Harris cornerness (:mod:`landmarks.interest_points`);
2. Zahn minimum-spanning-tree clustering (:mod:`landmarks.mst_clustering`);
3. an ellipse per cluster and its local affine frame, resampled into 60x60 patches
   (:mod:`landmarks.affine_frame`).

Clusters whose ellipse is too small to hold a patch's worth of texture, too large to be a local
planar patch, or too elongated to define a frame are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from landmarks.affine_frame import AffineFrameParams, ellipses_from_clusters
from landmarks.interest_points import InterestPointParams, interest_points
from landmarks.mst_clustering import ZahnParams, mst_clusters
from landmarks.types import Region

DETECTOR_NAME = "mst-laf"

__all__ = ["DETECTOR_NAME", "MstLafParams", "detect", "interest_points", "mst_clusters"]


@dataclass(frozen=True)
class MstLafParams:
    """Parameters of the MST/LAF detector.

    Attributes
    ----------
    points : InterestPointParams
    clustering : ZahnParams
    frame : AffineFrameParams
    min_radius : float
        Smallest region radius (geometric mean of the semi-axes), pixels.
    max_radius_fraction : float
        Largest region radius, as a fraction of the image height.
    max_elongation : float
        Largest ratio of the ellipse axes.
    """

    points: InterestPointParams = field(default_factory=InterestPointParams)
    clustering: ZahnParams = field(default_factory=ZahnParams)
    frame: AffineFrameParams = field(default_factory=AffineFrameParams)
    min_radius: float = 6.0
    max_radius_fraction: float = 0.3
    max_elongation: float = 4.0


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
        Regions with ``center`` (x, y) and ``scale`` (radius, pixels) in image coordinates,
        strongest (most points) first.
    """
    params = params or MstLafParams()
    points = interest_points(image, params.points)
    regions = []
    max_radius = params.max_radius_fraction * image.shape[0]
    clusters = mst_clusters(points, params.clustering)
    centres, shapes = ellipses_from_clusters(points, clusters, params.frame.ellipse_scale)
    evals = np.linalg.eigvalsh(shapes) if len(clusters) else np.zeros((0, 2))
    for cluster, center, shape, (small, large) in zip(clusters, centres, shapes, evals, strict=True):
        radius = float(np.sqrt(np.sqrt(small * large)))
        if radius < params.min_radius or radius > max_radius:
            continue
        if np.sqrt(large / small) > params.max_elongation:
            continue
        regions.append(Region(center, shape, radius, float(len(cluster)), DETECTOR_NAME))
    regions.sort(key=lambda r: -r.saliency)
    return regions
