"""Query latency, build time and recall of the location database's indexes: exact numpy, faiss HNSW.

One query is a keyframe's regions (``--queries`` rows, 30) against the database, ``top_k`` = 3
landmarks per row, matches above the similarity bound (0.8 for "patch", the loop closer's T_A;
0.636 for "gabor", seed 000's ``d <= 20``; none for "sift", as the keyframe recognizer
``landmarks.recognition.keyframe`` asks: every row's top 3 count), with an ``allowed`` mask that
excludes the most recent 2 % of the landmarks, as ``slam.loops.detect_loop`` excludes the last
metres.  Each size N is a fresh database of N landmarks with ``--views`` rows each; the exact index
(the numpy matrix product the database always had) is measured in the same run on the same data,
and every ratio is against it.

Synthetic fill, since no real map has 1e5 landmarks:

- "patch": smooth random 15x15 patches (white noise blurred by sigma = 2 px, zero mean, unit
  norm; 90 % of their variance in 13-20 directions, as real patch descriptors have about 13), each
  landmark's views its base patch plus a blurred perturbation (NCC about 0.95 with each other);
  half the query rows are revisits (a stored landmark's base perturbed more, NCC about 0.9), half
  new patches;
- "gabor": draws of a multivariate Gaussian fitted to the logarithm of the real Gabor rows of the
  data below (mean and covariance of the stored rows), each component of a landmark's views and of
  a revisit scaled by log-normal noise (sigma 0.1); half the query rows revisits, half new draws.
  Until 2026-12-13 the base rows were real rows with log-normal noise (sigma 0.3) on each component
  (``--gabor-fill resampled``): 68 noisy copies of each real row at 1e5, spread over 28 dimensions
  (90 % of the alpha-scaled variance) where the real rows need 9; the fitted Gaussian needs 10;
- "sift": draws of a multivariate Gaussian fitted to the real RootSIFT rows (mean and covariance of
  the stored rows), put through SIFT's steps as the histogram they are the square root of:
  negative values 0, squared, L2 norm, clamp at 0.2, renormalize, x512 to integers, L1 norm,
  square root (non-negative, unit norm).  A landmark's views are draws correlated with its base
  draw (``tau`` 0.3: similarity about 0.98 between views), a revisit less (0.8: about 0.93 to a
  view; the corridor's real revisits have about 0.92); half the query rows revisits, half new
  draws.  Until 2026-12-13 the fill was a hand-made histogram model fitted to the rows of a buggy
  ``describe_patch_sift`` (2x2 of the 4x4 cells filled): on the fixed rows it spread over 91
  dimensions (90 % of the variance) where real rows need 32.

Both fitted models are checked against the real rows at the end of the output (similarity of
unrelated rows, dimensions, and the best and 3rd best similarity of real asked rows among the
other datasets' rows against as many synthetic rows fitted without their dataset).

"search ms" is the faiss graph search alone (the same queries, timed right after; the rest of a
query is the candidate bookkeeping, the exact re-ranking and Python).  The graph search splits a
query's rows over the cores (``landmarks.index.search_threads``: 2 on the test machine); "1 thread
ms" is the whole query again with the graph searched on the calling thread alone, as until
2026-12-22 — the figure of the search's work rather than of its latency.  Growth is printed for each
index and for ``"auto"``, the default (exact below ``auto_min_rows`` rows, the graph from there).

Recall is the fraction of the exact index's (query row, landmark) matches that the HNSW index
returns too; its similarities are exact by construction (re-ranking), and "identical" counts the
queries whose whole answer (landmarks, views, order; similarities within 1e-12, the re-ranking's
row-by-row dot products against the exact index's matrix product) equals exact search's.

Real data (``--real``, default ``../shared/data`` beside the project, skipped when absent):
seed 001 "patch" descriptors of MST-LAF regions and seed 000 "gabor" descriptors of
Kadir–Brady regions of corridor-dev (reference frames stored, query frames asked), EuRoC V1_01
(even frames stored, odd asked; 320 px wide) and HPatches v_churchill (image 1 stored, 2-6
asked; 320 px wide); one landmark per region.  The real landmarks are searched alone and again
appended to the largest synthetic database (the real queries then have to find them among N
distractors; no landmark excluded there: the real ones come last and the 2 % mask would hide them).

    python benchmarks/speed/bench_database.py [--sizes 1000 10000 100000] [--views 3] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import cv2
import numpy as np
from _common import SHARED_DATA, environment, median, table

from landmarks import (
    Landmark,
    LocationDatabase,
    Patch,
    Region,
    describe_regions,
    detect_regions,
    extract_patches,
)
from landmarks.classify import GABOR_UNRELATED_DISTANCE, descriptor_similarities
from landmarks.gabor import fit_alphas
from landmarks.index import IndexParams
from landmarks.patch_descriptor import describe_patches

BOUND = {"patch": 0.8, "gabor": 1.0 - 20.0 / 55.0, "sift": -np.inf}
REGION = Region(center=np.zeros(2), shape=np.eye(2), scale=1.0, saliency=1.0, detector="bench")
PATCH = Patch(pixels=np.zeros((60, 60), np.float32), image_T_patch=np.eye(3))


def unit(x: np.ndarray) -> np.ndarray:
    x = x - x.mean(axis=-1, keepdims=True)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def smooth_patches(rng: np.random.Generator, n: int, sigma: float = 2.0) -> np.ndarray:
    """``n`` patch descriptors of blurred white noise (zero mean, unit norm, 225-D)."""
    noise = rng.standard_normal((n, 15, 15)).astype(np.float32)
    blur = [cv2.GaussianBlur(p, (0, 0), sigma, borderType=cv2.BORDER_REFLECT).ravel() for p in noise]
    return unit(np.asarray(blur, np.float64))


@dataclass
class Workload:
    """Landmark rows (n, views, d), query batches, the similarity bound and the gabor alphas."""

    descriptor: str
    rows: np.ndarray
    batches: list[np.ndarray]
    alphas: np.ndarray | None = None


def synthetic_patch(rng: np.random.Generator, n: int, views: int, queries: int, batches: int) -> Workload:
    base = smooth_patches(rng, n)
    rows = np.stack([unit(base + 0.3 * smooth_patches(rng, n, 1.0)) for _ in range(views)], axis=1)
    half = queries // 2
    out = []
    for _ in range(batches):
        revisit = unit(base[rng.integers(0, n, half)] + 0.4 * smooth_patches(rng, half, 1.0))
        out.append(np.concatenate([revisit, smooth_patches(rng, queries - half)]))
    return Workload("patch", rows, out)


def gabor_base(rng: np.random.Generator, real: np.ndarray, n: int, fill: str = "fitted") -> np.ndarray:
    """``n`` synthetic gabor rows: draws of a Gaussian fitted to the logarithm of the ``real`` rows
    ("fitted"), or real rows each component scaled by log-normal noise, sigma 0.3 ("resampled",
    the fill until 2026-12-13: at 1e5, 68 noisy copies of each of the 1477 real rows)."""
    if fill == "resampled":
        return real[rng.integers(0, len(real), n)] * rng.lognormal(0, 0.3, (n, real.shape[1]))
    return np.exp(Gaussian.fit(np.log(real)).draw(rng, n))


def synthetic_gabor(
    rng: np.random.Generator, real: np.ndarray, n: int, views: int, queries: int, batches: int,
    fill: str = "fitted",
) -> Workload:  # fmt: skip
    base = gabor_base(rng, real, n, fill)
    rows = np.stack([base * rng.lognormal(0, 0.1, base.shape) for _ in range(views)], axis=1)
    half = queries // 2
    out = []
    for _ in range(batches):
        pick = base[rng.integers(0, n, half)]
        fresh = gabor_base(rng, real, queries - half, fill)
        out.append(np.concatenate([pick * rng.lognormal(0, 0.1, pick.shape), fresh]))
    return Workload("gabor", rows, out, fit_alphas(real))


def root_sift(h: np.ndarray) -> np.ndarray:
    """RootSIFT rows of gradient histograms ``h`` (n, 128), OpenCV's normalization steps."""
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    h = np.minimum(h, 0.2)
    h = np.floor(np.minimum(512.0 * h / np.linalg.norm(h, axis=-1, keepdims=True), 255.0))
    return np.sqrt(h / h.sum(axis=-1, keepdims=True))


