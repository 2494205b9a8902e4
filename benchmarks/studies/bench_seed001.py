"""Seed 001's landmark pipeline on real frames, beside OpenCV ORB measured in the same run.

Per frame (each frame's time is the best of ``--repeats`` calls, interleaved ours / ORB so both see
the same machine load; median and 90th percentile are then taken over the frames):

- detect     ``landmarks.detect_regions(img, "mst-laf")``
- describe   ``landmarks.extract_patches(img, regions)`` and ``describe_patch`` of every patch
- total      detect + describe
- baseline   ``cv2.ORB_create(nfeatures=500).detectAndCompute(img, None)``

Matching between neighbouring EuRoC frames (i, i+1), per image pair:

- ours       descriptor similarity ``D_i @ D_{i+1}^T``; tentatives = the best 2 regions of frame i+1
             per region of frame i with dot product >= 0.7; ``landmarks.verify_match(patch_i.pixels,
             image_{i+1}, patch_{i+1}.image_T_patch)`` for every tentative (timed one by one too)
- baseline   ORB descriptors, ``cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)``, then
             ``cv2.findHomography(..., cv2.RANSAC, 3.0)`` on the matches

and what it buys: verified region pairs (and their verified corners) against ORB RANSAC inliers.

Everything runs twice: with the default thread counts, then single-threaded: ``cv2.setNumThreads(1)``
and every loaded OpenBLAS (NumPy's, SciPy's and OpenCV's own copies) set to one thread through its
``*openblas_set_num_threads*`` entry point (ctypes), because NumPy's BLAS threads even the 60x225
descriptor products and OpenBLAS threads spin on the other core.  The team's target, <= 20 ms
median detect + describe at 640x480 on one core, is checked on the single-thread figures; the
"CPU/wall" figure of each block (process CPU time over wall time) shows how many cores it used.

Images: EuRoC V1_01 cam0 (752x480 grey) centre-cropped to 640x480, and that crop halved to 320x240
(INTER_AREA); corridor ``ref`` frames (160x120 colour) in grey, upsampled to 320x240 (INTER_LINEAR).
A dataset whose folder is absent is skipped with a message.

    python benchmarks/studies/bench_seed001.py [--repeats 3] [--frames 30] [--match-repeats 1]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import cv2
import numpy as np
from _common import environment, table

import landmarks
from landmarks.mst_laf import MstLafParams, interest_points, mst_clusters
from landmarks.patch_descriptor import describe_patch

EUROC = Path("/work/shared/data/euroc-v1-01-start/mav0/cam0/data")
CORRIDOR = Path("/work/shared/data/corridor-dev/ref")
SIMILARITY = 0.7  # tentative: descriptor dot product at least this
BEST_K = 2  # tentative: best regions of the other frame per region
RANSAC_PX = 3.0  # ORB baseline: findHomography reprojection threshold
TARGET_MS = 20.0  # team target: median detect + describe at 640x480, one core


@dataclass
class Dataset:
    name: str
    images: list[np.ndarray]
    match: bool  # neighbouring frames are matched (EuRoC only)


@dataclass
class FrameResult:
    """Per-frame best-of-repeats times (ms) and the features of the last call."""

    detect: list[float] = field(default_factory=list)
    describe: list[float] = field(default_factory=list)
    total: list[float] = field(default_factory=list)
    orb: list[float] = field(default_factory=list)
    interest: list[float] = field(default_factory=list)
    cluster: list[float] = field(default_factory=list)
    regions: list[int] = field(default_factory=list)
    keypoints: list[int] = field(default_factory=list)
    ours: list[tuple[list, np.ndarray]] = field(default_factory=list)  # (patches, descriptors)
    theirs: list[tuple[list, np.ndarray | None]] = field(default_factory=list)  # (keypoints, descriptors)
    cpu_over_wall: float = float("nan")


@dataclass
class MatchResultSet:
    """Per-image-pair times (ms), per-region-pair verify times (ms) and counts."""

    sim: list[float] = field(default_factory=list)
    select: list[float] = field(default_factory=list)
    verify: list[float] = field(default_factory=list)
    total: list[float] = field(default_factory=list)
    bf: list[float] = field(default_factory=list)
    ransac: list[float] = field(default_factory=list)
    orb_total: list[float] = field(default_factory=list)
    per_call: list[float] = field(default_factory=list)
    per_call_ok: list[float] = field(default_factory=list)
    per_call_rejected: list[float] = field(default_factory=list)
    regions: list[int] = field(default_factory=list)
    tentatives: list[int] = field(default_factory=list)
    verified: list[int] = field(default_factory=list)
    verified_regions: list[int] = field(default_factory=list)
    verified_corners: list[int] = field(default_factory=list)
    orb_keypoints: list[int] = field(default_factory=list)
    orb_matches: list[int] = field(default_factory=list)
    orb_inliers: list[int] = field(default_factory=list)
    cpu_over_wall: float = float("nan")


# --------------------------------------------------------------------------- threads


def _openblas_libs() -> list[tuple[str, object, object]]:
    """(path, set, get) of every OpenBLAS loaded in this process (found in /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas", "openblas"):
            for suffix in ("64_", ""):
                setter = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                getter = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                if setter is not None and getter is not None:
                    setter.argtypes, getter.restype = [ctypes.c_int], ctypes.c_int
                    found.append((Path(path).name, setter, getter))
                    break
            else:
                continue
            break
    return found


def limit_threads(n: int) -> dict[str, int]:
    """Set OpenCV and every loaded OpenBLAS to ``n`` threads; returns the previous counts."""
    saved = {"OpenCV": cv2.getNumThreads()}
    cv2.setNumThreads(n)
    for name, setter, getter in _openblas_libs():
        saved[name] = getter()
        setter(n)
    return saved


def restore_threads(saved: dict[str, int]) -> None:
    cv2.setNumThreads(saved["OpenCV"])
    for name, setter, _ in _openblas_libs():
        if name in saved:
            setter(saved[name])


def thread_counts() -> str:
    counts = [f"OpenCV {cv2.getNumThreads()}"] + [
        f"{name} {getter()}" for name, _, getter in _openblas_libs()
    ]
    return ", ".join(counts)


# --------------------------------------------------------------------------- data


def load_datasets(frames: int) -> list[Dataset]:
    out: list[Dataset] = []
    files = sorted(EUROC.glob("*.png")) if EUROC.is_dir() else []
    if not files:
        print(f"skipping EuRoC: no frames in {EUROC}")
    else:
        full = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files[:frames]]
        crops = []
        for g in full:
            h, w = g.shape
            x0, y0 = max(0, (w - 640) // 2), max(0, (h - 480) // 2)
            crops.append(np.ascontiguousarray(g[y0 : y0 + 480, x0 : x0 + 640]))
        halves = [cv2.resize(c, (320, 240), interpolation=cv2.INTER_AREA) for c in crops]
        w0, h0 = full[0].shape[1], full[0].shape[0]
        out.append(Dataset(f"EuRoC 640x480 (crop of {w0}x{h0})", crops, True))
        out.append(Dataset("EuRoC 320x240 (crop, halved)", halves, True))
    files = sorted(CORRIDOR.glob("*.jpg")) if CORRIDOR.is_dir() else []
    if not files:
        print(f"skipping corridor: no frames in {CORRIDOR}")
    else:
        imgs = []
        for f in files[:frames]:
            g = cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)
            imgs.append(cv2.resize(g, (320, 240), interpolation=cv2.INTER_LINEAR))
        h0, w0 = cv2.imread(str(files[0])).shape[:2]
        out.append(Dataset(f"corridor 320x240 (grey {w0}x{h0}, upsampled)", imgs, False))
    return out


