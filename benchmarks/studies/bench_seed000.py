"""Seed 000's landmarks on real frames: speed beside OpenCV ORB, and accuracy against ground truth.

Speed, per frame (each frame's time is the best of ``--repeats`` calls, interleaved ours / ORB so
both see the same machine load; median and 90th percentile over the frames), single-threaded:
``cv2.setNumThreads(1)`` and every loaded OpenBLAS set to one thread (as ``bench_seed001.py``);
the Gabor FFTs run with ``workers=1``:

- detect     ``landmarks.detect_regions(img, "kadir-brady")`` (on the 320x240-pixel coarse image)
- describe   ``landmarks.describe_regions(img, regions, "gabor")`` (patches from ``img``)
- total      detect + describe; the team's target is <= 20 ms median at 640x480 on one core
- baseline   ``cv2.ORB_create(nfeatures=500).detectAndCompute(img, None)``

Images: EuRoC V1_01 cam0 (752x480) centre-cropped to 640x480 and that crop halved to 320x240;
corridor ``ref`` frames (160x120 colour) in grey, upsampled to 320x240.

Accuracy (``--accuracy``, the figures of docs/results/seed000.md):

- HPatches ``v_churchill`` resized to 480x640 (the paper's patch resolution; H_1_k rescaled):
  repeatability of image 1's regions in image k (mapped centre within N px of a region of image
  k, scale ratio < 1.3, N = 4, 6, 8 px at 480x640, i.e. 2, 3, 4 px of the coarse image), and the
  Gabor distances of true correspondences against non-overlapping pairs;
- EuRoC: frames i and i+4 (0.2 s), regions followed by Lucas–Kanade (forward-backward 1 px) and
  kept when the followed centre agrees within 2 px with the ground-truth motion (the rotation
  homography ``K R K^-1`` on undistorted points: over this clip the camera moves < 5 mm);
  and seed 001's ``verify_match`` on kadir-brady regions with seed 001's EuRoC protocol;
- corridor: the distinctiveness filter on all 112 frames, counted by what the regions lie on
  (look-alike green doors, the fisheye rim, the rest), the figure docs/results/seed000_corridor.png, and
  seed 000's localisation of the query frames by minimum-distance classification against
  landmarks learned from the reference frames, for a sweep of the twin threshold.

    python benchmarks/studies/bench_seed000.py [--repeats 3] [--frames 30] [--accuracy] [--figure PATH]
"""

from __future__ import annotations

import argparse
import csv
import gc
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory
sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_seed001, its neighbour

import cv2
import numpy as np
from _common import REPO_ROOT, environment, table
from bench_seed001 import limit_threads, load_datasets, restore_threads, thread_counts
from scipy.spatial.transform import Rotation

import landmarks
from landmarks import classify, gabor
from landmarks.analysis import distinctiveness, reliability
from landmarks.analysis import region_metrics as rm

DATA = Path("/work/shared/data")
TARGET_MS = 20.0
TOLERANCES = (4.0, 6.0, 8.0)  # churchill centre tolerance, px at 480x640
EUROC_STEP = 4
FIGURE = REPO_ROOT / "docs" / "results" / "seed000_corridor.png"


@dataclass
class Times:
    detect: list[float] = field(default_factory=list)
    describe: list[float] = field(default_factory=list)
    total: list[float] = field(default_factory=list)
    orb: list[float] = field(default_factory=list)
    regions: list[int] = field(default_factory=list)
    keypoints: list[int] = field(default_factory=list)


