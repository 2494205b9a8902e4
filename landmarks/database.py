"""The location database: learned landmarks and a vector index over their descriptors.

Descriptors are unit-norm, so similarity is a dot product (for the "patch" descriptor it is the
normalised cross-correlation of the low-resolution patches, seed 001).  The index is an exact
numpy matrix product: at the sizes of one building's map (thousands of landmarks) it answers a
keyframe's query in well under a millisecond.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    """

    def __init__(self) -> None:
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

    def similarities(self, descriptors: np.ndarray) -> np.ndarray:
        """Similarity (q, n) of query descriptors to every landmark (best over its rows)."""
        best, _ = self._landmark_similarities(descriptors)
        return best

    def _landmark_similarities(self, descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = np.atleast_2d(np.asarray(descriptors, dtype=np.float64))
        n = len(self.landmarks)
        if not n or q.shape[0] == 0:
            return np.zeros((q.shape[0], n)), np.zeros((q.shape[0], n), dtype=int)
        rows = q @ self.descriptors.T
        owner = np.asarray(self._row_landmark)
        best = np.full((q.shape[0], n), -np.inf)
        np.maximum.at(best, (slice(None), owner), rows)
        # The row achieving the best similarity of each landmark.
        is_best = rows >= best[:, owner]
        view = np.zeros((q.shape[0], n), dtype=int)
        qi, ri = np.nonzero(is_best)
        view[qi, owner[ri]] = np.asarray(self._row_view)[ri]
        return best, view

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
        sim, view = self._landmark_similarities(descriptors)
        if sim.size == 0:
            return []
        if allowed is not None:
            sim = np.where(allowed[None, :], sim, -np.inf)
        k = min(top_k, sim.shape[1])
        best = np.argpartition(-sim, k - 1, axis=1)[:, :k]
        out = []
        for q in range(sim.shape[0]):
            for j in best[q]:
                if sim[q, j] >= min_similarity:
                    out.append(TentativeMatch(q, int(j), float(sim[q, j]), int(view[q, j])))
        out.sort(key=lambda m: -m.similarity)
        return out
