"""The location database: learned landmarks and a vector index over their descriptors.

Similarity is on the NCC scale (1 identical, about 0 unrelated): for the unit-norm "patch"
descriptor a dot product, the normalized cross-correlation of the low-resolution patches of seed
001 (Fraundorfer, Bischof and Ober's natural salient patches); for the 48-D "gabor" descriptor of
seed 000 (Kadir–Brady salient regions with Gabor descriptors) ``1 - d / 55``
(:data:`landmarks.classify.GABOR_UNRELATED_DISTANCE`) of its normalized distance ``d``, with the
database's per-component scales ``alphas`` (:func:`landmarks.classify.descriptor_similarities`).

Two ways to search the descriptor rows (:class:`landmarks.index.IndexParams`):

- exact: one float64 matrix product over every row, reduced to the best row per landmark: cheap
  for the map of one building, but its cost grows linearly with the rows;
- HNSW: a faiss graph proposes candidate rows for each query row, and their landmarks are
  re-ranked exactly over all of their rows, so every similarity is the exact value and only a
  match the graph did not propose can be missing (rare on real descriptors).  Its cost grows far
  more slowly than the rows.

The default ``"auto"`` searches exactly below ``auto_min_rows`` = 5000 rows (about 1500
landmarks: the maps of one building) and with the graph from there on, where the graph is the
faster one (timings and recall: docs/results/database.md).
:meth:`LocationDatabase.similarities` (the dense landmark-by-query matrix) is always exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks.classify import GABOR_UNRELATED_DISTANCE, descriptor_similarities
from landmarks.index import HnswRows, IndexParams, dct_basis
from landmarks.types import Landmark

# "gabor" rows are compared by seed 000's normalized distance, the others by dot products
DESCRIPTOR_KINDS = ("patch", "gabor", "sift")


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
    descriptor : {"patch", "gabor"} or str
        The descriptor of the stored rows; any but "gabor" is compared by dot products of unit
        vectors (:func:`landmarks.classify.descriptor_similarities`).
    alphas : ndarray, shape (48,), optional
        "gabor": the per-component standard deviations of the distance (seed 000), fitted once
        on a reference set (:func:`landmarks.gabor.fit_alphas`) and stored with the map so that
        distances are the same after a reload.
    index : {"auto", "exact", "hnsw"} or IndexParams
        How :meth:`query` searches the rows (:class:`landmarks.index.IndexParams`).
    """

    def __init__(
        self, descriptor: str = "patch", alphas: np.ndarray | None = None, index: str | IndexParams = "auto"
    ) -> None:
        if descriptor not in DESCRIPTOR_KINDS:
            raise ValueError(
                f"unknown descriptor {descriptor!r}; choose one of {', '.join(DESCRIPTOR_KINDS)}"
            )
        self.descriptor = descriptor
        self.index = index if isinstance(index, IndexParams) else IndexParams(kind=index)
        self.landmarks: list[Landmark] = []
        # Rows live in growing buffers (capacity doubles) so that adding a landmark between two
        # queries does not copy the whole matrix, as re-stacking a list of rows would.
        self._buf = np.zeros((0, 0))
        self._owner = np.zeros(0, np.int64)  # landmark of each row
        self._first = np.zeros(0, np.int64)  # first row of each landmark
        self._count = np.zeros(0, np.int64)  # and its number of rows
        self._rows = 0
        self._graph: HnswRows | None = None
        self._alphas = None if alphas is None else np.asarray(alphas, np.float64)

    def __len__(self) -> int:
        return len(self.landmarks)

    @property
    def alphas(self) -> np.ndarray | None:
        """The "gabor" distance's per-component scales; setting new ones drops the graph."""
        return self._alphas

    @alphas.setter
    def alphas(self, value: np.ndarray | None) -> None:
        new = None if value is None else np.asarray(value, np.float64)
        if self.descriptor == "gabor" and self._graph is not None:
            same = new is not None and self._alphas is not None and np.array_equal(new, self._alphas)
            if not same:
                self._graph = None  # the graph holds alpha-scaled rows: rebuilt on the next query
        self._alphas = new

    @property
    def num_rows(self) -> int:
        """Descriptor rows stored (a landmark has one per view it was learned from)."""
        return self._rows

    @property
    def uses_graph(self) -> bool:
        """Whether :meth:`query` searches with the HNSW graph at the current size."""
        return self.index.uses_graph(self._rows)

    def add(self, landmark: Landmark) -> int:
        """Add a landmark; returns its index in the database."""
        d = np.atleast_2d(np.asarray(landmark.descriptors, dtype=np.float64))
        if d.ndim != 2 or d.shape[0] == 0 or d.shape[1] == 0:
            raise ValueError(f"landmark {landmark.id} has no descriptor rows (shape {d.shape})")
        if self._rows and d.shape[1] != self._buf.shape[1]:
            raise ValueError(
                f"descriptors of landmark {landmark.id} have {d.shape[1]} dimensions, expected "
                f"{self._buf.shape[1]}"
            )
        index = len(self.landmarks)
        end = self._rows + len(d)
        if end > len(self._buf) or d.shape[1] != self._buf.shape[1]:
            cap = max(256, 2 * len(self._buf), end)
            buf = np.zeros((cap, d.shape[1]))
            if self._rows:
                buf[: self._rows] = self._buf[: self._rows]
            self._buf = buf
            self._owner = np.resize(self._owner, cap)
        if index >= len(self._first):
            self._first = np.resize(self._first, max(256, 2 * len(self._first)))
            self._count = np.resize(self._count, len(self._first))
        self._buf[self._rows : end] = d
        self._owner[self._rows : end] = index
        self._first[index] = self._rows
        self._count[index] = len(d)
        self._rows = end
        self.landmarks.append(landmark)
        return index

    @property
    def descriptors(self) -> np.ndarray:
        """All descriptor rows as one (rows, d) matrix (read-only view)."""
        if not self._rows:
            return np.zeros((0, 0))
        view = self._buf[: self._rows]
        view.flags.writeable = False
        return view

    def _starts(self) -> np.ndarray:
        """First row of each landmark (rows are stored landmark by landmark)."""
        return self._first[: len(self.landmarks)]

    def _row_similarities(self, descriptors: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Exact similarity (q, r) of query rows to the stored rows ``rows`` (default all)."""
        q = np.atleast_2d(np.asarray(descriptors, dtype=np.float64))
        if not self._rows or q.shape[0] == 0:
            return np.zeros((q.shape[0], 0))
        stored = self._buf[: self._rows] if rows is None else self._buf[rows]
        if self.descriptor == "patch":
            return q @ stored.T
        return descriptor_similarities(q, stored, self.descriptor, self._alphas)

    def similarities(self, descriptors: np.ndarray) -> np.ndarray:
        """Similarity (q, n) of query descriptors to every landmark (best over its rows).

        Always exact: the answer covers every landmark, which no index can shorten.
        """
        rows = self._row_similarities(descriptors)
        if rows.shape[1] == 0:
            return np.zeros((rows.shape[0], len(self.landmarks)))
        return np.maximum.reduceat(rows, self._starts(), axis=1)

    def _graph_rows(self, rows: np.ndarray) -> np.ndarray:
        """Rows as the graph holds them: alpha-scaled for "gabor" (L2 on them ranks like L1 often)."""
        if self.descriptor == "gabor":
            if self._alphas is None:
                raise ValueError("the gabor distance needs the alphas of a reference set (gabor.fit_alphas)")
            return rows / self._alphas
        return rows

    def _allowed_rows(self, allowed: np.ndarray | None) -> np.ndarray | int | None:
        """The graph's row filter for a landmark mask: None (all rows), rows ``0 .. r-1`` (an int,
        when the mask allows a prefix of the landmarks: "all but the most recent ones", the front
        end's mask) or a bool per row."""
        if allowed is None or allowed.all():
            return None
        j = int(np.argmin(allowed))  # the first landmark not allowed
        if not allowed[j:].any():
            return int(self._first[j])
        return np.repeat(allowed, self._count[: len(self.landmarks)])

    def _candidate_pairs(self, q: np.ndarray, allowed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(query row, landmark) pairs proposed by the graph, sorted, each once."""
        if self._graph is None:
            metric = "l2" if self.descriptor == "gabor" else "ip"
            # "patch" rows are smooth 15x15 patches: their low DCT frequencies carry the graph
            dim = self._buf.shape[1]
            projection = dct_basis(dim, self.index.graph_dims) if self.descriptor == "patch" else None
            self._graph = HnswRows(dim, metric, self.index, projection)
        if len(self._graph) < self._rows:  # rows added since the last query, in order
            self._graph.add(self._graph_rows(self._buf[len(self._graph) : self._rows]))
        allowed_rows = self._allowed_rows(allowed)
        if isinstance(allowed_rows, int) and allowed_rows == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        # L2 proposals for an L1 ranking ("gabor") need a wider net: twice as many (docs/results/database.md)
        k = min(self.index.candidates * (2 if self.descriptor == "gabor" else 1), self._rows)
        ids = self._graph.search(self._graph_rows(q), k, allowed_rows).ravel()
        found = ids >= 0
        qi = np.repeat(np.arange(len(q)), k)[found]
        lm = self._owner[ids[found]]
        pairs = np.unique(qi * len(self.landmarks) + lm)
        return pairs // len(self.landmarks), pairs % len(self.landmarks)

    def _pair_similarities(self, q: np.ndarray, rows_q: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Exact similarity of query row ``rows_q[i]`` to stored row ``rows[i]``, for each i.

        Row by row in numpy's own loops (no BLAS): a few thousand dot products, which a threaded
        matrix product on a busy machine would only slow down.
        """
        a, b = q[rows_q], self._buf[rows]
        if self.descriptor == "gabor":
            d = np.abs(a / self._alphas - b / self._alphas).sum(axis=1)
            return 1.0 - d / GABOR_UNRELATED_DISTANCE
        return np.einsum("ij,ij->i", a, b)  # unit-norm descriptors: the dot product

    def graph_bytes(self) -> bytes | None:
        """The HNSW graph in faiss's serialization once a query has built it (None before)."""
        return None if self._graph is None else self._graph.to_bytes()

    def query(
        self,
        descriptors: np.ndarray,
        *,
        min_similarity: float,
        top_k: int = 3,
        allowed: np.ndarray | None = None,
    ) -> list[TentativeMatch]:
        """Tentative matches: for each query row, its ``top_k`` landmarks above ``min_similarity``.

        Matches come best first (ties: by query row, then landmark index).  Among landmarks of
        equal similarity the lower index is kept, so the answer does not depend on the index.
        With the HNSW graph each query row's candidates are the landmarks of the rows the graph
        proposes for it, re-ranked exactly over all their rows.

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
        if top_k < 1:
            raise ValueError(f"top_k must be at least 1, got {top_k}")
        q = np.atleast_2d(np.asarray(descriptors, dtype=np.float64))
        if not self._rows or q.shape[0] == 0:
            return []
        if allowed is not None:
            allowed = np.asarray(allowed, dtype=bool)
            if allowed.shape != (len(self.landmarks),):
                raise ValueError(
                    f"allowed needs one flag per landmark ({len(self.landmarks)}), got shape {allowed.shape}"
                )
        if self.uses_graph:
            return self._query_graph(q, min_similarity, top_k, allowed)
        starts, counts = self._starts(), self._count[: len(self.landmarks)]
        rows = self._row_similarities(q)
        sim = np.maximum.reduceat(rows, starts, axis=1)
        if allowed is not None:
            sim = np.where(allowed[None, :], sim, -np.inf)
        best = _top_k(sim, min(top_k, sim.shape[1]), min_similarity)
        out = []
        for qi in range(sim.shape[0]):
            for j in best[qi]:
                if sim[qi, j] >= min_similarity:
                    view = int(np.argmax(rows[qi, starts[j] : starts[j] + counts[j]]))
                    out.append(TentativeMatch(qi, int(j), float(sim[qi, j]), view))
        out.sort(key=lambda m: (-m.similarity, m.query_index, m.landmark_index))
        return out

    def _query_graph(
        self, q: np.ndarray, min_similarity: float, top_k: int, allowed: np.ndarray | None
    ) -> list[TentativeMatch]:
        """:meth:`query` with the graph: candidate pairs, every row of each re-ranked exactly."""
        pair_q, pair_lm = self._candidate_pairs(q, allowed)
        if not len(pair_q):  # (the graph searched the allowed rows only)
            return []
        starts, counts = self._starts()[pair_lm], self._count[pair_lm]
        first = np.r_[0, np.cumsum(counts)[:-1]]  # each pair's first entry in the flat lists
        flat_pair = np.repeat(np.arange(len(pair_q)), counts)
        flat_row = np.repeat(starts - first, counts) + np.arange(counts.sum())
        flat_sim = self._pair_similarities(q, pair_q[flat_pair], flat_row)
        sim = np.maximum.reduceat(flat_sim, first)
        # per query row its best pairs, the lower landmark first among equal similarities
        order = np.lexsort((pair_lm, -sim, pair_q))
        group = np.searchsorted(pair_q[order], pair_q[order], side="left")
        chosen = order[(np.arange(len(order)) - group < top_k) & (sim[order] >= min_similarity)]
        if not len(chosen):
            return []
        # the best view of each chosen pair (the first among equal rows, as np.argmax), vectorized
        width = int(counts[chosen].max())
        offsets = np.arange(width)
        inside = offsets[None, :] < counts[chosen, None]
        at = np.where(inside, first[chosen, None] + offsets[None, :], 0)
        views = np.argmax(np.where(inside, flat_sim[at], -np.inf), axis=1)
        # best first; ties by query row, then landmark
        chosen_sim = sim[chosen]
        rank = np.lexsort((pair_lm[chosen], pair_q[chosen], -chosen_sim))
        return [
            TentativeMatch(qi, lm, s, v)
            for qi, lm, s, v in zip(
                pair_q[chosen][rank].tolist(),
                pair_lm[chosen][rank].tolist(),
                chosen_sim[rank].tolist(),
                views[rank].tolist(),
                strict=True,
            )
        ]


def _top_k(sim: np.ndarray, k: int, min_similarity: float) -> np.ndarray:
    """Columns (q, k) of each row's ``k`` largest values, the lower column first among ties.

    ``argpartition`` alone breaks ties arbitrarily (differently for a sub-matrix of candidates
    than for the full matrix); ties decide a match only where the k-th value passes the bound.
    """
    part = np.argpartition(-sim, k - 1, axis=1)[:, :k]
    kth = np.take_along_axis(sim, part, axis=1).min(axis=1)
    tied = ((sim >= kth[:, None]).sum(axis=1) > k) & (kth >= min_similarity)
    for qi in np.flatnonzero(tied):
        cand = np.flatnonzero(sim[qi] >= kth[qi])
        part[qi] = cand[np.lexsort((cand, -sim[qi, cand]))[:k]]
    return part
