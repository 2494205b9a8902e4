"""Approximate nearest-neighbour index over descriptor rows, for :class:`landmarks.LocationDatabase`.

A faiss HNSW graph (Malkov and Yashunin's hierarchical navigable small world) over the
descriptor rows in float16.  It only proposes candidate rows: the database re-ranks the
candidates' landmarks exactly (float64, all of their rows), so every similarity it returns is
the exact value and only the candidate set is approximate.

- ``"patch"`` rows are unit vectors compared by dot product: the graph uses faiss's inner
  product metric, the same ranking.
- ``"patch"`` rows (15x15 low-resolution patches, 225 values) enter the graph projected onto their
  ``graph_dims`` = 64 lowest 2D DCT-II frequencies (:func:`dct_basis`, a fixed orthonormal basis):
  smooth patches keep nearly all of their energy there, and the graph then reads 128 bytes a row
  instead of 450, which is what a search over many rows spends its time on
  (docs/results/database.md).
  The basis depends on nothing but the patch size, so it needs no training and a rebuilt graph is
  the same graph.
- ``"sift"`` rows (128-D RootSIFT, dot product) enter the graph whole.  Graphs wider than
  ``WIDE_ROWS`` = 64 values get ``m_wide`` = 24 neighbours per node instead of ``m`` = 16: real
  RootSIFT rows spread their variance over many more dimensions than patch rows do, and a graph
  over them needs more neighbours per node to find exact search's best rows as reliably
  (docs/results/database.md).
- ``"gabor"`` rows are compared by the alpha-normalized L1 distance of seed 000 (Kadir–Brady
  salient regions with Gabor descriptors), which HNSW cannot index; the graph holds the
  alpha-scaled rows under L2, whose neighbours are a superset of the L1 neighbours often enough
  (docs/results/database.md), and the exact re-ranking restores the L1 order.

Rows are added one at a time, in order.  faiss inserts a batch level by level (highest level
first), so a graph built in batches depends on where the batches were cut; one row per call makes
the graph a function of the rows alone, and a database rebuilt from a saved map (all rows at
once) holds the very graph the running front end had grown landmark by landmark.  The level of
each row comes from faiss's seeded generator, the same for every build.  The DCT projection is
computed by ``numpy.einsum`` (numpy's own loops, no BLAS): the same bits for a row whether it is
projected alone or in a batch (tested).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from functools import lru_cache

import numpy as np

INDEX_KINDS = ("auto", "exact", "hnsw")
# parameters added after maps were first written, with the value that reproduces those maps' graphs
LEGACY_PARAMS = {"graph_dims": 0, "m_wide": 0}
# graphs whose rows have more values than this get ``IndexParams.m_wide`` neighbours per node
WIDE_ROWS = 64
# a search splits its query rows over at most this many threads, with at least MIN_ROWS_PER_THREAD
# rows each: handing rows to another thread and back costs about as much as a row's walk
MAX_SEARCH_THREADS = 4
MIN_ROWS_PER_THREAD = 8


@dataclass(frozen=True)
class IndexParams:
    """How :class:`landmarks.LocationDatabase` searches its descriptor rows.

    Attributes
    ----------
    kind : {"auto", "exact", "hnsw"}
        ``"exact"``: one float64 matrix product over all rows; ``"hnsw"``: an HNSW graph proposes
        candidates which are re-ranked exactly; ``"auto"``: exact below ``auto_min_rows`` rows,
        HNSW from there on (below it exact search is the faster one, docs/results/database.md).
    auto_min_rows : int
        Rows from which ``"auto"`` uses the graph.
    m : int
        Graph neighbours per node (faiss's ``M``) of graphs whose rows have at most ``WIDE_ROWS`` =
        64 values: "patch" (64 DCT coefficients) and "gabor" (48).
    m_wide : int
        ``M`` of graphs with wider rows: "sift" (128-D RootSIFT; and "patch" at ``graph_dims`` 0).
        24: real sift rows spread their variance over many more dimensions than patch rows, and
        a graph over them needs more neighbours per node to find exact search's best rows as
        reliably (docs/results/database.md).  0: ``m`` for every graph, which maps written
        before this parameter existed had; :meth:`from_dict` reads them as 0.
    ef_construction : int
        Candidate list while inserting a row.
    ef_search : int
        Candidate list while searching (at least ``candidates``).  56: the smallest value tried
        at which the graph finds nearly every exact match of real patch landmarks hidden among
        many synthetic ones (docs/results/database.md).  A map records the value its graph was
        searched with, so maps written under an older default keep theirs.
    candidates : int
        Rows fetched from the graph per query row; their landmarks are re-ranked exactly for that
        row, over all of their rows.  Several rows of one landmark may be among them, so this is
        a few times ``top_k``.  "gabor" fetches twice as many: the graph ranks by
        L2, the database by L1.
    graph_dims : int
        "patch" rows enter the graph projected onto this many lowest 2D DCT frequencies
        (:func:`dct_basis`); 0: the full rows.  Maps written before this parameter existed have no
        such key and their graph held the full rows: :meth:`from_dict` reads them as 0.
    """

    kind: str = "auto"
    auto_min_rows: int = 5_000
    m: int = 16
    m_wide: int = 24
    ef_construction: int = 40
    ef_search: int = 56
    candidates: int = 24
    graph_dims: int = 64

    def __post_init__(self) -> None:
        if self.kind not in INDEX_KINDS:
            raise ValueError(f"unknown index {self.kind!r}; choose one of {list(INDEX_KINDS)}")
        for name in ("auto_min_rows", "m", "ef_construction", "ef_search", "candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"index parameter {name} must be a positive integer, got {value!r}")
        for name in ("graph_dims", "m_wide"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"index parameter {name} must be a non-negative integer, got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> IndexParams:
        """Parameters back from :meth:`to_dict`; unknown keys are an error (a newer writer)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown index parameter(s) {unknown}")
        return cls(**{**LEGACY_PARAMS, **data})

    def graph_m(self, width: int) -> int:
        """``M`` of a graph whose rows have ``width`` values (after any projection)."""
        return self.m_wide if width > WIDE_ROWS and self.m_wide else self.m

    def uses_graph(self, rows: int) -> bool:
        """Whether a database of ``rows`` descriptor rows searches with the graph."""
        return self.kind == "hnsw" or (self.kind == "auto" and rows >= self.auto_min_rows)


class HnswRows:
    """A faiss HNSW graph over descriptor rows (row ``i`` has faiss id ``i``).

    Parameters
    ----------
    dim : int
        Descriptor width.
    metric : {"ip", "l2"}
        Inner product ("patch") or Euclidean distance (alpha-scaled "gabor" rows).
    params : IndexParams
    projection : ndarray, shape (dim, k), optional
        Rows and queries enter the graph as ``x @ projection`` (k-D); default the full rows.
    """

    def __init__(
        self, dim: int, metric: str, params: IndexParams, projection: np.ndarray | None = None
    ) -> None:
        import faiss  # imported here: small maps never need it, and it takes a while to load

        self._faiss = faiss
        kind = {"ip": faiss.METRIC_INNER_PRODUCT, "l2": faiss.METRIC_L2}[metric]
        if projection is not None and projection.shape[0] != dim:
            raise ValueError(f"projection of shape {projection.shape} for {dim}-D rows")
        self.projection = projection
        width = dim if projection is None else projection.shape[1]
        # rows in float16: half the memory of float32, and the re-ranking is exact anyway.  fp16 has
        # no trained parameters, so rows can come one by one.  (A distance costs the same however
        # many rows there are: what grows is how many the search computes; docs/results/database.md.)
        self.index = faiss.IndexHNSWSQ(width, faiss.ScalarQuantizer.QT_fp16, params.graph_m(width), kind)
        self.index.hnsw.efConstruction = params.ef_construction
        self.params = params
        # threads a search uses (None: :func:`search_threads`; at most MAX_SEARCH_THREADS run at
        # once, more only cut the rows finer); the answers do not depend on it
        self.threads: int | None = None

    def __len__(self) -> int:
        return int(self.index.ntotal)

    def _graph_space(self, rows: np.ndarray) -> np.ndarray:
        """Rows as float32 in the graph's space (projected when there is a projection).

        ``einsum`` without ``optimize`` runs numpy's own loops, not BLAS: a row's projection has the
        same bits alone or in any batch, at any alignment (tested), and no BLAS threads wait for
        busy cores.
        """
        x = np.asarray(rows, dtype=np.float64)
        if self.projection is not None:
            x = np.einsum("ij,jk->ik", x, self.projection)
        return np.ascontiguousarray(x, dtype=np.float32)

    def add(self, rows: np.ndarray) -> None:
        """Append rows (ids continue from ``len(self)``), one insertion per row (see module doc)."""
        x = self._graph_space(rows)
        with _one_thread_fixed_kernels(self._faiss):
            for i in range(len(x)):
                self.index.add(x[i : i + 1])

    def search(self, queries: np.ndarray, k: int, allowed_rows: np.ndarray | int | None = None) -> np.ndarray:
        """Ids (q, k) of each query's approximate ``k`` nearest rows (-1 pads where fewer exist).

        ``allowed_rows`` restricts the search to those rows inside faiss, so that excluded rows
        (recent landmarks, the nearest ones to a query) do not take the candidate places of
        allowed ones: a bool per row, or an int ``r`` for rows ``0 .. r-1`` (the front end's
        usual mask, "all but the most recent landmarks", without building a bitmap of every row).

        The query rows are split over up to :func:`search_threads` Python threads (faiss releases
        the GIL), each searching its rows on one OpenMP thread: every row's walk through the graph
        is independent of the others, so the ids are the same for any split (tested).
        """
        faiss = self._faiss
        x = self._graph_space(queries)
        params = faiss.SearchParametersHNSW()
        params.efSearch = max(self.params.ef_search, k)
        if allowed_rows is not None:
            # faiss keeps a raw pointer to the bitmap: ``bits`` and ``selector`` stay referenced
            # (locals) until the search has returned.
            if isinstance(allowed_rows, (int, np.integer)):
                selector = faiss.IDSelectorRange(0, int(allowed_rows))
            else:
                bits = np.packbits(np.asarray(allowed_rows, dtype=bool), bitorder="little")
                selector = faiss.IDSelectorBitmap(len(allowed_rows), faiss.swig_ptr(bits))
            params.sel = selector

        def part(rows: np.ndarray) -> np.ndarray:
            faiss.omp_set_num_threads(1)  # OpenMP's thread count is per calling thread
            return self.index.search(rows, k, params=params)[1]

        threads = search_threads(len(x)) if self.threads is None else max(1, min(self.threads, len(x)))
        chunks = np.array_split(x, threads)
        with _one_thread_fixed_kernels(faiss):
            others: list[Future] = []
            try:
                for c in chunks[1:]:
                    others.append(_search_pool().submit(part, c))
            except RuntimeError:  # the interpreter is shutting down: no new threads; search here
                pass
            try:
                # the calling thread searches the first chunk (and any not handed over) itself
                mine = [part(c) for c in chunks[: len(chunks) - len(others)]]
                return np.concatenate(mine + [f.result() for f in others])
            finally:
                # workers hold raw pointers to ``bits`` and rely on the pinned kernels: never leave
                # this block (an exception, an interrupt) while one of them is still searching
                wait(others)

    def to_bytes(self) -> bytes:
        """The graph as faiss's own serialization (no pickle)."""
        return self._faiss.serialize_index(self.index).tobytes()


def dct_basis(dim: int, k: int) -> np.ndarray | None:
    """The ``k`` lowest-frequency 2D DCT-II basis vectors of a square patch of ``dim`` pixels.

    Columns of a (dim, k) matrix, orthonormal, ordered by the radial frequency u^2 + v^2 (then u,
    v); the constant (u = v = 0) is left out, since patch descriptors are zero-mean.  A row
    ``x`` (the patch raveled row by row) projects to ``x @ basis``; for unit rows the dot product
    of two projections is their NCC less the part in the higher frequencies.  None when ``dim``
    is not a square, or ``k`` is 0 or leaves nothing out (the full rows are then the graph's).
    """
    side = round(float(np.sqrt(dim)))
    if side * side != dim or k <= 0 or k >= dim - 1:
        return None
    return _dct_basis(side, k)


@lru_cache(maxsize=8)
def _dct_basis(side: int, k: int) -> np.ndarray:
    x = np.arange(side)
    c = np.sqrt(2.0 / side) * np.cos(np.pi * (2 * x[None, :] + 1) * x[:, None] / (2 * side))
    c[0] /= np.sqrt(2.0)  # (side, side): row u is the u-th 1D basis vector
    freqs = sorted((u * u + v * v, u, v) for u in range(side) for v in range(side))[1 : k + 1]
    basis = np.stack([np.outer(c[u], c[v]).ravel() for _, u, v in freqs], axis=1)
    basis.flags.writeable = False
    return basis


def search_threads(rows: int) -> int:
    """Threads a graph search of ``rows`` query rows uses.

    The cores this process may run on, at most ``MAX_SEARCH_THREADS`` = 4 and at most
    ``OMP_NUM_THREADS`` when that is set (the usual limit on faiss's threads; 1 gives a search on
    the calling thread alone; values OpenMP would not accept are ignored), and at least
    ``MIN_ROWS_PER_THREAD`` = 8 rows a thread.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    # OpenMP's form: a count, or a list whose first entry is the outermost level's ("2,1")
    limit = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    if limit.isascii() and limit.isdecimal() and int(limit) > 0:
        cores = min(cores, int(limit))
    return max(1, min(cores, MAX_SEARCH_THREADS, rows // MIN_ROWS_PER_THREAD))


_POOL: tuple[int, ThreadPoolExecutor] | None = None
# held while faiss runs pinned (``_one_thread_fixed_kernels``): the SIMD level is one setting for the
# whole process, so a second caller restoring it must wait until the first one's search is done
_FAISS_LOCK = threading.Lock()


def _search_pool() -> ThreadPoolExecutor:
    """The process's search threads (a forked child gets its own: the parent's are not in it).

    Only called under ``_FAISS_LOCK``, so one pool is made per process.
    """
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid():
        _POOL = (os.getpid(), ThreadPoolExecutor(MAX_SEARCH_THREADS - 1, thread_name_prefix="graph-search"))
    return _POOL[1]


@contextmanager
def _one_thread_fixed_kernels(faiss) -> Iterator[None]:
    """faiss on one OpenMP thread and at one SIMD level for the duration.

    One OpenMP thread: a query's rows are a short search on one core; split over OpenMP threads
    they wait for each other whenever the machine is busy, many times longer than one thread
    takes alone, and the spinning workers then slow the next numpy product too.
    :meth:`HnswRows.search` splits the rows over Python threads instead, which block rather than
    spin while they wait (docs/results/database.md, "Search threads").

    One SIMD level: faiss picks its distance kernels at run time, and its AVX-512 kernels sum the
    float16 rows in 16 lanes where the AVX2 ones use 8, so the last bits of a distance, and with
    them the graph's neighbour choices, differ between CPUs: the same rows made different graphs
    (and different ``slam loops`` answers) on AVX2 and AVX-512 machines.  The graph is built and
    searched with the AVX2 kernels wherever the CPU has them (every x86-64 CPU of the last decade),
    so a map file rebuilds the same graph on any of them.  faiss builds without run-time dispatch
    (no ``SIMDConfig``) keep their own kernels.  The level is one setting for the whole process, so
    callers on several threads take turns (a lock).
    """
    with _FAISS_LOCK:  # one caller at a time: the level is the whole process's
        before = faiss.omp_get_max_threads()
        faiss.omp_set_num_threads(1)
        config = getattr(faiss, "SIMDConfig", None)
        pin = (
            config is not None
            and config.has_dynamic_dispatch()
            and config.is_simd_level_available(faiss.SIMDLevel_AVX2)
        )
        level = config.get_level() if pin else None
        if pin:
            config.set_level(faiss.SIMDLevel_AVX2)
        try:
            yield
        finally:
            faiss.omp_set_num_threads(before)
            if pin:
                config.set_level(level)