# --------------------------------------------------------------------------- per frame


def ours_detect(img: np.ndarray) -> list:
    return landmarks.detect_regions(img, "mst-laf")


def ours_describe(img: np.ndarray, regions: list) -> tuple[list, np.ndarray]:
    patches = landmarks.extract_patches(img, regions)
    desc = np.stack([describe_patch(p.pixels) for p in patches]) if patches else np.zeros((0, 225))
    return patches, desc


def run_frames(ds: Dataset, repeats: int) -> FrameResult:
    res = FrameResult()
    orb = cv2.ORB_create(nfeatures=500)
    params = MstLafParams()
    # warm-up (first-call costs: imports, allocator, OpenCV kernels)
    r0 = ours_detect(ds.images[0])
    ours_describe(ds.images[0], r0)
    orb.detectAndCompute(ds.images[0], None)
    gc.collect()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for img in ds.images:
        best_d = best_s = best_t = best_o = float("inf")
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            regions = ours_detect(img)
            t1 = time.perf_counter()
            patches, desc = ours_describe(img, regions)
            t2 = time.perf_counter()
            kps, odesc = orb.detectAndCompute(img, None)
            t3 = time.perf_counter()
            best_d, best_s = min(best_d, t1 - t0), min(best_s, t2 - t1)
            best_t, best_o = min(best_t, t2 - t0), min(best_o, t3 - t2)
        # breakdown of the detector, once per frame
        t0 = time.perf_counter()
        pts = interest_points(img, params.points)
        t1 = time.perf_counter()
        mst_clusters(pts, params.clustering)
        t2 = time.perf_counter()
        res.detect.append(best_d * 1e3)
        res.describe.append(best_s * 1e3)
        res.total.append(best_t * 1e3)
        res.orb.append(best_o * 1e3)
        res.interest.append((t1 - t0) * 1e3)
        res.cluster.append((t2 - t1) * 1e3)
        res.regions.append(len(regions))
        res.keypoints.append(len(kps))
        res.ours.append((patches, desc))
        res.theirs.append((kps, odesc))
    res.cpu_over_wall = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
    return res


