"""The location database: learned landmarks and a vector index over their descriptors.

Similarity is on the NCC scale (1 identical, about 0 unrelated): for the unit-norm "patch"
descriptor a dot product, the normalised cross-correlation of the low-resolution patches (seed
001); for seed 000's 48-D "gabor" descriptor ``1 - d / 55`` of its normalised distance ``d``, with
the database's per-component scales ``alphas`` (:func:`landmarks.classify.descriptor_similarities`).
The index is an exact numpy matrix product over every descriptor row, reduced to the best row
per landmark: at the sizes of one building's map it answers a keyframe's 30 query regions
against 1000 landmarks in about a millisecond (docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks.classify import descriptor_similarities
from landmarks.types import Landmark


@dataclass(frozen=True)
class TentativeMatch:
    """A query region whose descriptor is close to one of a landmark's (row ``view``)."""

    query_index: int
    landmark_index: int
    similarity: float
    view: int = 0


class LocationDatabase:
    """Landmarks with the keyframes and places where they were learned.

    Every descriptor row of every landmark is indexed; a landmark's similarity to a query is the
    best over its rows.

    Parameters
    ----------
    descriptor : {"patch", "gabor"}
        The descriptor of the stored rows.
    alphas : ndarray, shape (48,), optional
        "gabor": the per-component standard deviations of the distance (seed 000), fitted once
        on a reference set (:func:`landmarks.gabor.fit_alphas`) and stored with the map so that
        distances are the same after a reload.
    """

    def __init__(self, descriptor: str = "patch", alphas: np.ndarray | None = None) -> None:
        self.descriptor = descriptor
        self.alphas = alphas
        self.landmarks: list[Landmark] = []
        self._rows: list[np.ndarray] = []
        self._row_landmark: list[int] = []
        self._row_view: list[int] = []
        self._matrix: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.landmarks)

    def add(self, landmark: Landmark) -> int:
        """Add a landmark; returns its index in the database."""
        d = np.atleast_2d(np.asarray(landmark.descriptors, dtype=np.float64))
        if self._rows and d.shape[1:] != self._rows[0].shape:
            raise ValueError(
                f"descriptors of landmark {landmark.id} have {d.shape[1]} dimensions, expected "
                f"{self._rows[0].shape[0]}"
            )
        index = len(self.landmarks)
        self.landmarks.append(landmark)
        for v, row in enumerate(d):
            self._rows.append(row)
            self._row_landmark.append(index)
            self._row_view.append(v)
        self._matrix = None
        return index

    @property
    def descriptors(self) -> np.ndarray:
        """All descriptor rows as one (rows, d) matrix."""
        if self._matrix is None:
            self._matrix = np.stack(self._rows) if self._rows else np.zeros((0, 0))
        return self._matrix

    def _row_similarities(self, descriptors: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(np.asarray(descriptors, dtype=np.float64))
        if not self._rows or q.shape[0] == 0:
            return np.zeros((q.shape[0], 0))
        if self.descriptor == "patch":
            return q @ self.descriptors.T
        return descriptor_similarities(q, self.descriptors, self.descriptor, self.alphas)

    def _starts(self) -> np.ndarray:
        """First row of each landmark (rows are stored landmark by landmark)."""
        return np.flatnonzero(np.diff(np.r_[-1, self._row_landmark]))

    def similarities(self, descriptors: np.ndarray) -> np.ndarray:
        """Similarity (q, n) of query descriptors to every landmark (best over its rows)."""
        rows = self._row_similarities(descriptors)
        if rows.shape[1] == 0:
            return np.zeros((rows.shape[0], len(self.landmarks)))
        return np.maximum.reduceat(rows, self._starts(), axis=1)

    def query(
        self,
        descriptors: np.ndarray,
        *,
        min_similarity: float,
        top_k: int = 3,
        allowed: np.ndarray | None = None,
    ) -> list[TentativeMatch]:
        """Tentative matches: for each query row, its ``top_k`` landmarks above ``min_similarity``.

        Parameters
        ----------
        descriptors : ndarray, shape (q, d)
        min_similarity : float
            T_A of seed 001: the correlation a tentative match needs.
        top_k : int
            Landmarks kept per query region.
        allowed : ndarray of bool, shape (n,), optional
            Landmarks that may be returned (e.g. not learned in the last few metres).
        """
        rows = self._row_similarities(descriptors)
        if rows.size == 0:
            return []
        starts = self._starts()
        sim = np.maximum.reduceat(rows, starts, axis=1)
        ends = np.r_[starts[1:], rows.shape[1]]
        if allowed is not None:
            sim = np.where(allowed[None, :], sim, -np.inf)
        k = min(top_k, sim.shape[1])
        best = np.argpartition(-sim, k - 1, axis=1)[:, :k]
        out = []
        for q in range(sim.shape[0]):
            for j in best[q]:
                if sim[q, j] >= min_similarity:
                    view = int(np.argmax(rows[q, starts[j] : ends[j]]))
                    out.append(TentativeMatch(q, int(j), float(sim[q, j]), view))
        out.sort(key=lambda m: -m.similarity)
        return out
