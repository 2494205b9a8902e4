"""Speed of the Zahn MST clustering ``landmarks.mst_laf.mst_clusters`` against a dense-MST baseline.

``mst_clusters`` builds the MST of the k-nearest-neighbour graph (cKDTree, k = ``knn``) and cuts
the inconsistent edges.  The baseline, written here, does the same clustering from the full
Euclidean distance matrix (``scipy.spatial.distance_matrix``) and scipy's
``minimum_spanning_tree`` on it: the exact MST, O(N^2) memory, so it only runs up to
``--dense-max`` points.  Where both run the script compares

- the MST total length (the sparse k-NN graph can miss MST edges between far groups of points
  when it is disconnected: it then gives a spanning forest, shorter than the MST), and
- the clusters (identical sets of point indices?), against the baseline's own MST and against
  the exact MST with ``mst_clusters``' tie rule (equally long edges in (length, node, node) order
  of the canonically ordered points): on the pixel grid many edges tie, and the baseline's scipy
  picks among them by its own sort, so only the second column tells a difference of method.

Beyond ``--dense-max`` the exact MST comes from the Delaunay triangulation (the Euclidean MST is
a subgraph of it), so the length and clusters are checked at every size; its time is printed as
a second reference.

Points: uniform random 2D points in a 320x240 image, N = 1000, 3000, 10000; and the interest
points (``landmarks.mst_laf.interest_points``) of ``/work/shared/data/hpatches-v-churchill/1.png``
in grey, at full size and resized to the area of 320x240 (skipped with a message if absent).

    python benchmarks/speed/bench_mst.py [--sizes 1000 3000 10000] [--dense-max 3000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import cv2
import numpy as np
from _common import environment, measure, median, table
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import Delaunay, cKDTree, distance_matrix

from landmarks.mst_laf import interest_points, mst_clusters

IMAGE = Path("/work/shared/data/hpatches-v-churchill/1.png")


def clustering_params():
    """The clustering's default parameters (``knn``, ``inconsistency_factor``, ``min_cluster_size``).

    ``landmarks.mst_clustering.ZahnParams`` since the detector was split into modules; the older
    single-module layout kept them in ``landmarks.mst_laf.MstLafParams``.
    """
    try:
        from landmarks.mst_clustering import ZahnParams
    except ImportError:
        from landmarks.mst_laf import MstLafParams

        return MstLafParams()
    return ZahnParams()


def sparse_mst(points: np.ndarray, k: int) -> tuple[float, int, int]:
    """The MST as ``mst_clusters`` builds it (k-NN graph): total length, edges, graph components."""
    n = len(points)
    k = min(k, n - 1)
    dist, nbr = cKDTree(points).query(points, k=k + 1)
    graph = coo_matrix((dist[:, 1:].ravel() + 1e-9, (np.repeat(np.arange(n), k), nbr[:, 1:].ravel())), (n, n))
    mst = minimum_spanning_tree(graph.tocsr())
    n_comp, _ = connected_components(graph, directed=False)
    return float(mst.data.sum() - 1e-9 * mst.nnz), int(mst.nnz), int(n_comp)


def dense_mst(points: np.ndarray) -> tuple[np.ndarray, object]:
    """Full distance matrix and its exact MST (scipy ``minimum_spanning_tree``)."""
    d = distance_matrix(points, points)
    return d, minimum_spanning_tree(d)


def delaunay_mst(points: np.ndarray, tie_broken: bool = False) -> object:
    """The exact Euclidean MST from the Delaunay edges (it is a subgraph of the triangulation).

    Not a timed baseline: it checks the MST length at sizes where the dense matrix does not fit.
    With ``tie_broken`` equally long edges are taken in (length, lower node, higher node) order,
    the rule of ``mst_clusters`` (whose points must then come in its canonical (x, y) order):
    without it scipy picks among them by its own sort, and the clusters differ by that alone.
    """
    tri = Delaunay(points)
    a = tri.simplices[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    a = np.unique(np.sort(a, axis=1), axis=0)
    length = np.linalg.norm(points[a[:, 0]] - points[a[:, 1]], axis=1)
    n = len(points)
    if not tie_broken:
        return minimum_spanning_tree(coo_matrix((length, (a[:, 0], a[:, 1])), shape=(n, n)).tocsr())
    order = np.lexsort((a[:, 1], a[:, 0], length))
    rank = np.empty(len(order))
    rank[order] = np.arange(1, len(order) + 1)
    tree = minimum_spanning_tree(coo_matrix((rank, (a[:, 0], a[:, 1])), shape=(n, n)).tocsr()).tocoo()
    return coo_matrix((length[order[tree.data.astype(np.int64) - 1]], (tree.row, tree.col)), shape=(n, n))


def zahn_cut(mst, local: np.ndarray, params) -> list[np.ndarray]:
    """Cut the MST edges longer than ``factor * local`` at both ends; clusters of enough points."""
    n = len(local)
    mst = mst.tocoo()
    keep = mst.data <= params.inconsistency_factor * np.maximum(local[mst.row], local[mst.col])
    forest = coo_matrix((np.ones(keep.sum()), (mst.row[keep], mst.col[keep])), shape=(n, n))
    _, labels = connected_components(forest, directed=False)
    order = np.argsort(labels, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(labels[order])) + 1)
    return [g for g in groups if len(g) >= params.min_cluster_size]


def dense_clusters(points: np.ndarray, params) -> tuple[list[np.ndarray], float]:
    """Zahn clustering as ``mst_clusters`` does it, from the exact dense MST; also the MST length."""
    n = len(points)
    if n < max(params.min_cluster_size, 2):
        return [], 0.0
    k = min(params.knn, n - 1)
    d, mst = dense_mst(points)
    local = np.partition(d, k, axis=1)[:, 1 : k + 1].mean(axis=1)  # column 0 is the point itself
    return zahn_cut(mst, local, params), float(mst.data.sum())


def delaunay_clusters(points: np.ndarray, params, tie_broken: bool = False) -> tuple[list[np.ndarray], float]:
    """The same clustering from the exact Delaunay MST (local thresholds from a k-d tree); with
    ``tie_broken``, from the MST under ``mst_clusters``' tie rule (:func:`delaunay_mst`)."""
    canonical = np.lexsort(points.T[::-1]) if tie_broken else np.arange(len(points))
    points = points[canonical]
    k = min(params.knn, len(points) - 1)
    local = cKDTree(points).query(points, k=k + 1)[0][:, 1:].mean(axis=1)
    mst = delaunay_mst(points, tie_broken)
    return [canonical[c] for c in zahn_cut(mst, local, params)], float(mst.data.sum())