# --------------------------------------------------------------------------- matching


def match_ours(img_b: np.ndarray, a: tuple[list, np.ndarray], b: tuple[list, np.ndarray]):
    (pa, da), (pb, db) = a, b
    t0 = time.perf_counter()
    sim = da @ db.T if len(da) and len(db) else np.zeros((len(da), len(db)))
    t1 = time.perf_counter()
    tentatives = []
    k = min(BEST_K, sim.shape[1])
    if k:
        best = (
            np.argpartition(-sim, k - 1, axis=1)[:, :k]
            if sim.shape[1] > k
            else np.tile(np.arange(k), (len(sim), 1))
        )
        for i in range(len(sim)):
            for j in best[i]:
                if sim[i, j] >= SIMILARITY:
                    tentatives.append((i, int(j)))
    t2 = time.perf_counter()
    calls, ok_regions, corners, n_ok = [], set(), 0, 0
    for i, j in tentatives:
        c0 = time.perf_counter()
        r = landmarks.verify_match(pa[i].pixels, img_b, pb[j].image_T_patch)
        dt = (time.perf_counter() - c0) * 1e3
        calls.append((dt, r.verified))
        if r.verified:
            n_ok += 1
            ok_regions.add(i)
            corners += r.num_points
    t3 = time.perf_counter()
    return (
        (t1 - t0, t2 - t1, t3 - t2, t3 - t0),
        calls,
        (len(pa), len(tentatives), n_ok, len(ok_regions), corners),
    )


def match_orb(matcher, a: tuple[list, np.ndarray | None], b: tuple[list, np.ndarray | None]):
    (ka, da), (kb, db) = a, b
    t0 = time.perf_counter()
    matches = matcher.match(da, db) if da is not None and db is not None else []
    t1 = time.perf_counter()
    inliers = 0
    if len(matches) >= 4:
        src = np.float32([ka[m.queryIdx].pt for m in matches]).reshape(-1, 1, 2)
        dst = np.float32([kb[m.trainIdx].pt for m in matches]).reshape(-1, 1, 2)
        _, mask = cv2.findHomography(src, dst, cv2.RANSAC, RANSAC_PX)
        inliers = int(mask.sum()) if mask is not None else 0
    t2 = time.perf_counter()
    return (t1 - t0, t2 - t1, t2 - t0), (len(ka), len(matches), inliers)


