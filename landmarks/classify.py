"""Minimum-distance classification against the learned landmarks: seed 000's localization.

Seed 000 (Kadir–Brady salient regions with Gabor descriptors), sec. 3.3: "salient regions are
calculated in the actual image.  Then similar regions are discarded to gain only distinctive
regions.  The resulting regions are then classified using a minimum distance algorithm on the
learned set of landmarks.  The region with the minimum distance to a landmark in feature space will
be used to obtain a coarse position of the robot."

A landmark may hold several descriptor rows (one per view it was learned from, as
:class:`landmarks.LocationDatabase` stores them); its distance to a query is the smallest over its
rows.  :func:`descriptor_distances` is the descriptor-agnostic distance a pipeline needs to use
either descriptor ("patch": ``1 - NCC``; "gabor": seed 000's normalized distance), and
:func:`descriptor_similarities` the same as a similarity on the NCC scale (1 identical, about 0
unrelated), for code written around dot products of unit-norm descriptors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks.gabor import gabor_distance

__all__ = [
    "GABOR_UNRELATED_DISTANCE",
    "Classification",
    "ClassifyParams",
    "best_match",
    "classify",
    "descriptor_distances",
    "descriptor_similarities",
    "landmark_distances",
]


GABOR_UNRELATED_DISTANCE = 55.0
"""Mean Gabor distance of unrelated regions with alphas fitted on the data's own regions.

With each component scaled by its standard deviation, two unrelated regions differ by about
``2 / sqrt(pi)`` per component (independent Gaussian components), ``48 x 2 / sqrt(pi) = 54.2`` in
all; real data sets come out close to that (docs/results/seed000.md)."""


@dataclass(frozen=True)
class ClassifyParams:
    """Parameters of the minimum-distance classifier.

    Attributes
    ----------
    max_distance : float or None
        A query region farther than this from every landmark is left unclassified.  Seed 000
        classifies every distinctive region (None); a bound such as its smallest non-match
        distance (sec. 4.3: 78.2) or the twin threshold keeps unknown places unrecognized.
    """

    max_distance: float | None = None


@dataclass(frozen=True)
class Classification:
    """A query region assigned to its nearest landmark.

    Attributes
    ----------
    query : int
        Row of the query descriptors.
    landmark : int
        Index of the landmark (as in ``row_landmark``).
    row : int
        The landmark's descriptor row that was nearest.
    distance : float
    """

    query: int
    landmark: int
    row: int
    distance: float


def descriptor_distances(
    a: np.ndarray, b: np.ndarray, method: str = "gabor", alphas: np.ndarray | None = None
) -> np.ndarray:
    """Distance (n, m) between descriptor rows of either method; smaller is more alike.

    ``"gabor"``: seed 000's normalized L1 distance (needs ``alphas``); ``"patch"``: ``1 - a . b``,
    one minus the NCC of the unit-norm low-resolution patches (0 identical, 2 opposite);
    ``"sift"``: ``1 - a . b`` of RootSIFT vectors (0 identical, 1 disjoint histograms).
    """
    if method == "gabor":
        if alphas is None:
            raise ValueError("the gabor distance needs the alphas of a reference set (gabor.fit_alphas)")
        return gabor_distance(a, b, alphas)
    if method in ("patch", "sift"):
        a2, b2 = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
        if a2.shape[1] != b2.shape[1]:
            raise ValueError(f"descriptor widths differ: {a2.shape[1]} and {b2.shape[1]}")
        return 1.0 - a2 @ b2.T
    raise ValueError(f"unknown descriptor {method!r}; choose 'gabor', 'patch' or 'sift'")


def descriptor_similarities(
    a: np.ndarray,
    b: np.ndarray,
    method: str = "gabor",
    alphas: np.ndarray | None = None,
    unrelated: float = GABOR_UNRELATED_DISTANCE,
) -> np.ndarray:
    """Similarity (n, m) on the NCC scale: ``"patch"``: ``a . b`` (the NCC itself); ``"gabor"``:
    ``1 - d / unrelated``, 1 for identical features, about 0 for unrelated regions (negative
    beyond).  Seed 000's match bound ``d <= 20`` is a similarity >= 0.636."""
    if method == "gabor":
        return 1.0 - descriptor_distances(a, b, method, alphas) / unrelated
    return 1.0 - descriptor_distances(a, b, method, alphas)


def landmark_distances(
    query: np.ndarray,
    rows: np.ndarray,
    row_landmark: np.ndarray,
    alphas: np.ndarray | None = None,
    method: str = "gabor",
) -> tuple[np.ndarray, np.ndarray]:
    """Distance of every query row to every landmark, the minimum over the landmark's rows.

    Parameters
    ----------
    query : ndarray, shape (q, d)
    rows : ndarray, shape (r, d)
        Descriptor rows of all landmarks.
    row_landmark : ndarray of int, shape (r,)
        Landmark index of each row (landmarks ``0 .. max``; a landmark without rows is at inf).
    alphas : ndarray, optional
        Needed for ``method="gabor"``.

    Returns
    -------
    distances : ndarray, shape (q, n_landmarks)
    nearest_row : ndarray of int, shape (q, n_landmarks)
        The row achieving each minimum (-1 where a landmark has no rows).
    """
    owner = np.asarray(row_landmark, np.int64).ravel()
    q = np.atleast_2d(np.asarray(query, np.float64))
    if len(owner) != len(np.atleast_2d(rows)) or (len(owner) and owner.min() < 0):
        raise ValueError("row_landmark needs one non-negative landmark index per descriptor row")
    n = int(owner.max()) + 1 if len(owner) else 0
    dist = np.full((len(q), n), np.inf)
    nearest = np.full((len(q), n), -1, np.int64)
    if not len(owner) or not len(q):
        return dist, nearest
    d = descriptor_distances(q, rows, method, alphas)
    order = np.argsort(owner, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(owner[order]) != 0])
    present = owner[order][starts]
    ds = d[:, order]
    dist[:, present] = np.minimum.reduceat(ds, starts, axis=1)
    # the row of each minimum: first row of the landmark whose distance equals it
    ends = np.r_[starts[1:], len(order)]
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        nearest[:, present[k]] = order[s + np.argmin(ds[:, s:e], axis=1)]
    return dist, nearest


def classify(
    query: np.ndarray,
    rows: np.ndarray,
    row_landmark: np.ndarray,
    alphas: np.ndarray | None = None,
    params: ClassifyParams | None = None,
    method: str = "gabor",
) -> list[Classification]:
    """Each query region's nearest landmark (within ``max_distance``), by increasing distance."""
    params = params or ClassifyParams()
    dist, nearest = landmark_distances(query, rows, row_landmark, alphas, method)
    out = []
    if dist.shape[1] == 0:
        return out
    best = dist.argmin(axis=1)
    for qi, lm in enumerate(best):
        d = float(dist[qi, lm])
        if not np.isfinite(d) or (params.max_distance is not None and d > params.max_distance):
            continue
        out.append(Classification(qi, int(lm), int(nearest[qi, lm]), d))
    out.sort(key=lambda c: c.distance)
    return out


def best_match(
    query: np.ndarray,
    rows: np.ndarray,
    row_landmark: np.ndarray,
    alphas: np.ndarray | None = None,
    params: ClassifyParams | None = None,
    method: str = "gabor",
) -> Classification | None:
    """The single query region and landmark at minimum distance (seed 000's coarse position)."""
    found = classify(query, rows, row_landmark, alphas, params, method)
    return found[0] if found else None