def same_clusters(a: list[np.ndarray], b: list[np.ndarray]) -> tuple[bool, str]:
    """Whether the two clusterings are the same sets; if not, how many clusters and points differ."""
    sa, sb = {frozenset(c.tolist()) for c in a}, {frozenset(c.tolist()) for c in b}
    only_a, only_b = sa - sb, sb - sa
    points = set().union(*only_a, *only_b)
    return sa == sb, f"no: {len(only_a)} vs {len(only_b)} clusters, {len(points)} points"


def point_sets(args: argparse.Namespace, rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    sets = [(f"random {n}", rng.uniform((0, 0), (320, 240), size=(n, 2))) for n in args.sizes]
    if not IMAGE.exists():
        print(f"skipping the real image: {IMAGE} not found")
        return sets
    grey = cv2.cvtColor(cv2.imread(str(IMAGE)), cv2.COLOR_BGR2GRAY)
    h, w = grey.shape
    scale = np.sqrt(320 * 240 / (w * h))  # same area as 320x240 (about 3000 points), same aspect
    small = cv2.resize(grey, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    for img in (grey, small):
        sets.append((f"churchill {img.shape[1]}x{img.shape[0]}", interest_points(img)))
    return sets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000, 10000], help="random point counts")
    ap.add_argument("--dense-max", type=int, default=3000, help="largest N for the dense baseline")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per method (median reported)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(environment())
    params = clustering_params()
    print(f"k = {params.knn} neighbours, median of {args.repeats} calls\n")

    rows, checks = [], []
    for name, pts in point_sets(args, np.random.default_rng(args.seed)):
        n = len(pts)
        t_sparse = median(measure(lambda pts=pts: mst_clusters(pts, params), args.repeats, 0.2))
        sparse = mst_clusters(pts, params)
        length_s, edges_s, comps = sparse_mst(pts, params.knn)
        t_del = median(measure(lambda pts=pts: delaunay_clusters(pts, params), max(1, args.repeats // 2)))
        exact, length_x = delaunay_clusters(pts, params)
        check = "Delaunay"
        if n <= args.dense_max:
            t_dense = median(measure(lambda pts=pts: dense_clusters(pts, params), max(1, args.repeats // 2)))
            t_dense_mst = median(measure(lambda pts=pts: dense_mst(pts), max(1, args.repeats // 2)))
            dense, length_d = dense_clusters(pts, params)
            if abs(length_d - length_x) > 1e-9 * length_d or not same_clusters(dense, exact)[0]:
                print(f"{name}: the dense and Delaunay MSTs disagree ({length_d} vs {length_x})")
            exact, length_x, check = dense, length_d, "dense"
            rows.append([name, n, 1e3 * t_sparse, 1e3 * t_dense, 1e3 * t_dense_mst, t_dense / t_sparse])
        else:
            rows.append([name, n, 1e3 * t_sparse, None, None, None])
        rows[-1] += [1e3 * t_del, t_del / t_sparse]
        same, diff = same_clusters(sparse, exact)
        tied, tied_diff = same_clusters(sparse, delaunay_clusters(pts, params, tie_broken=True)[0])
        checks.append(
            [
                name,
                n,
                comps,
                edges_s,
                n - 1,
                check,
                f"{(length_s - length_x) / length_x:+.2e}",
                len(sparse),
                len(exact),
                "yes" if same else diff,
                "yes" if tied else tied_diff,
            ]
        )

    print("Time per call (dense: only up to --dense-max points):")
    header = [
        "points",
        "N",
        "mst_clusters ms",
        "dense clustering ms",
        "of which dense MST ms",
        "speed-up vs dense",
        "Delaunay clustering ms",
        "speed-up vs Delaunay",
    ]
    print(table(header, rows))
    print("\nSame result? (sparse = the k-NN graph MST of mst_clusters; exact = dense or Delaunay MST)")
    header = [
        "points",
        "N",
        "k-NN graph components",
        "sparse MST edges",
        "exact MST edges",
        "exact from",
        "rel. length diff (sparse - exact) / exact",
        "clusters (sparse)",
        "clusters (exact)",
        "same clusters",
        "same clusters, exact MST with mst_clusters' tie rule",
    ]
    print(table(header, checks))


if __name__ == "__main__":
    main()
