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

    The tree is built on the k-nearest-neighbour graph (:mod:`landmarks.mst_kernel`: an image of
    the points' indices on the pixel grid, a bucket grid elsewhere, then Kruskal's algorithm,
    compiled), which keeps the cost O(n log n) for thousands of points.  On real interest points,
    which come in tight groups, that graph is not connected, so the result is a spanning forest
    that lacks the long bridging edges of the exact MST; those would be cut by the rule anyway, so
    the clusters are those of the exact MST with the same tie rule, but for rare differences on
    very dense point sets (docs/benchmarks.md).  Ties, everyday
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
    # the edges' order by length as integers: on the pixel grid the squared lengths themselves
    # (exact integers), elsewhere the rank among the distinct lengths
    bits = max(n - 1, 1).bit_length()
    room = 2.0 ** (62 - 2 * bits) if 2 * bits < 62 else 0.0  # the key's share of an int64's 62 bits
    on_grid = bool(np.all(points == np.floor(points))) and float(length.max()) ** 2 < room
    if on_grid:
        key = np.rint(length * length).astype(np.int64)
    else:
        lengths = np.unique(length)
        key = np.searchsorted(lengths, length)
    if key.max() < room:
        # one integer per edge, (key, lo, hi) in bit fields: sorting it is a plain SIMD integer
        # sort, 5x faster than the three-key lexsort (the pixel grid has few distinct lengths: a
        # few hundred among 10^5 edges)
        packed = np.sort((key << (2 * bits)) | (lo << bits) | hi)
        mask = (1 << bits) - 1
        lo, hi, key = (packed >> bits) & mask, packed & mask, packed >> (2 * bits)
        length = np.sqrt(key) if on_grid else lengths[key]
    else:
        order = np.lexsort((hi, lo, length))
        lo, hi, length = lo[order], hi[order], length[order]
    labels = consistent_components(lo, hi, length, params.inconsistency_factor * threshold, n)
    # most components are a few points: only the points of the large ones are grouped
    members = np.flatnonzero(np.bincount(labels)[labels] >= params.min_cluster_size)
    order = members[np.argsort(labels[members], kind="stable")]
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    return [canonical[c] for c in np.split(order, splits)] if len(order) else []
