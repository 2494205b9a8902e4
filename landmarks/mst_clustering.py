"""Zahn's minimum-spanning-tree clustering with a local, self-adaptive inconsistency rule.

Seed 001 (Fraundorfer, Bischof and Ober's natural salient patches), Sec. 2.1: the interest points
are the nodes of a graph weighted by their distances; its minimum spanning tree mostly joins near
points, and removing its *inconsistent* edges splits it into clusters.  The threshold is local: for
a node, T is the mean distance to its k nearest neighbours, and tree edges at the node longer than T
are cut.  An edge here is cut when it is longer than ``inconsistency_factor * T`` at both of its end
nodes, so that a dense cluster next to a sparse one keeps its own scale on each side.  (The paper's
sentence also reads as "at either node", which cuts more edges and gives more, smaller clusters.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landmarks.mst_kernel import consistent_components, nearest_neighbours


@dataclass(frozen=True)
class ZahnParams:
    """Parameters of the clustering.

    Attributes
    ----------
    knn : int
        k, the neighbours whose mean distance is a node's threshold T.
    inconsistency_factor : float
        Edges longer than this times T (at both end nodes) are inconsistent; 1 is the paper's rule.
    min_cluster_size : int
        Clusters with fewer points are dropped.
    """

    knn: int = 10
    inconsistency_factor: float = 1.0
    min_cluster_size: int = 8


def mst_clusters(points: np.ndarray, params: ZahnParams | None = None) -> list[np.ndarray]:
    """Indices of the points of each cluster of at least ``min_cluster_size`` points.

    The tree is built on the k-nearest-neighbour graph (:mod:`landmarks.mst_kernel`: a bucket
    grid, then Kruskal's algorithm, compiled), which keeps the cost O(n log n) for thousands of
    points.  On real interest points, which come in tight groups, that graph is not connected, so
    the result is a spanning forest that lacks the long bridging edges of the exact MST; those
    would be cut by the rule anyway, so the clusters are those of the exact MST with the same tie
    rule, but for rare differences on very dense point sets (docs/benchmarks.md).  Ties, everyday
    on the pixel grid, are broken by the points' canonical (x, y) order: among equidistant k-th
    neighbours the first, among equally long edges the one of the first nodes.
    """
    params = params or ZahnParams()
    n = len(points)
    if n < max(params.min_cluster_size, 2):
        return []
    # Equidistant neighbours and equally long edges are everyday on the pixel grid; whichever
    # the kNN query and the tree keep among them follows the order of the points, so the points
    # are put in a canonical (x, y) order first and the clusters are a function of the set.
    canonical = np.lexsort(points.T[::-1])
    points = points[canonical]
    k = min(params.knn, n - 1)
    dist, nbr = nearest_neighbours(np.ascontiguousarray(points, dtype=np.float64), k)
    threshold = dist.mean(axis=1)
    rows = np.repeat(np.arange(n), k)
    # Interest points sit on the pixel grid, so many edges are equally long, and Kruskal's result
    # among ties follows the order of the edge sort (scipy's is unstable and differed between
    # AVX2 and AVX-512 builds of numpy: the clusters changed with the CPU).  The edges are
    # therefore taken in (length, lower node, higher node) order: the tree is the MST of the
    # distances with ties broken by the canonical node order, whatever the sort does.
    lo, hi = np.minimum(rows, nbr.ravel()), np.maximum(rows, nbr.ravel())
    length = dist.ravel()
    lengths = np.unique(length)
    if len(lengths) * n * n < 2**62:
        # one integer per edge, (length rank, lo, hi) in mixed radix: sorting it is a plain SIMD
        # integer sort, 5x faster than the three-key lexsort (the pixel grid has few distinct
        # lengths: a few hundred among 10^5 edges)
        packed = np.sort((np.searchsorted(lengths, length) * n + lo) * n + hi)
        lo, hi, length = packed // n % n, packed % n, lengths[packed // (n * n)]
    else:
        order = np.lexsort((hi, lo, length))
        lo, hi, length = lo[order], hi[order], length[order]
    labels = consistent_components(lo, hi, length, params.inconsistency_factor * threshold, n)
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    return [canonical[c] for c in np.split(order, splits) if len(c) >= params.min_cluster_size]
