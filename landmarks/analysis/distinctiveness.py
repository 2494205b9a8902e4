"""The distinctiveness filter: drop the regions of an image that have a near twin in it.

Seed 000 (Kadir–Brady salient regions with Gabor descriptors), sec. 3.3: "the regions found in the
image have to be matched against themselves and the ones which show only a small distance in feature
space are discarded.  This step will remove all salient regions with similar texture properties"
(look-alike doors, repeated tiles, a row of identical lamps).  Both members of a twin pair are
dropped: neither can be told from the other.

How the threshold is set.  Seed 000 reports (sec. 4.2-4.3), in its normalized Gabor distance:
look-alike regions of one image average 17.0 apart, distinctive ones 58.3; true matches between
views average 12.5 (max 19.98) and non-matches 135.2 (min 78.2).  A twin closer than the farthest
true re-observation of a region cannot be told from that re-observation, so the threshold is the
largest distance of true matches: the paper's 19.98 rounded, 20.  In our units (alphas fitted on
each data set's own regions, :func:`landmarks.gabor.fit_alphas`) unrelated regions lie about as
far apart as the paper's distinctive set, so the paper's scale carries over (the distributions
behind this choice: ``docs/results/seed000.md``); :func:`threshold_from_matches` sets the
threshold from a sequence's own true matches instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks.gabor import gabor_distance

__all__ = [
    "DistinctivenessParams",
    "distinctive_indices",
    "nearest_other_distance",
    "threshold_from_matches",
    "twin_mask",
]


@dataclass(frozen=True)
class DistinctivenessParams:
    """Parameters of the distinctiveness filter.

    Attributes
    ----------
    twin_distance : float
        A region whose nearest other region of the same image is closer than this (seed 000's
        normalized Gabor distance) is a look-alike and dropped: the largest true-match distance
        of seed 000, sec. 4.3 (19.98), rounded.
    """

    twin_distance: float = 20.0


def nearest_other_distance(descriptors: np.ndarray, alphas: np.ndarray) -> np.ndarray:
    """Distance (n,) from each region to the most similar *other* region of the same image
    (``inf`` for a lone region)."""
    d = gabor_distance(descriptors, descriptors, alphas)
    if len(d) == 0:
        return np.zeros(0)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


def twin_mask(
    descriptors: np.ndarray, alphas: np.ndarray, params: DistinctivenessParams | None = None
) -> np.ndarray:
    """True for every region (row) with a near twin among the other rows of the same image."""
    params = params or DistinctivenessParams()
    if not params.twin_distance >= 0:
        raise ValueError(f"twin_distance must be >= 0, got {params.twin_distance}")
    return nearest_other_distance(descriptors, alphas) < params.twin_distance


def distinctive_indices(
    descriptors: np.ndarray, alphas: np.ndarray, params: DistinctivenessParams | None = None
) -> np.ndarray:
    """Indices of the regions kept by the filter (those without a near twin), in order."""
    return np.flatnonzero(~twin_mask(descriptors, alphas, params))


def threshold_from_matches(match_distances: np.ndarray, quantile: float = 1.0) -> float:
    """A twin threshold from the distances of true matches of a sequence (seed 000's rule: the
    largest of them, ``quantile = 1``; a lower quantile ignores the worst outliers)."""
    d = np.asarray(match_distances, np.float64).ravel()
    if not len(d):
        raise ValueError("threshold_from_matches needs at least one true-match distance")
    if not 0 < quantile <= 1:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    return float(np.quantile(d, quantile))
