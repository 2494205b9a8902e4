"""Speed of ``landmarks.LocationDatabase.query`` (exact numpy index) against two baselines.

N landmarks with one (``--views``) random 225-D unit descriptor each; a query is ``--queries``
rows (a keyframe's regions), half of them noisy copies of stored descriptors (a revisit), half
random.  Baselines, measured in the same run on the same data:

- a pure-Python loop over the landmarks computing each dot product (lists of floats); at large N
  it runs on the first ``--python-max`` landmarks only and its time is scaled by N / that
  (marked "extrapolated"), since it is linear in N;
- the same loop with ``numpy.dot`` per landmark (the per-landmark Python overhead alone);
- one matrix product plus ``argpartition`` over the descriptor rows, without the database's
  per-landmark bookkeeping (the floor an exact numpy index can reach);
- ``scipy.spatial.cKDTree`` on the unit vectors (for unit vectors the Euclidean k-NN ranking is
  the cosine ranking); its build time is reported separately.

Top-1 landmark of every query row must agree between all methods that ran on all of N.

    python benchmarks/bench_database.py [--sizes 1000 10000 50000] [--queries 30] [--repeats 5]
"""

from __future__ import annotations

import argparse
import heapq
import operator
import time

import numpy as np
from _common import environment, measure, median, table
from scipy.spatial import cKDTree

from landmarks import Landmark, LocationDatabase, Patch, Region

DIM = 225


def unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def make_database(descriptors: np.ndarray) -> LocationDatabase:
    """A database of landmarks whose descriptors are ``descriptors[i]`` (shape (n, views, d))."""
    db = LocationDatabase()
    region = Region(center=np.zeros(2), shape=np.eye(2), scale=1.0, saliency=1.0, detector="bench")
    patch = Patch(pixels=np.zeros((60, 60), np.float32), image_T_patch=np.eye(3))
    views = descriptors.shape[1]
    transforms = np.repeat(np.eye(3)[None], views, axis=0)
    for i, d in enumerate(descriptors):
        db.add(
            Landmark(id=i, keyframe=i, region=region, patch=patch, descriptors=d, view_transforms=transforms)
        )
    return db


def top1_numpy(db: LocationDatabase, q: np.ndarray, top_k: int) -> np.ndarray:
    matches = db.query(q, min_similarity=-2.0, top_k=top_k)  # every match passes: compare rankings
    best = np.full(len(q), -1)
    best_sim = np.full(len(q), -np.inf)
    for m in matches:
        if m.similarity > best_sim[m.query_index]:
            best[m.query_index], best_sim[m.query_index] = m.landmark_index, m.similarity
    return best


def python_loop(rows: list[list[list[float]]], q: list[list[float]], top_k: int) -> list[list[int]]:
    """Per query row, the top_k landmarks by best dot product over their rows: pure Python."""
    out = []
    for qr in q:
        sims = [max(sum(map(operator.mul, qr, r)) for r in lm) for lm in rows]
        out.append(heapq.nlargest(top_k, range(len(sims)), key=sims.__getitem__))
    return out


def numpy_dot_loop(desc: np.ndarray, q: np.ndarray, top_k: int) -> list[list[int]]:
    """The same loop over landmarks, with numpy doing each landmark's dot products."""
    out = []
    for qr in q:
        sims = [float(np.max(lm @ qr)) for lm in desc]
        out.append(heapq.nlargest(top_k, range(len(sims)), key=sims.__getitem__))
    return out


def matmul_topk(flat: np.ndarray, owner: np.ndarray, q: np.ndarray, top_k: int) -> np.ndarray:
    """One matrix product and a partial sort over descriptor rows, best first (landmark indices).

    A lower bound for an exact index: with several rows per landmark it may return a landmark
    twice instead of taking the best row per landmark as the database does.
    """
    sim = q @ flat.T
    k = min(top_k, sim.shape[1])
    part = np.argpartition(-sim, k - 1, axis=1)[:, :k]
    order = np.argsort(-np.take_along_axis(sim, part, axis=1), axis=1)
    return owner[np.take_along_axis(part, order, axis=1)]