def run_frames(images: list[np.ndarray], repeats: int) -> Times:
    out = Times()
    orb = cv2.ORB_create(nfeatures=500)
    r0 = landmarks.detect_regions(images[0], "kadir-brady")  # warm-up: caches, allocator
    landmarks.describe_regions(images[0], r0, "gabor")
    orb.detectAndCompute(images[0], None)
    gc.collect()
    for img in images:
        bd = bs = bt = bo = float("inf")
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            regions = landmarks.detect_regions(img, "kadir-brady")
            t1 = time.perf_counter()
            landmarks.describe_regions(img, regions, "gabor")
            t2 = time.perf_counter()
            kps, _ = orb.detectAndCompute(img, None)
            t3 = time.perf_counter()
            bd, bs, bt, bo = min(bd, t1 - t0), min(bs, t2 - t1), min(bt, t2 - t0), min(bo, t3 - t2)
        out.detect.append(bd * 1e3)
        out.describe.append(bs * 1e3)
        out.total.append(bt * 1e3)
        out.orb.append(bo * 1e3)
        out.regions.append(len(regions))
        out.keypoints.append(len(kps))
    return out


def med(v) -> float:
    return float(np.median(v)) if len(v) else float("nan")


def p90(v) -> float:
    return float(np.percentile(v, 90)) if len(v) else float("nan")


def speed(args: argparse.Namespace) -> None:
    datasets = load_datasets(args.frames)
    if not datasets:
        print("no dataset found: nothing to time")
        return
    saved = limit_threads(1)
    try:
        print(f"\n## Speed, single thread: {thread_counts()}\n")
        rows, results = [], {}
        for ds in datasets:
            t = run_frames(ds.images, args.repeats)
            results[ds.name] = t
            om = med(t.orb)
            for stage, v in (("detect", t.detect), ("describe", t.describe), ("detect + describe", t.total)):
                rows.append([ds.name, stage, len(v), med(v), p90(v), om, p90(t.orb), med(v) / om])
            rows.append(
                [ds.name, "regions / ORB keypoints", len(t.regions), med(t.regions), "", med(t.keypoints)]
            )
        head = ["dataset", "stage", "frames", "ours med", "ours p90", "ORB med", "ORB p90", "ratio med"]
        print(f"Per frame, ms (best of {args.repeats}; median / p90 over frames); ORB(500) detectAndCompute:")
        print(table(head, [r + [""] * (len(head) - len(r)) for r in rows]))
    finally:
        restore_threads(saved)
    key = next((k for k in results if k.startswith("EuRoC 640x480")), None)
    if key:
        t = results[key]
        m = med(t.total)
        verdict = "MET" if m <= TARGET_MS else f"NOT MET ({m / TARGET_MS:.2f}x the target)"
        print(
            f"\nTarget <= {TARGET_MS:.0f} ms at 640x480, one core: {key}: median {m:.1f} ms (detect "
            f"{med(t.detect):.1f} + describe {med(t.describe):.1f}); ORB {med(t.orb):.1f} ms -> {verdict}"
        )


# --------------------------------------------------------------------------- accuracy


@dataclass
class SeparationFigures:
    """Distances of true correspondences (detected pairs and carried regions) and non-matches."""

    detected: list[float] = field(default_factory=list)
    carried: list[float] = field(default_factory=list)
    non_matches: list[float] = field(default_factory=list)


