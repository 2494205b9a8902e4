"""The compiled parts of Zahn's clustering: the k-nearest-neighbour graph, Kruskal's spanning
forest and its consistent components.

:func:`landmarks.mst_clustering.mst_clusters` puts the interest points in a canonical order, finds
every point's k nearest neighbours (:func:`nearest_neighbours`: pixel offsets in order of length
looked up in an image of the points' indices, a bucket grid for points off the grid; on interest
points the bucket grid alone is about twice as fast as scipy's kd-tree and the image 2-2.5 times
faster again; equidistant neighbours are chosen by index, not by a tree's traversal) and orders
the graph's edges by (length, lower node, higher node).  Going through them in that order with
a union-find structure gives the minimum spanning forest with exactly that tie rule (Kruskal,
1956: an edge joins the forest when its ends are not yet connected); a second union-find joins
only the forest's consistent edges, and its sets are the clusters.  scipy's
``minimum_spanning_tree`` on rank-weighted edges and ``connected_components`` compute the same
forest and components (a test holds them equal), but building and converting the sparse
matrices cost four times this loop.

Kruskal, "On the shortest spanning subtree of a graph", Proc. AMS 7(1), 1956.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _find(parent: np.ndarray, a: int) -> int:
    """Root of ``a``'s set, halving the path on the way (Tarjan)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True, nogil=True)
def consistent_components(
    lo: np.ndarray, hi: np.ndarray, length: np.ndarray, limit: np.ndarray, n: int
) -> np.ndarray:
    """Component label (n,) of every node in the minimum spanning forest without its inconsistent
    edges.

    Edges ``(lo[e], hi[e])`` of ``length[e]``, sorted by (length, lo, hi), are taken in turn
    (duplicates allowed: a repeat finds its ends connected); a forest edge is consistent when its
    length is at most ``limit`` at one of its ends (``limit`` = factor x the node's threshold:
    an edge is cut only when inconsistent at both).
    Labels number the components by their smallest node, as ``connected_components`` does.
    """
    tree = np.arange(n)
    kept = np.arange(n)
    for e in range(len(lo)):
        a, b = lo[e], hi[e]
        ra, rb = _find(tree, a), _find(tree, b)
        if ra == rb:
            continue
        tree[max(ra, rb)] = min(ra, rb)
        if length[e] <= max(limit[a], limit[b]):
            ka, kb = _find(kept, a), _find(kept, b)
            kept[max(ka, kb)] = min(ka, kb)
    labels = np.empty(n, np.int64)
    label_of_root = np.full(n, -1)
    count = 0
    for i in range(n):
        r = _find(kept, i)
        if label_of_root[r] < 0:
            label_of_root[r] = count
            count += 1
        labels[i] = label_of_root[r]
    return labels


@njit(cache=True, inline="always")
def _before(d: float, j: int, other_d: float, other_j: int) -> bool:
    """Whether neighbour ``j`` at squared distance ``d`` comes before ``other_j`` at ``other_d``."""
    return d < other_d or (d == other_d and j < other_j)


@njit(cache=True, inline="always")
def _offer(d: float, j: int, best_d: np.ndarray, best_j: np.ndarray, found: int) -> int:
    """Neighbour ``j`` at squared distance ``d`` into the best so far (``found`` of them, at most
    ``len(best_d)``), kept in (distance, index) order; returns how many are kept now."""
    k = len(best_d)
    if found == k and _before(best_d[k - 1], best_j[k - 1], d, j):
        return found
    p = found if found < k else k - 1
    while p > 0 and _before(d, j, best_d[p - 1], best_j[p - 1]):
        best_d[p] = best_d[p - 1]
        best_j[p] = best_j[p - 1]
        p -= 1
    best_d[p] = d
    best_j[p] = j
    return min(found + 1, k)