@dataclass(frozen=True)
class Gaussian:
    """A multivariate Gaussian fitted to real rows (or to their logarithm), to draw synthetic ones."""

    mean: np.ndarray
    factor: np.ndarray  # (d, d): draws are ``mean + factor @ n``, n standard normal

    @classmethod
    def fit(cls, rows: np.ndarray) -> Gaussian:
        w, v = np.linalg.eigh(np.cov(rows.T))
        return cls(rows.mean(axis=0), v * np.sqrt(np.clip(w, 0.0, None)))

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return self.mean + rng.standard_normal((n, len(self.mean))) @ self.factor.T

    def near(self, rng: np.random.Generator, z: np.ndarray, tau: float) -> np.ndarray:
        """Draws correlated with ``z``: ``z`` plus ``tau`` times an independent draw about the mean,
        shrunk back by sqrt(1 + tau^2) so that they have the model's distribution too."""
        noise = rng.standard_normal(z.shape) @ self.factor.T
        return self.mean + (z - self.mean + tau * noise) / np.sqrt(1.0 + tau * tau)


def sift_rows(z: np.ndarray) -> np.ndarray:
    """RootSIFT rows of Gaussian draws ``z``: negative values 0, squared (a histogram), SIFT's steps."""
    return root_sift(np.maximum(z, 0.0) ** 2)