def run_matching(ds: Dataset, fr: FrameResult, repeats: int) -> MatchResultSet:
    out = MatchResultSet()
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    if len(ds.images) >= 2:  # warm-up
        match_ours(ds.images[1], fr.ours[0], fr.ours[1])
        match_orb(matcher, fr.theirs[0], fr.theirs[1])
    gc.collect()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for i in range(len(ds.images) - 1):
        best_ours = best_orb = None
        for _ in range(max(1, repeats)):
            t_ours, calls, counts = match_ours(ds.images[i + 1], fr.ours[i], fr.ours[i + 1])
            t_orb, ocounts = match_orb(matcher, fr.theirs[i], fr.theirs[i + 1])
            if best_ours is None or t_ours[3] < best_ours[0][3]:
                best_ours = (t_ours, calls)
            if best_orb is None or t_orb[2] < best_orb[2]:
                best_orb = t_orb
        (t_sim, t_sel, t_ver, t_tot), calls = best_ours
        out.sim.append(t_sim * 1e3)
        out.select.append(t_sel * 1e3)
        out.verify.append(t_ver * 1e3)
        out.total.append(t_tot * 1e3)
        out.bf.append(best_orb[0] * 1e3)
        out.ransac.append(best_orb[1] * 1e3)
        out.orb_total.append(best_orb[2] * 1e3)
        out.per_call += [c for c, _ in calls]
        out.per_call_ok += [c for c, ok in calls if ok]
        out.per_call_rejected += [c for c, ok in calls if not ok]
        for name, v in zip(
            ("regions", "tentatives", "verified", "verified_regions", "verified_corners"), counts, strict=True
        ):
            getattr(out, name).append(v)
        for name, v in zip(("orb_keypoints", "orb_matches", "orb_inliers"), ocounts, strict=True):
            getattr(out, name).append(v)
    out.cpu_over_wall = (time.process_time() - cpu0) / max(time.perf_counter() - wall0, 1e-9)
    return out


# --------------------------------------------------------------------------- report


def med(v) -> float:
    return float(np.median(v)) if len(v) else float("nan")


def p90(v) -> float:
    return float(np.percentile(v, 90)) if len(v) else float("nan")


def ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")


def frame_rows(ds: Dataset, fr: FrameResult) -> list[list[object]]:
    om, op = med(fr.orb), p90(fr.orb)
    rows = []
    for stage, v in (
        ("(a) detect_regions", fr.detect),
        ("(b) patches + describe", fr.describe),
        ("(c) detect + describe", fr.total),
    ):
        rows.append([ds.name, stage, len(v), med(v), p90(v), om, op, ratio(med(v), om), ratio(p90(v), op)])
    return rows


def breakdown_rows(ds: Dataset, fr: FrameResult) -> list[list[object]]:
    rest = [d - a - b for d, a, b in zip(fr.detect, fr.interest, fr.cluster, strict=True)]
    return [
        [
            ds.name,
            med(fr.interest),
            med(fr.cluster),
            med(rest),
            med(fr.describe),
            med(fr.regions),
            med(fr.keypoints),
            fr.cpu_over_wall,
        ]
    ]


def match_rows(ds: Dataset, m: MatchResultSet) -> list[list[object]]:
    def row(what, ours, orb_name, orb):
        return [
            ds.name,
            what,
            med(ours),
            p90(ours),
            orb_name,
            med(orb),
            p90(orb),
            ratio(med(ours), med(orb)),
            ratio(p90(ours), p90(orb)),
        ]

    return [
        row("whole matching / image pair", m.total, "BF + RANSAC", m.orb_total),
        row(
            "  similarity + tentatives",
            [a + b for a, b in zip(m.sim, m.select, strict=True)],
            "BF match",
            m.bf,
        ),
        row("  verification of all tentatives", m.verify, "RANSAC", m.ransac),
        row("verify_match / region pair", m.per_call, "BF + RANSAC / image pair", m.orb_total),
        row("  ... verified pairs only", m.per_call_ok, "BF + RANSAC / image pair", m.orb_total),
        row("  ... rejected pairs only", m.per_call_rejected, "BF + RANSAC / image pair", m.orb_total),
    ]


def yield_rows(ds: Dataset, m: MatchResultSet) -> list[list[object]]:
    ms_per_corner = ratio(sum(m.total), sum(m.verified_corners))
    ms_per_inlier = ratio(sum(m.orb_total), sum(m.orb_inliers))
    return [
        [
            ds.name,
            len(m.total),
            med(m.regions),
            med(m.tentatives),
            med(m.verified),
            med(m.verified_regions),
            med(m.verified_corners),
            med(m.orb_keypoints),
            med(m.orb_matches),
            med(m.orb_inliers),
            ms_per_corner,
            ms_per_inlier,
            m.cpu_over_wall,
        ]
    ]