def load_churchill(root: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Images 1..6 resized to 480x640 (grey) and ``H_1_k`` (k = 2..6) rescaled to that size."""
    imgs = [
        cv2.resize(
            cv2.imread(str(root / f"{k}.png"), cv2.IMREAD_GRAYSCALE), (480, 640), interpolation=cv2.INTER_AREA
        )
        for k in range(1, 7)
    ]
    S = np.diag([480 / 768, 640 / 1024, 1.0])
    return imgs, [S @ np.loadtxt(root / f"H_1_{k}") @ np.linalg.inv(S) for k in range(2, 7)]


def inside(region, shape) -> bool:
    h, w = shape
    x, y = region.center
    return x - region.scale >= 0 and y - region.scale >= 0 and x + region.scale < w and y + region.scale < h


def churchill_figures(root: Path, tolerances=TOLERANCES) -> dict:
    """Repeatability of image 1's regions in images 2..6 and the Gabor distance separation."""
    imgs, Hs = load_churchill(root)
    R = [landmarks.detect_regions(im, "kadir-brady") for im in imgs]
    D = [landmarks.describe_regions(im, r, "gabor") for im, r in zip(imgs, R, strict=True)]
    alphas = gabor.fit_alphas(np.vstack(D))
    rep = {
        (k, tol): rm.repeatability(R[0], R[k - 1], Hs[k - 2], imgs[k - 1].shape, tol)
        for k in range(2, 7)
        for tol in tolerances
    }
    scales = [float(np.median(rm.local_scale(H, np.array([r.center for r in R[0]])))) for H in Hs]
    sep = SeparationFigures()
    for k in range(2, 7):
        true, false = rm.homography_pairs(R[0], R[k - 1], Hs[k - 2], imgs[k - 1].shape, 6.0)
        d = gabor.gabor_distance(D[0], D[k - 1], alphas)
        sep.detected += [float(d[i, j]) for i, j in true]
        sep.non_matches += [float(d[i, j]) for i, j in false]
        carried = rm.mapped_regions(R[0], Hs[k - 2])
        keep = [i for i, r in enumerate(carried) if inside(r, imgs[k - 1].shape)]
        there = landmarks.describe_regions(imgs[k - 1], [carried[i] for i in keep], "gabor")
        sep.carried += list(np.diag(gabor.gabor_distance(D[0][keep], there, alphas)))
    return {"regions": [len(r) for r in R], "repeatability": rep, "scales": scales, "separation": sep}


def print_churchill(fig: dict) -> None:
    print(f"\n## HPatches v_churchill at 480x640 (regions per image: {fig['regions']})\n")
    rows = []
    for k in range(2, 7):
        row = [f"(1, {k})", fig["scales"][k - 2]]
        for tol in TOLERANCES:
            r = fig["repeatability"][(k, tol)]
            row.append(f"{r.repeated} / {r.visible} = {r.share:.2f}")
        rows.append(row)
    print("Repeatability (mapped centre within N px, scale ratio < 1.3):")
    print(table(["pair", "median scale of H", *[f"N = {t:.0f} px" for t in TOLERANCES]], rows))
    separation_table("churchill, pairs (1, k), k = 2..6", fig["separation"], "carried by H")


def separation_table(title: str, sep: SeparationFigures, carried_name: str) -> None:
    rows = []
    for name, p in (
        ("detected regions (N = 6 px, ratio < 1.3)", sep.detected),
        (f"region {carried_name}, described there", sep.carried),
    ):
        s = rm.separation(p, sep.non_matches)
        rows.append(
            [
                name,
                s.matches,
                s.match_mean,
                s.match_max,
                s.non_matches,
                s.non_match_mean,
                s.non_match_min,
                f"{s.auc:.3f}",
            ]
        )
    print(f"\nGabor distance, {title} (alphas: std over the data set's regions):")
    print(table(["true correspondences", "n", "mean", "max", "non-matches", "mean", "min", "ROC AUC"], rows))


def euroc_camera(root: Path):
    """Intrinsics K, radial-tangential distortion and T_BS of cam0."""
    txt = (root / "mav0" / "cam0" / "sensor.yaml").read_text()

    def nums(key):
        block = re.search(key + r":[^\[]*\[([^\]]*)\]", txt, re.S).group(1)
        return [float(v) for v in block.replace("\n", " ").split(",")]

    fu, fv, cu, cv = nums("intrinsics")
    K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    return K, np.array(nums("distortion_coefficients")), np.array(nums("data")).reshape(4, 4)


def euroc_figures(root: Path, step: int = EUROC_STEP) -> dict:
    """Separation of regions followed between frames (i, i + step) and consistent with the
    ground-truth motion, against non-overlapping pairs."""
    files = sorted((root / "mav0" / "cam0" / "data").glob("*.png"))
    K, dist, T_BS = euroc_camera(root)
    gt = np.loadtxt(root / "groundtruth.txt")

    def pose(i):
        j = int(np.argmin(np.abs(gt[:, 0] - int(files[i].stem) * 1e-9)))
        return Rotation.from_quat(gt[j, 4:8]).as_matrix() @ T_BS[:3, :3], gt[j, 1:4]

    def und(p):
        return cv2.undistortPoints(np.asarray(p, np.float64).reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)

    imgs = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    pairs = [(i, i + step) for i in range(0, len(imgs) - step, step)]
    frames = sorted({i for p in pairs for i in p})
    R = {i: landmarks.detect_regions(imgs[i], "kadir-brady") for i in frames}
    D = {i: landmarks.describe_regions(imgs[i], R[i], "gabor") for i in frames}
    alphas = gabor.fit_alphas(np.vstack(list(D.values())))
    sep, followed, offered, moved = SeparationFigures(), 0, 0, 0.0
    for i, j in pairs:
        (Ri, ti), (Rj, tj) = pose(i), pose(j)
        moved = max(moved, float(np.linalg.norm(tj - ti)))
        Hrot = K @ Rj.T @ Ri @ np.linalg.inv(K)  # camera j <- camera i, rotation only
        tracked, ok = rm.track_regions(imgs[i], imgs[j], R[i])
        offered += len(ok)
        if not ok.any():
            continue
        ca = np.array([r.center for r in R[i]])
        cb = np.array([r.center for r in tracked])
        ok &= np.linalg.norm(rm.map_points(Hrot, und(ca)) - und(cb), axis=1) <= 2.0
        followed += int(ok.sum())
        d = gabor.gabor_distance(D[i], D[j], alphas)
        cj = np.array([r.center for r in R[j]])
        rj = np.array([r.scale for r in R[j]])
        for a in np.flatnonzero(ok):
            gap = np.linalg.norm(cj - cb[a], axis=1)
            ratio = np.maximum(rj, tracked[a].scale) / np.minimum(rj, tracked[a].scale)
            m = np.flatnonzero((gap <= 6.0) & (ratio < 1.3))
            if len(m):
                sep.detected.append(float(d[a, m[np.argmin(gap[m])]]))
            sep.non_matches += [float(v) for v in d[a, gap > tracked[a].scale + rj]]
        there = landmarks.describe_regions(imgs[j], [tracked[a] for a in np.flatnonzero(ok)], "gabor")
        sep.carried += list(np.diag(gabor.gabor_distance(D[i][ok], there, alphas)))
    return {"pairs": len(pairs), "followed": followed, "offered": offered, "moved": moved, "separation": sep}


def print_euroc(fig: dict) -> None:
    print(
        f"\n## EuRoC V1_01 start, {fig['pairs']} pairs (i, i+{EUROC_STEP}); largest ground-truth "
        f"translation in a pair {fig['moved'] * 1e3:.1f} mm"
    )
    print(
        f"regions followed and consistent with the ground truth: {fig['followed']} of {fig['offered']}; "
        f"of those, re-detected: {len(fig['separation'].detected)}"
    )
    separation_table(f"EuRoC frames (i, i+{EUROC_STEP})", fig["separation"], "followed by Lucas-Kanade")


def euroc_verification(root: Path) -> list[int]:
    """Seed 001's verification on seed 000's regions, with seed 001's EuRoC protocol (every 4th
    of the first 40 frames at 376x240): per neighbouring pair, the regions of frame i whose
    patch verifies (``landmarks.verify_match``) against one of their 2 nearest regions of frame
    i+1 by Gabor distance (<= the twin distance, 20)."""
    files = sorted((root / "mav0" / "cam0" / "data").glob("*.png"))[:40:4]
    imgs = [
        cv2.resize(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (376, 240), interpolation=cv2.INTER_AREA)
        for f in files
    ]
    feats = []
    for im in imgs:
        regions = landmarks.detect_regions(im, "kadir-brady")
        feats.append(
            (landmarks.extract_patches(im, regions), landmarks.describe_regions(im, regions, "gabor"))
        )
    alphas = gabor.fit_alphas(np.vstack([d for _, d in feats]))
    counts = []
    for i in range(len(imgs) - 1):
        (pa, da), (pb, db) = feats[i], feats[i + 1]
        d = gabor.gabor_distance(da, db, alphas)
        n = 0
        for a in range(len(pa)):
            for b in np.argsort(d[a])[:2]:
                if (
                    d[a, b] <= 20.0
                    and landmarks.verify_match(pa[a].pixels, imgs[i + 1], pb[b].image_T_patch).verified
                ):
                    n += 1
                    break
        counts.append(n)
    return counts


def lens_circle(grey: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Centre and radius of the fisheye image circle: the smallest circle holding the pixels that
    are bright (> 90) on average over all frames (outside it: lens barrel and black border)."""
    mean = np.mean(grey, axis=0)
    ys, xs = np.nonzero(mean > 90)
    (cx, cy), radius = cv2.minEnclosingCircle(np.stack([xs, ys], axis=1).astype(np.float32))
    return np.array([cx, cy]), float(radius)


def corridor_labels(colour: np.ndarray, regions, lens: tuple[np.ndarray, float]) -> list[str]:
    """What a region lies on: "rim" (>= 10 % of its disc outside the fisheye image circle), else
    "door" (>= 30 % of its disc the green door paint, HSV hue 75-100, saturation >= 80), else
    "other"."""
    hsv = cv2.cvtColor(colour, cv2.COLOR_BGR2HSV)
    door = (hsv[..., 0] >= 75) & (hsv[..., 0] <= 100) & (hsv[..., 1] >= 80) & (hsv[..., 2] >= 50)
    yy, xx = np.mgrid[: colour.shape[0], : colour.shape[1]]
    outside = np.hypot(xx - lens[0][0], yy - lens[0][1]) > lens[1]
    out = []
    for r in regions:
        m = (xx - r.center[0]) ** 2 + (yy - r.center[1]) ** 2 <= r.scale**2
        out.append("rim" if outside[m].mean() >= 0.1 else "door" if door[m].mean() >= 0.3 else "other")
    return out


def corridor_figures(root: Path, params: distinctiveness.DistinctivenessParams | None = None) -> dict:
    """The distinctiveness filter on every corridor frame (upsampled to 320x240), by region label."""
    params = params or distinctiveness.DistinctivenessParams()
    files = sorted((root / "ref").glob("*.jpg")) + sorted((root / "query").glob("*.jpg"))
    colour = [cv2.resize(cv2.imread(str(f)), (320, 240), interpolation=cv2.INTER_LINEAR) for f in files]
    grey = [cv2.cvtColor(c, cv2.COLOR_BGR2GRAY) for c in colour]
    R = [landmarks.detect_regions(g, "kadir-brady") for g in grey]
    D = [landmarks.describe_regions(g, r, "gabor") for g, r in zip(grey, R, strict=True)]
    half = len(files) // 2
    alphas = gabor.fit_alphas(np.vstack(D[:half]))  # the reference traversal
    lens = lens_circle(grey)
    labels = [corridor_labels(c, r, lens) for c, r in zip(colour, R, strict=True)]
    twins = [distinctiveness.twin_mask(d, alphas, params) for d in D]
    counts: dict[str, list[int]] = {}
    nearest: dict[str, list[float]] = {}
    pairs: dict[str, list[float]] = {"door-door": [], "kept-kept": []}
    for d, lab, tw in zip(D, labels, twins, strict=True):
        nn = distinctiveness.nearest_other_distance(d, alphas)
        dd = gabor.gabor_distance(d, d, alphas)
        for a, name in enumerate(lab):
            counts.setdefault(name, [0, 0])
            counts[name][0] += 1
            counts[name][1] += int(tw[a])
            nearest.setdefault(name, []).append(float(nn[a]))
            for b in range(a + 1, len(lab)):
                if name == "door" and lab[b] == "door":
                    pairs["door-door"].append(float(dd[a, b]))
                if not tw[a] and not tw[b]:
                    pairs["kept-kept"].append(float(dd[a, b]))
    # Look-alikes across places: the nearest region in a reference frame of another place (more
    # than 10 frames away), for the regions of the reference traversal.
    far: dict[str, list[float]] = {}
    for a in range(half):
        others = np.vstack([D[b] for b in range(half) if abs(a - b) > 10])
        for name, v in zip(labels[a], gabor.gabor_distance(D[a], others, alphas).min(axis=1), strict=True):
            far.setdefault(name, []).append(float(v))
    return {
        "frames": len(files),
        "params": params,
        "counts": counts,
        "nearest": nearest,
        "pairs": pairs,
        "far": far,
        "colour": colour,
        "regions": R,
        "labels": labels,
        "twins": twins,
    }


def print_corridor(fig: dict) -> None:
    tau = fig["params"].twin_distance
    print(f"\n## Corridor: distinctiveness filter (twin distance {tau}) on {fig['frames']} frames\n")
    rows = [[lab, n, t, t / n, med(fig["nearest"][lab])] for lab, (n, t) in sorted(fig["counts"].items())]
    n_all = sum(v[0] for v in fig["counts"].values())
    t_all = sum(v[1] for v in fig["counts"].values())
    rows.append(["all", n_all, t_all, t_all / n_all, med([v for vs in fig["nearest"].values() for v in vs])])
    print(
        table(["regions on", "regions", "removed", "share removed", "median distance to nearest other"], rows)
    )
    p = fig["pairs"]
    print(
        f"mean distance between two door regions of one frame {np.mean(p['door-door']):.1f} "
        f"({len(p['door-door'])} pairs); between two kept regions {np.mean(p['kept-kept']):.1f}"
    )
    rows = [
        [lab, len(v), med(v), float(np.mean(np.asarray(v) < tau))] for lab, v in sorted(fig["far"].items())
    ]
    print("\nNearest region at another place (reference frames more than 10 apart):")
    print(table(["regions on", "regions", "median distance", f"share closer than {tau}"], rows))


def corridor_figure(fig: dict, path: Path) -> None:
    """Six reference frames with their regions: removed (red, thick) and kept (green), labelled."""
    tiles = []
    for fi in (0, 9, 18, 27, 36, 45):
        img = fig["colour"][fi].copy()
        for reg, tw, lab in zip(fig["regions"][fi], fig["twins"][fi], fig["labels"][fi], strict=True):
            centre = (round(reg.center[0]), round(reg.center[1]))
            colour = (0, 0, 255) if tw else (0, 220, 0)
            cv2.circle(img, centre, round(reg.scale), colour, 2 if tw else 1, cv2.LINE_AA)
            cv2.putText(
                img, lab[0], (centre[0] - 3, centre[1] + 3), cv2.FONT_HERSHEY_PLAIN, 0.8, (255, 255, 255), 1
            )
        cv2.putText(img, f"ref {fi}", (6, 14), cv2.FONT_HERSHEY_PLAIN, 1.0, (255, 255, 255), 1)
        tiles.append(img)
    grid = np.vstack([np.hstack(tiles[:3]), np.hstack(tiles[3:])])
    legend = np.full((22, grid.shape[1], 3), 255, np.uint8)
    text = "red: removed (near twin in the same frame)   green: kept   d: door, r: fisheye rim, o: other"
    cv2.putText(legend, text, (6, 15), cv2.FONT_HERSHEY_PLAIN, 1.0, (0, 0, 0), 1)
    cv2.imwrite(str(path), np.vstack([grid, legend]))
    print(f"figure: {path}")


def corridor_localisation(root: Path, twin_distances=(0.0, 20.0)) -> list[dict]:
    """Seed 000's localisation (sec. 4.4) on the corridor: landmarks learned from the reference
    traversal (distinctive regions re-found in 3 consecutive frames), each query frame's
    distinctive regions classified by minimum distance, and the best match's frames compared
    with the ground truth.  ``twin_distance = 0`` switches the distinctiveness filter off."""

    def load(folder):
        files = sorted((root / folder).glob("*.jpg"))
        imgs = [cv2.resize(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (320, 240)) for f in files]
        return [
            landmarks.describe_regions(g, landmarks.detect_regions(g, "kadir-brady"), "gabor") for g in imgs
        ]

    ref, query = load("ref"), load("query")
    with open(root / "ground_truth.csv") as f:
        truth = {int(r["query"]): {int(v) for v in r["matching_refs"].split()} for r in csv.DictReader(f)}
    alphas = gabor.fit_alphas(np.vstack(ref))
    out = []
    for tau in twin_distances:
        params = distinctiveness.DistinctivenessParams(tau)
        kept = [d[distinctiveness.distinctive_indices(d, alphas, params)] for d in ref]
        tracks = reliability.reliable_tracks(kept, alphas)
        rows = np.vstack([kept[t.start + o][r] for t in tracks for o, r in enumerate(t.regions)])
        owner = np.array([i for i, t in enumerate(tracks) for _ in t.regions])
        correct = chance = 0.0
        for q, d in enumerate(query):
            hits = np.array([bool(truth[q] & set(t.views)) for t in tracks])
            chance += hits.mean()
            best = classify.best_match(
                d[distinctiveness.distinctive_indices(d, alphas, params)], rows, owner, alphas
            )
            correct += best is not None and hits[best.landmark]
        out.append(
            {
                "twin_distance": tau,
                "landmarks": len(tracks),
                "queries": len(query),
                "correct": int(correct),
                "chance": chance / len(query),
            }
        )
    return out


def print_localisation(rows: list[dict]) -> None:
    print("\nLocalisation of the 56 query frames by the best minimum-distance match (seed 000, sec. 4.4):")
    print(
        table(
            [
                "twin distance",
                "landmarks (3 views)",
                "queries",
                "best match at a true place",
                "share",
                "chance",
            ],
            [
                [
                    r["twin_distance"],
                    r["landmarks"],
                    r["queries"],
                    r["correct"],
                    r["correct"] / r["queries"],
                    r["chance"],
                ]
                for r in rows
            ],
        )
    )


def accuracy(figure: Path | None) -> None:
    for name, run, show in (
        ("hpatches-v-churchill", churchill_figures, print_churchill),
        ("euroc-v1-01-start", euroc_figures, print_euroc),
        ("corridor-dev", corridor_figures, print_corridor),
    ):
        root = DATA / name
        if not root.is_dir():
            print(f"\nskipping {name}: {root} absent")
            continue
        fig = run(root)
        show(fig)
        if name == "euroc-v1-01-start":
            counts = euroc_verification(root)
            print(
                f"\nseed 001's verify_match on kadir-brady regions (Gabor tentatives <= 20, best 2), "
                f"every 4th of the first 40 frames at 376x240: verified regions per pair {counts} (mean "
                f"{np.mean(counts):.1f} of 20)"
            )
        if name == "corridor-dev":
            print_localisation(corridor_localisation(root, (0.0, 10.0, 15.0, 20.0, 25.0, 30.0)))
            if figure is not None:
                corridor_figure(fig, figure)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="calls per frame (best is kept), default 3")
    ap.add_argument("--frames", type=int, default=30, help="frames per speed dataset (first N), default 30")
    ap.add_argument(
        "--accuracy", action="store_true", help="also measure repeatability, separation, corridor"
    )
    ap.add_argument("--figure", type=Path, default=None, help=f"write the corridor figure (e.g. {FIGURE})")
    args = ap.parse_args()
    t0 = time.perf_counter()
    print("# seed 000 landmarks (kadir-brady + gabor) vs OpenCV ORB, real frames\n")
    print(environment())
    print(f"OpenCV {cv2.__version__}; frames {args.frames}, repeats {args.repeats}")
    speed(args)
    if args.accuracy:
        accuracy(args.figure)
    print(f"\nwall time of the benchmark: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