@njit(cache=True, nogil=True)
def nearest_neighbours(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Distances (n, k) and indices (n, k) of every point's k nearest other points, nearest first,
    equal distances in the order of the points' indices.

    Points on the pixel grid (distinct integer coordinates, as interest points are) are searched
    in an image of their indices (:func:`_pixel_neighbours`); the others, and the few pixel points
    with fewer than k neighbours within its reach, in a bucket grid (:func:`_bucket_neighbours`).
    Both are exact, and the rule for ties makes the graph a function of the points alone.
    """
    n = len(points)
    dist = np.empty((n, k))
    nbr = np.empty((n, k), np.int64)
    todo = _pixel_neighbours(points, k, dist, nbr)
    if todo.any():
        _bucket_neighbours(points, k, todo, dist, nbr)
    return dist, nbr


@njit(cache=True)
def _pixel_offsets(radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel offsets (dx, dy) within ``radius`` of the origin (itself excluded), by squared length."""
    count = (2 * radius + 1) ** 2
    dx = np.empty(count, np.int64)
    dy = np.empty(count, np.int64)
    d2 = np.empty(count)
    m = 0
    for y in range(-radius, radius + 1):
        for x in range(-radius, radius + 1):
            if 0 < x * x + y * y <= radius * radius:
                dx[m], dy[m], d2[m] = x, y, x * x + y * y
                m += 1
    order = np.argsort(d2[:m])
    return dx[:m][order], dy[:m][order], d2[:m][order]


@njit(cache=True, nogil=True)
def _pixel_neighbours(points: np.ndarray, k: int, dist: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """The k nearest neighbours of points on the pixel grid, by looking up pixel offsets in order of
    length in an image of the points' indices; fills ``dist`` and ``nbr`` and returns the rows still
    to search (all of them when the points are not distinct pixels).

    A point's search stops when k are found and the next offset is longer than the k-th (offsets
    of equal length are all looked at, so ties go by index as in the bucket grid).  The offsets
    reach the radius that holds about 4k points at the set's mean density: interest points come
    in dense groups, where a few dozen lookups do; isolated points are left to the bucket grid.
    """
    n = len(points)
    todo = np.ones(n, np.bool_)
    if n == 0:
        return todo
    xmin, ymin = points[:, 0].min(), points[:, 1].min()
    for i in range(n):
        if points[i, 0] != np.floor(points[i, 0]) or points[i, 1] != np.floor(points[i, 1]):
            return todo
    # the image's size in floats first: huge or infinite coordinates must not reach int()
    if (points[:, 0].max() - xmin + 1.0) * (points[:, 1].max() - ymin + 1.0) > max(64.0 * n, 2.0**20):
        return todo  # too sparse for an image of the set
    width = int(points[:, 0].max() - xmin) + 1
    height = int(points[:, 1].max() - ymin) + 1
    density = n / (width * height)
    radius = min(max(int(np.ceil(np.sqrt(4.0 * k / (np.pi * density)))), 2), 32)
    # The image has a margin of ``radius`` empty pixels, so that a lookup needs no bounds check,
    # and is stored column by column: points taken in (x, y) order, as clustering orders them,
    # then look up memory that the last point's lookups brought into the cache.
    stride = height + 2 * radius
    index = np.full((width + 2 * radius) * stride, -1, np.int32)
    at = np.empty(n, np.int64)
    for i in range(n):
        at[i] = (int(points[i, 0] - xmin) + radius) * stride + int(points[i, 1] - ymin) + radius
        if index[at[i]] >= 0:
            return todo  # two points on one pixel
        index[at[i]] = i
    ox, oy, od2 = _pixel_offsets(radius)
    offset = ox * stride + oy
    best_d = np.empty(k)
    best_j = np.empty(k, np.int64)
    for i in range(n):
        found = 0
        for o in range(len(od2)):
            if found == k and od2[o] > best_d[k - 1]:
                break
            j = index[at[i] + offset[o]]
            if j >= 0:
                found = _offer(od2[o], j, best_d, best_j, found)
        if found == k:  # every point beyond the offsets is farther than the k-th
            todo[i] = False
            for q in range(k):
                dist[i, q] = np.sqrt(best_d[q])
                nbr[i, q] = best_j[q]
    return todo


@njit(cache=True, nogil=True)
def _bucket_neighbours(
    points: np.ndarray, k: int, todo: np.ndarray, dist: np.ndarray, nbr: np.ndarray
) -> None:
    """The k nearest neighbours of the points marked ``todo``, into rows of ``dist`` and ``nbr``.

    A bucket grid of about one point per cell, searched ring by ring around each point until the
    next ring cannot hold anything nearer than the k-th found (exact).  Interest points are dense
    and evenly spread at the scale of their neighbours, where this visits a few dozen points per
    query.
    """
    n = len(points)
    xmin, ymin = points[:, 0].min(), points[:, 1].min()
    width = max(points[:, 0].max() - xmin, 1e-9)
    height = max(points[:, 1].max() - ymin, 1e-9)
    cell = max(np.sqrt(width * height / n), 1e-9)
    gw, gh = int(width / cell) + 1, int(height / cell) + 1
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    count = np.zeros(gw * gh + 1, np.int64)
    for i in range(n):
        cx[i] = min(int((points[i, 0] - xmin) / cell), gw - 1)
        cy[i] = min(int((points[i, 1] - ymin) / cell), gh - 1)
        count[cy[i] * gw + cx[i] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for i in range(n):  # in index order: each cell's points ascending
        c = cy[i] * gw + cx[i]
        members[fill[c]] = i
        fill[c] += 1
    best_d = np.empty(k)
    best_j = np.empty(k, np.int64)
    for i in range(n):
        if not todo[i]:
            continue
        x, y = points[i, 0], points[i, 1]
        found = 0
        ring = 0
        while True:
            for gy in range(max(cy[i] - ring, 0), min(cy[i] + ring + 1, gh)):
                # a ring's cells: whole rows at its top and bottom, the two ends of the rows between
                step = 1 if gy == cy[i] - ring or gy == cy[i] + ring else 2 * ring
                for gx in range(cx[i] - ring, cx[i] + ring + 1, step):
                    if 0 <= gx < gw:
                        c = gy * gw + gx
                        for m in range(start[c], start[c + 1]):
                            j = members[m]
                            if j != i:
                                dx, dy = points[j, 0] - x, points[j, 1] - y
                                found = _offer(dx * dx + dy * dy, j, best_d, best_j, found)
            # the next ring's points are more than ``ring * cell`` away (less a margin for the
            # rounding of their cell numbers)
            reach = ring * cell * (1.0 - 1e-9)
            if (found == k and reach * reach > best_d[k - 1]) or (ring > gw and ring > gh):
                break
            ring += 1
        for q in range(k):
            dist[i, q] = np.sqrt(best_d[q])
            nbr[i, q] = best_j[q]