def run_mode(label: str, datasets: list[Dataset], args: argparse.Namespace) -> dict[str, FrameResult]:
    print(f"\n## {label}: threads {thread_counts()}\n")
    frames, fr_rows, bd_rows, m_rows, y_rows = {}, [], [], [], []
    for ds in datasets:
        fr = run_frames(ds, args.repeats)
        frames[ds.name] = fr
        fr_rows += frame_rows(ds, fr)
        bd_rows += breakdown_rows(ds, fr)
        if ds.match:
            m = run_matching(ds, fr, args.match_repeats)
            m_rows += match_rows(ds, m)
            y_rows += yield_rows(ds, m)
    print(
        f"Per frame, ms (each frame best of {args.repeats}; median / p90 over frames); "
        "baseline ORB(500) detectAndCompute:"
    )
    print(
        table(
            [
                "dataset",
                "stage",
                "frames",
                "ours med",
                "ours p90",
                "ORB med",
                "ORB p90",
                "ratio med",
                "ratio p90",
            ],
            fr_rows,
        )
    )
    print(
        "\nWhere detection time goes (median ms per frame; remainder = ellipses, filters, sort) and counts:"
    )
    print(
        table(
            [
                "dataset",
                "interest pts",
                "MST clusters",
                "remainder",
                "describe",
                "regions",
                "ORB kps",
                "CPU/wall",
            ],
            bd_rows,
        )
    )
    if m_rows:
        print(
            f"\nMatching neighbouring frames, ms (image pair best of {args.match_repeats}; "
            f"tentatives: dot >= {SIMILARITY}, best {BEST_K}; ORB: BFMatcher Hamming crossCheck + "
            f"findHomography RANSAC {RANSAC_PX} px):"
        )
        print(
            table(
                ["dataset", "ours", "med", "p90", "ORB baseline", "med", "p90", "ratio med", "ratio p90"],
                m_rows,
            )
        )
        print(
            "\nWhat the matching buys, median per image pair (ms/corr = total matching ms over all pairs / "
            "verified corners, resp. RANSAC inliers):"
        )
        print(
            table(
                [
                    "dataset",
                    "pairs",
                    "regions",
                    "tentatives",
                    "verified",
                    "regions verif.",
                    "verif. corners",
                    "ORB kps",
                    "ORB matches",
                    "ORB inliers",
                    "ours ms/corr",
                    "ORB ms/corr",
                    "CPU/wall",
                ],
                y_rows,
            )
        )
    return frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="calls per frame (best is kept), default 3")
    ap.add_argument("--frames", type=int, default=30, help="frames per dataset (first N), default 30")
    ap.add_argument(
        "--match-repeats", type=int, default=1, help="runs per image pair of the matching, default 1"
    )
    args = ap.parse_args()

    t_start = time.perf_counter()
    print("# seed 001 landmarks (mst-laf + patch descriptor + verify_match) vs OpenCV ORB, real frames\n")
    print(environment())
    print(f"OpenCV {cv2.__version__}, default threads {cv2.getNumThreads()}")
    print(f"frames {args.frames}, repeats {args.repeats}, match repeats {args.match_repeats}")
    datasets = load_datasets(args.frames)
    if not datasets:
        print("no dataset found: nothing to measure")
        return

    run_mode("default threads", datasets, args)
    saved = limit_threads(1)
    try:
        single = run_mode("single thread: cv2.setNumThreads(1), OpenBLAS 1 thread", datasets, args)
    finally:
        restore_threads(saved)

    print("\n## Target: median detect + describe <= 20 ms at 640x480 on one core (single-thread block)")
    key = next((name for name in single if name.startswith("EuRoC 640x480")), None)
    if key is None:
        print("not checked: EuRoC 640x480 frames absent")
    else:
        fr = single[key]
        m = med(fr.total)
        verdict = "MET" if m <= TARGET_MS else f"NOT MET ({m / TARGET_MS:.1f}x the target)"
        print(
            f"{key}: median {m:.1f} ms (detect {med(fr.detect):.1f} + describe {med(fr.describe):.1f}), "
            f"p90 {p90(fr.total):.1f} ms; ORB {med(fr.orb):.1f} ms -> {verdict}"
        )
    print(f"\nwall time of the benchmark: {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