def kdtree_query(tree: cKDTree, owner: np.ndarray, q: np.ndarray, top_k: int, views: int) -> np.ndarray:
    """Top-1 landmark of each query row from the k nearest rows (enough rows to cover top_k landmarks)."""
    _, idx = tree.query(q, k=top_k * views)
    idx = np.atleast_2d(idx.reshape(len(q), -1))
    return owner[idx[:, 0]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 50000], help="numbers of landmarks")
    ap.add_argument("--queries", type=int, default=30, help="descriptor rows per query")
    ap.add_argument("--views", type=int, default=1, help="descriptor rows per landmark")
    ap.add_argument("--top-k", type=int, default=3, help="landmarks per query row (RunConfig default 3)")
    ap.add_argument("--repeats", type=int, default=5, help="timed queries per method (median reported)")
    ap.add_argument("--python-max", type=int, default=1000, help="landmarks the pure-Python loop runs on")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(environment())
    print(
        f"{DIM}-D unit descriptors, {args.views} per landmark; {args.queries} query rows; "
        f"top_k={args.top_k}; "
        f"median of {args.repeats} queries\n"
    )

    rng = np.random.default_rng(args.seed)
    rows, checks = [], []
    for n in args.sizes:
        desc = unit(rng.standard_normal((n, args.views, DIM)))
        half = args.queries // 2
        revisit = desc[rng.integers(0, n, half), 0] + 0.05 * rng.standard_normal((half, DIM))
        q = unit(np.concatenate([revisit, rng.standard_normal((args.queries - half, DIM))]))
        t0 = time.perf_counter()
        db = make_database(desc)
        t_add = time.perf_counter() - t0
        db.descriptors  # noqa: B018 - builds the index matrix once, as the first query would
        t_db = median(
            measure(lambda db=db, q=q: db.query(q, min_similarity=0.5, top_k=args.top_k), args.repeats, 0.3)
        )
        top_db = top1_numpy(db, q, args.top_k)

        flat = desc.reshape(-1, DIM)
        owner = np.repeat(np.arange(n), args.views)
        t_mm = median(
            measure(lambda f=flat, o=owner, q=q: matmul_topk(f, o, q, args.top_k), args.repeats, 0.3)
        )
        top_mm = matmul_topk(flat, owner, q, args.top_k)[:, 0]
        t0 = time.perf_counter()
        tree = cKDTree(flat)
        t_tree_build = time.perf_counter() - t0
        t_tree = median(
            measure(
                lambda tree=tree, q=q: tree.query(q, k=args.top_k * args.views),
                max(1, args.repeats // 2),
                0.3,
            )
        )
        top_tree = kdtree_query(tree, owner, q, args.top_k, args.views)

        m = min(n, args.python_max)
        scale = n / m
        lists = desc[:m].tolist()
        q_list = q.tolist()
        t_py = median(measure(lambda a=lists, b=q_list: python_loop(a, b, args.top_k), 1)) * scale
        t_npdot = median(measure(lambda a=desc[:m], b=q: numpy_dot_loop(a, b, args.top_k), 1)) * scale
        note = "" if m == n else f" (extrapolated from {m})"
        for name, t in (
            ("pure-Python loop" + note, t_py),
            ("Python loop + np.dot" + note, t_npdot),
            (f"cKDTree (build {1e3 * t_tree_build:.0f} ms)", t_tree),
            ("q @ D.T + argpartition (lower bound)", t_mm),
            ("LocationDatabase.query", t_db),
        ):
            rows.append([n, name, 1e3 * t, 1e6 * t / args.queries, t / t_db])

        agree_py = agree_np = None
        if m == n:
            agree_py = float(np.mean(np.array([r[0] for r in python_loop(lists, q_list, 1)]) == top_db))
            agree_np = float(np.mean(np.array([r[0] for r in numpy_dot_loop(desc, q, 1)]) == top_db))
        found = float(np.mean(db.similarities(q).max(axis=1)[:half] > 0.5))
        checks.append(
            [
                n,
                float(np.mean(top_tree == top_db)),
                float(np.mean(top_mm == top_db)),
                agree_py,
                agree_np,
                1e3 * t_add,
                found,
            ]
        )

    print("Time per query (one call with all rows); ratio = method time / LocationDatabase.query time:")
    print(table(["N landmarks", "method", "ms/query", "us per query row", "time / query time"], rows))
    print("\nTop-1 agreement with LocationDatabase.query (fraction of query rows; - = not run on all N):")
    header = [
        "N landmarks",
        "cKDTree",
        "q @ D.T",
        "pure Python",
        "np.dot loop",
        "add() all, ms",
        "revisit rows found",
    ]
    print(table(header, checks))


if __name__ == "__main__":
    main()