def synthetic_sift(
    rng: np.random.Generator, model: Gaussian, n: int, views: int, queries: int, batches: int
) -> Workload:
    base = model.draw(rng, n)
    rows = np.stack([sift_rows(model.near(rng, base, 0.3)) for _ in range(views)], axis=1)
    half = queries // 2
    out = []
    for _ in range(batches):
        revisit = sift_rows(model.near(rng, base[rng.integers(0, n, half)], 0.8))
        out.append(np.concatenate([revisit, sift_rows(model.draw(rng, queries - half))]))
    return Workload("sift", rows, out)


def fill_check(descriptor: str, sets: list, fill: str, rng: np.random.Generator) -> list[list]:
    """Statistics of real rows against synthetic ones (table rows): the similarity of unrelated rows
    (random pairs; median, 5th-95th percentile), dimensions holding 90 % of the variance (of the
    alpha-scaled rows for gabor), and each dataset's asked rows' best and 3rd best similarity
    among the other datasets' stored rows against as many synthetic rows fitted to those rows
    (medians over the datasets' rows, averaged over the datasets)."""
    stored = {name: np.concatenate(s) for name, s, _ in sets}
    pool = np.concatenate(list(stored.values()))
    alphas = fit_alphas(pool) if descriptor == "gabor" else None

    def make(real: np.ndarray, n: int) -> np.ndarray:
        if descriptor == "gabor":
            return gabor_base(rng, real, n, fill)
        return sift_rows(Gaussian.fit(real).draw(rng, n))

    def sim(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return descriptor_similarities(a, b, descriptor, alphas) if descriptor == "gabor" else a @ b.T

    def stats(x: np.ndarray) -> list:
        i, j = rng.integers(0, len(x), (2, 20000))
        i, j = i[i != j], j[i != j]
        if alphas is None:
            pairs = np.einsum("ij,ij->i", x[i], x[j])
        else:  # seed 000's similarity of the pairs, 1 - d / 55
            pairs = 1.0 - np.abs((x[i] - x[j]) / alphas).sum(axis=1) / GABOR_UNRELATED_DISTANCE
        scaled = x / alphas if alphas is not None else x
        ev = np.sort(np.linalg.eigvalsh(np.cov(scaled.T)))[::-1]
        dims = int(np.searchsorted(np.cumsum(ev) / ev.sum(), 0.9)) + 1
        p5, p50, p95 = np.percentile(pairs, [5, 50, 95])
        return [f"{p50:.3f} ({p5:.3f}-{p95:.3f})", dims]

    out = []
    nn = {"real": [], "synthetic": []}
    for name, _, asked in sets:
        others = np.concatenate([r for k, r in stored.items() if k != name])
        q = np.concatenate(asked)
        for label, x in (("real", others), ("synthetic", make(others, len(others)))):
            top = -np.sort(-sim(q, x), axis=1)
            nn[label].append(np.median(top[:, [0, 2]], axis=0))
    for label, x in (("real", pool), ("synthetic", make(pool, len(pool)))):
        best, third = np.mean(nn[label], axis=0)
        out.append([descriptor, label if label == "real" else f"synthetic ({fill})", *stats(x)])
        out[-1].append(f"{best:.3f} / {third:.3f}")
    return out


def build(work: Workload, params: IndexParams, extra: list[np.ndarray] | None = None) -> tuple:
    """The database of the workload's landmarks (and ``extra`` one-row landmarks after them);
    seconds to add them all and run a first query (which grows the HNSW graph)."""
    db = LocationDatabase(work.descriptor, work.alphas, params)
    t0 = time.perf_counter()
    all_rows = list(work.rows) + [r[None] for r in (extra if extra is not None else [])]
    for i, r in enumerate(all_rows):
        db.add(Landmark(id=i, keyframe=i, region=REGION, patch=PATCH, descriptors=r, view_transforms=None))
    db.query(all_rows[0], min_similarity=BOUND[work.descriptor])
    return db, time.perf_counter() - t0


def run_queries(
    db: LocationDatabase, work: Workload, repeats: int, recent: int = 50
) -> tuple[float, float, list, float, float]:
    """Median and smallest seconds per query over batches x repeats, each batch's answer, the
    median seconds of the graph search alone, and the median seconds per query with the graph
    searched on one thread (both nan without a graph).

    The most recent ``1/recent`` of the landmarks are not allowed (0: all are).  The smallest is
    what the machine can do when no other job interferes (the test machine is shared: its threaded
    matrix products in particular wait for busy cores)."""
    allowed = np.ones(len(db), bool)
    if recent:
        allowed[len(db) - len(db) // recent :] = False
    kw = {"min_similarity": BOUND[work.descriptor], "top_k": 3, "allowed": allowed}
    times, answers, search, single = [], [], [], []
    for q in work.batches:
        answers.append(db.query(q, **kw))
        for _ in range(repeats):
            t0 = time.perf_counter()
            db.query(q, **kw)
            times.append(time.perf_counter() - t0)
        if db.uses_graph and repeats:  # the faiss search of the same query, alone; then on one thread
            k = min(db.index.candidates * (2 if work.descriptor == "gabor" else 1), db.num_rows)
            graph_q, rows = db._graph_rows(q), db._allowed_rows(allowed)
            for _ in range(repeats):
                t0 = time.perf_counter()
                db._graph.search(graph_q, k, rows)
                search.append(time.perf_counter() - t0)
            db._graph.threads = 1
            for _ in range(repeats):
                t0 = time.perf_counter()
                db.query(q, **kw)
                single.append(time.perf_counter() - t0)
            db._graph.threads = None
    nan = float("nan")
    if not times:
        return nan, nan, answers, nan, nan
    t_search, t_single = (median(x) if x else nan for x in (search, single))
    return median(times), min(times), answers, t_search, t_single


def agreement(exact: list, ann: list) -> tuple[float, float, int]:
    """Recall of exact's (query, landmark) matches, fraction of identical answers, exact matches."""
    found = total = same = 0
    for e, a in zip(exact, ann, strict=True):
        pairs_e = {(m.query_index, m.landmark_index) for m in e}
        pairs_a = {(m.query_index, m.landmark_index) for m in a}
        found += len(pairs_e & pairs_a)
        total += len(pairs_e)
        same += [(m.query_index, m.landmark_index, m.view) for m in e] == [
            (m.query_index, m.landmark_index, m.view) for m in a
        ] and all(abs(x.similarity - y.similarity) <= 1e-12 for x, y in zip(e, a, strict=True))
    return (found / total if total else float("nan")), same / len(exact), total


def real_descriptors(root: Path) -> dict[str, list[tuple[str, list[np.ndarray], list[np.ndarray]]]]:
    """Per descriptor: (dataset, stored images' descriptor rows, asked images' rows)."""
    euroc = sorted((root / "euroc-v1-01-start/mav0/cam0/data").glob("*.png"))
    churchill = root / "hpatches-v-churchill"
    sets = {
        "corridor-dev": tuple(sorted((root / "corridor-dev" / s).glob("*.jpg")) for s in ("ref", "query")),
        "euroc-v1-01": (euroc[0::2], euroc[1::2]),
        "hpatches-v-churchill": ([churchill / "1.png"], [churchill / f"{k}.png" for k in range(2, 7)]),
    }
    out: dict[str, list] = {"patch": [], "gabor": [], "sift": []}
    for name, (stored, asked) in sets.items():
        per: dict[str, list[list[np.ndarray]]] = {d: [[], []] for d in out}
        for side, files in enumerate((stored, asked)):
            for f in files:
                image = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                if image.shape[1] > 320:
                    image = cv2.resize(image, (320, round(image.shape[0] * 320 / image.shape[1])))
                for descriptor, detector in (("patch", "mst-laf"), ("gabor", "kadir-brady")):
                    regions = detect_regions(image, detector)
                    if regions:
                        per[descriptor][side].append(describe_regions(image, regions, descriptor))
                    if regions and detector == "kadir-brady":  # as the keyframe recognizer does
                        patches = extract_patches(image, regions)
                        per["sift"][side].append(describe_patches([p.pixels for p in patches], "sift"))
        for descriptor in out:
            out[descriptor].append((name, *per[descriptor]))
    return out


def batched(images: list[np.ndarray], size: int) -> list[np.ndarray]:
    """Query batches of about ``size`` rows from consecutive images (small images have few regions)."""
    out, cur = [], []
    for rows in images:
        cur.append(rows)
        if sum(len(r) for r in cur) >= size:
            out.append(np.concatenate(cur))
            cur = []
    if cur:
        out.append(np.concatenate(cur))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 3000, 10000, 100000], help="landmarks")
    ap.add_argument("--gabor-sizes", type=int, nargs="*", default=[1000, 10000, 100000])
    ap.add_argument("--sift-sizes", type=int, nargs="*", default=[1000, 10000, 100000])
    ap.add_argument(
        "--gabor-fill", choices=("fitted", "resampled"), default="fitted",
        help="synthetic gabor rows: log-Gaussian draws fitted to the real rows (default), or noisy real rows",
    )  # fmt: skip
    ap.add_argument("--views", type=int, default=3, help="descriptor rows per landmark (demo map: 3.2)")
    ap.add_argument("--queries", type=int, default=30, help="descriptor rows per query")
    ap.add_argument("--batches", type=int, default=10, help="different queries per size")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats of each query (median reported)")
    ap.add_argument("--real", type=Path, default=SHARED_DATA)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    hnsw = IndexParams(kind="hnsw")
    exact = IndexParams(kind="exact")
    print(environment())
    print(f"HNSW parameters: {hnsw}")
    print(
        f"{args.views} rows per landmark; {args.queries} query rows x {args.batches} queries x "
        f"{args.repeats} repeats; top_k=3; bound {BOUND}\n"
    )
    rng = np.random.default_rng(args.seed)
    real = real_descriptors(args.real) if args.real.is_dir() else None
    if real is None:
        print(f"no real data at {args.real}: real-data recall skipped\n")

    speed, recall, largest = [], [], {}
    planned = {"patch": args.sizes, "gabor": args.gabor_sizes if real else []}
    planned["sift"] = args.sift_sizes if real else []
    plan = [(descriptor, n) for descriptor, ns in planned.items() for n in ns]
    for descriptor, n in plan:
        if descriptor == "patch":
            work = synthetic_patch(rng, n, args.views, args.queries, args.batches)
        elif descriptor == "gabor":
            pool = np.concatenate([r for _, stored, _ in real["gabor"] for r in stored])
            work = synthetic_gabor(rng, pool, n, args.views, args.queries, args.batches, args.gabor_fill)
        else:  # a Gaussian fitted to the real stored sift rows
            pool = np.concatenate([r for _, stored, _ in real["sift"] for r in stored])
            work = synthetic_sift(rng, Gaussian.fit(pool), n, args.views, args.queries, args.batches)
        db_exact, build_exact = build(work, exact)
        t_exact, best_exact, ans_exact, *_ = run_queries(db_exact, work, args.repeats)
        db_hnsw, build_hnsw = build(work, hnsw)
        t_hnsw, best_hnsw, ans_hnsw, t_search, t_single = run_queries(db_hnsw, work, args.repeats)
        rec, same, total = agreement(ans_exact, ans_hnsw)
        rows = db_exact.num_rows
        ms_exact = [1e3 * t_exact, 1e3 * best_exact]
        speed.append([descriptor, n, rows, "exact", *ms_exact, "-", "-", 1.0, build_exact])
        speed.append(
            [
                descriptor, n, rows, "hnsw", 1e3 * t_hnsw, 1e3 * best_hnsw, 1e3 * t_search, 1e3 * t_single,
                t_hnsw / t_exact, build_hnsw,
            ]
        )  # fmt: skip
        recall.append([f"synthetic {descriptor}", n, total, f"{rec:.4f}", same])
        print(f"  {descriptor} N={n}: exact {1e3 * t_exact:.2f} ms, hnsw {1e3 * t_hnsw:.2f} ms", flush=True)
        if n == max(planned[descriptor]):
            largest[descriptor] = work
        del db_exact, db_hnsw

    if real is not None:
        for descriptor, sets in real.items():
            for name, stored, asked in sets:
                rows = np.concatenate(stored)
                alphas = fit_alphas(rows) if descriptor == "gabor" else None
                work = Workload(descriptor, rows[:, None, :], batched(asked, args.queries), alphas)
                answers = {}
                for params in (exact, hnsw):
                    db, _ = build(work, params)
                    answers[params.kind] = run_queries(db, work, 0)[2]
                rec, same, total = agreement(answers["exact"], answers["hnsw"])
                recall.append([f"{name} {descriptor}", len(rows), total, f"{rec:.4f}", same])
            if descriptor in largest:
                # the real landmarks behind the largest synthetic database, real queries
                big = largest[descriptor]
                stored_rows = [r for _, stored, _ in sets for r in np.concatenate(stored)]
                asked = [b for _, _, a in sets for b in batched(a, args.queries)]
                work = Workload(descriptor, big.rows, asked, big.alphas)
                answers = {}
                for params in (exact, hnsw):
                    db, _ = build(work, params, stored_rows)
                    # none excluded: the real landmarks come last, the usual mask would hide them
                    answers[params.kind] = run_queries(db, work, 0, recent=0)[2]
                    del db
                rec, same, total = agreement(answers["exact"], answers["hnsw"])
                n = len(big.rows) + len(stored_rows)
                recall.append([f"all real {descriptor} + synthetic", n, total, f"{rec:.4f}", same])

    print("\nQuery latency (median, best; ratio = median / exact's median at the same N), build time:")
    header = ["descriptor", "N landmarks", "rows", "index", "ms/query", "best ms", "search ms"]
    header += ["1 thread ms", "ratio", "build s"]
    print(table(header, speed))
    for descriptor in ("patch", "gabor", "sift"):
        t = {(r[1], r[3]): r[4] for r in speed if r[0] == descriptor}
        sizes = sorted({n for n, _ in t})
        if len(sizes) > 1:
            grow = ", ".join(f"{k} {t[(sizes[-1], k)] / t[(sizes[0], k)]:.2f}x" for k in ("exact", "hnsw"))
            one = {r[1]: r[7] for r in speed if r[0] == descriptor and r[3] == "hnsw"}
            grow += f", hnsw on 1 thread {one[sizes[-1]] / one[sizes[0]]:.2f}x"
            rows = {r[1]: r[2] for r in speed if r[0] == descriptor}
            auto = {n: t[(n, "hnsw" if IndexParams().uses_graph(rows[n]) else "exact")] for n in sizes}
            print(
                f"{descriptor}: growth from N={sizes[0]} to N={sizes[-1]}: {grow}, "
                f"auto (the default) {auto[sizes[-1]] / auto[sizes[0]]:.2f}x"
            )
    print("\nHNSW against exact search (recall of exact's matches; identical = whole answers equal):")
    print(table(["data", "N landmarks", "exact matches", "recall", "identical"], recall))
    if real is not None:  # its own generator: the workloads above do not depend on this check
        check_rng = np.random.default_rng(args.seed + 1)
        checks = fill_check("sift", real["sift"], "fitted", check_rng)
        checks += fill_check("gabor", real["gabor"], args.gabor_fill, check_rng)
        print("\nSynthetic fill against real rows (similarity of unrelated rows; dimensions for 90 % of")
        print("the variance; asked rows' best / 3rd best among the other datasets' stored rows, or as")
        print("many synthetic rows fitted to those):")
        header = ["descriptor", "rows", "unrelated pairs, median (5-95 %)", "90 % dims", "best / 3rd"]
        print(table(header, checks))
    print(f"\nload average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
