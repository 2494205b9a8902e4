"""The trifocal tensor and the trifocal landmark check, measured: speed, accuracy, candidates removed.

Three parts (all by default; pick with the flags):

``--timings``   estimation and transfer on synthetic triplets (3 cameras, 300 points, 0.5 px noise,
                30 % outliers in view 3), beside an OpenCV baseline measured in the same run, each
                the median of ``--repeats`` calls, interleaved:

                - ours: ``geometry.trifocal.estimate_trifocal`` (RANSAC + Alg. 16.1/16.2) and
                  ``transfer_point`` (line perpendicular to the epipolar line, corrected and not)
                - baseline: ``cv2.findFundamentalMat(x1, x3, FM_RANSAC)`` and
                  ``cv2.findFundamentalMat(x2, x3, FM_RANSAC)``, then epipolar transfer
                  ``x3 = (F31 x1) x (F32 x2)`` (H&Z Sec. 15.3, which fails for points on the
                  trifocal plane: the two epipolar lines coincide)

                with the median transfer error on the inliers (against the noise-free points).

``--candidates`` the landmark check on real frames: salient regions
                ``landmarks.detect_regions(img, "mst-laf")`` of a frame, followed through the next
                two frames as the front end follows candidates (descriptor match verified by
                ``landmarks.verify_match``, else Lucas-Kanade of the last view's points and
                verification), then ``landmarks.trifocal_check.check_candidate``:
                EuRoC V1_01 (undistorted with sensor.yaml, half resolution) with the ground-truth
                poses (mode "poses") and with the candidates' own tracks (mode "tracks"); the
                corridor (fisheye, no calibration, no poses; ref frames upsampled to 320x240)
                in mode "tracks".  Prints the counts and writes ``docs/results/trifocal_<dataset>.png``
                (every removed candidate in its three views, some kept ones beside them).

``--hallway``   the check inside the seed-001 front end on the rendered hallway (``run_hallway``),
                writes ``docs/results/trifocal_hallway.png``.

    python benchmarks/studies/bench_trifocal.py [--timings] [--candidates] [--hallway] [--repeats 5]
                                                [--no-figures]
"""

from __future__ import annotations

import os

# One BLAS thread: the tensor code does thousands of tiny SVDs, and OpenBLAS threads spinning on a
# shared second core made RANSAC 10x slower (700 ms instead of 55 ms) in the first runs.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from _common import REPO_ROOT, SHARED_DATA, environment, measure, median, table  # noqa: E402

from geometry.trifocal import estimate_trifocal, tensor_from_cameras, transfer_point  # noqa: E402
from landmarks import detect_regions, extract_patches, verify_match  # noqa: E402
from landmarks.patch_descriptor import describe_patch, patch_contrast  # noqa: E402
from landmarks.trifocal_check import (  # noqa: E402
    TrifocalCheckParams,
    TrifocalCheckResult,
    check_candidate,
    track_points,
)
from landmarks.verify import patch_corners  # noqa: E402

DATA = SHARED_DATA
EUROC = DATA / "euroc-v1-01-start"
CORRIDOR = DATA / "corridor-dev"
DOCS = REPO_ROOT / "docs" / "results"  # the figures of docs/results/trifocal.md

# The front end's defaults (slam.config.FrontendConfig), repeated so the script needs no slam import.
TRACK_SIMILARITY = 0.7
TWIN_SIMILARITY = 0.9
MIN_CONTRAST = 10.0
MIN_POINTS = 6


# ---------------------------------------------------------------------------------- data


def load_euroc(scale: float = 0.5) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Undistorted (sensor.yaml radial-tangential, OpenCV) frames, camera poses, intrinsics.

    Camera pose = ground-truth body pose (TUM, nearest time stamp) composed with ``T_BS``.
    """
    from scipy.spatial.transform import Rotation

    cam = EUROC / "mav0" / "cam0"
    fs = cv2.FileStorage(str(cam / "sensor.yaml"), cv2.FILE_STORAGE_READ)

    def seq(node: cv2.FileNode) -> list[float]:
        return [node.at(i).real() for i in range(node.size())]

    T_BS = np.array(seq(fs.getNode("T_BS").getNode("data"))).reshape(4, 4)
    fu, fv, cu, cv = seq(fs.getNode("intrinsics"))
    K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    dist = np.array(seq(fs.getNode("distortion_coefficients")))
    rows = [line.split(",") for line in (cam / "data.csv").read_text().splitlines() if line[:1] != "#"]
    gt = np.loadtxt(EUROC / "groundtruth.txt")
    w, h = 752, 480
    m1, m2 = cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_32FC1)
    S = np.diag([scale, scale, 1.0])
    Ks = S @ K
    Ks[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5  # pixel centres at integer coordinates
    images, poses = [], []
    for r in rows:
        img = cv2.remap(
            cv2.imread(str(cam / "data" / r[1].strip()), cv2.IMREAD_GRAYSCALE), m1, m2, cv2.INTER_LINEAR
        )
        images.append(cv2.resize(img, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA))
        j = int(np.argmin(np.abs(gt[:, 0] - int(r[0]) * 1e-9)))
        body = np.eye(4)
        body[:3, :3] = Rotation.from_quat(gt[j, 4:8]).as_matrix()
        body[:3, 3] = gt[j, 1:4]
        poses.append(body @ T_BS)
    return images, poses, Ks


def load_corridor() -> list[np.ndarray]:
    files = sorted((CORRIDOR / "ref").glob("*.jpg"))
    return [cv2.resize(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (320, 240)) for f in files]


# ---------------------------------------------------------------------------------- candidates


@dataclass
class Candidate:
    centre: np.ndarray  # region centre in view 1
    scale: float
    views: list[np.ndarray]  # three (m, 2) arrays, NaN where lost


def _describe(image: np.ndarray):
    regions = detect_regions(image, "mst-laf")
    patches = extract_patches(image, regions)
    keep = [i for i, p in enumerate(patches) if patch_contrast(p.pixels) >= MIN_CONTRAST]
    regions, patches = [regions[i] for i in keep], [patches[i] for i in keep]
    if not patches:
        return [], [], np.zeros((0, 225))
    d = np.stack([describe_patch(p.pixels) for p in patches])
    sim = d @ d.T
    np.fill_diagonal(sim, -1.0)
    twin = sim.max(axis=1) >= TWIN_SIMILARITY if len(d) > 1 else np.zeros(len(d), bool)
    return (
        [r for r, t in zip(regions, twin, strict=True) if not t],
        [p for p, t in zip(patches, twin, strict=True) if not t],
        d[~twin],
    )


def track_candidates(images: list[np.ndarray]) -> list[Candidate]:
    """Regions of ``images[0]`` followed through ``images[1:]`` as slam/frontend/tracker.py follows them."""
    feats = [_describe(im) for im in images]
    regions, patches, desc = feats[0]
    out = []
    taken: list[set[int]] = [set() for _ in images]
    for r, p, d in zip(regions, patches, desc, strict=True):
        corners = patch_corners(p.pixels)
        if len(corners) < MIN_POINTS:
            continue
        views, cur = [p.to_image(corners)], d
        for f in range(1, len(images)):
            _, pf, df = feats[f]
            res, jj = None, None
            if len(df):
                sim = df @ cur
                for j in np.argsort(-sim)[:2]:
                    if sim[j] < TRACK_SIMILARITY or int(j) in taken[f]:
                        continue
                    m = verify_match(p.pixels, images[f], pf[j].image_T_patch, corners=corners)
                    if m.verified:
                        res, jj = m, int(j)
                        break
            if res is None:  # Lucas-Kanade of the last view's points predicts the homography
                last = views[-1]
                ok = np.isfinite(last[:, 0])
                moved, st, _ = cv2.calcOpticalFlowPyrLK(
                    images[f - 1],
                    images[f],
                    last[ok].astype(np.float32).reshape(-1, 1, 2),
                    None,
                    winSize=(15, 15),
                    maxLevel=3,
                )
                good = st.ravel() == 1
                if good.sum() >= MIN_POINTS:
                    H, _ = cv2.findHomography(corners[ok][good], moved.reshape(-1, 2)[good], cv2.RANSAC, 2.0)
                    if H is not None:
                        m = verify_match(p.pixels, images[f], H, corners=corners)
                        res = m if m.verified else None
            if res is None:
                break
            if jj is not None:
                taken[f].add(jj)
                cur = df[jj]
            pts = np.full_like(corners, np.nan)
            pts[res.point_indices] = res.points_image
            views.append(pts)
        if len(views) == len(images):
            out.append(Candidate(r.center, r.scale, views))
    return out


def _mask(image: np.ndarray) -> np.ndarray:
    """Non-black pixels, eroded: keeps corners off the fisheye ring and undistortion borders."""
    return cv2.erode((image > 20).astype(np.uint8), np.ones((15, 15), np.uint8))


def check_all(
    cands: list[Candidate], params: TrifocalCheckParams, images: list[np.ndarray] | None = None, **kw
) -> list[TrifocalCheckResult]:
    """Check every candidate of one keyframe triple; mode "tracks" pools the frames' Lucas-Kanade
    tracks (:func:`landmarks.trifocal_check.track_points`) with all candidates' points."""
    if params.mode == "tracks" and "tracks" not in kw and cands:
        own = [np.concatenate([c.views[v] for c in cands]) for v in range(3)]
        klt = track_points(images, mask=_mask(images[0])) if images is not None else [np.zeros((0, 2))] * 3
        kw["tracks"] = [np.concatenate([a, b]) for a, b in zip(klt, own, strict=True)]
    results, T = [], None
    for c in cands:
        r = check_candidate(c.views, params, tensor=T, **kw)
        T = r.tensor if T is None else T  # one tensor per keyframe triple
        results.append(r)
    return results


# ---------------------------------------------------------------------------------- figure


def figure(
    path: Path, title: str, items: list[tuple[list[np.ndarray], Candidate, TrifocalCheckResult]]
) -> None:
    """Removed candidates (up to 12) and as many kept ones (at least 4), each as crops of its three
    views around the track's points there; view 3 also shows where the tensor puts each point
    (cyan x, joined to where the track found it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    removed = [it for it in items if not it[2].accepted][:12]
    kept = [it for it in items if it[2].accepted]
    rng = np.random.default_rng(0)
    kept = [
        kept[i] for i in sorted(rng.choice(len(kept), min(len(kept), max(4, len(removed))), replace=False))
    ]
    rows = [("removed", it) for it in removed] + [("kept", it) for it in kept]
    if not rows:
        return
    cols = 2  # two candidates per figure row, three crops each
    nrow = -(-len(rows) // cols)
    fig, axes = plt.subplots(nrow, 3 * cols, figsize=(3 * cols * 1.5, nrow * 1.7), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for n, (label, (imgs, cand, res)) in enumerate(rows):
        r0, c0 = divmod(n, cols)
        half = int(max(16, 2.0 * cand.scale))
        seen = np.isfinite(np.stack(cand.views)).all(axis=(0, 2))
        colour = "red" if label == "removed" else "lime"
        for v in range(3):
            ax = axes[r0, 3 * c0 + v]
            # Each view's crop is centred on the track's points there: the reader compares textures.
            centre = cand.views[v][seen].mean(axis=0) if seen.any() else cand.centre
            x0, y0 = round(centre[0]) - half, round(centre[1]) - half
            padded = cv2.copyMakeBorder(imgs[v], half, half, half, half, cv2.BORDER_CONSTANT, value=0)
            crop = padded[y0 + half : y0 + 3 * half, x0 + half : x0 + 3 * half]
            ax.imshow(
                crop,
                cmap="gray",
                vmin=0,
                vmax=255,
                extent=(x0 - 0.5, x0 + 2 * half - 0.5, y0 + 2 * half - 0.5, y0 - 0.5),
            )
            pts = cand.views[v][seen]
            ax.plot(pts[:, 0], pts[:, 1], "+", color=colour, ms=4, mew=0.8)
            if v == 2 and res.tensor is not None and seen.sum():
                pred = transfer_point(res.tensor, cand.views[0][seen], cand.views[1][seen])
                ax.plot(pred[:, 0], pred[:, 1], "x", color="cyan", ms=3, mew=0.7)
                for p, q in zip(pred, pts, strict=True):
                    ax.plot([p[0], q[0]], [p[1], q[1]], "-", color="cyan", lw=0.5)
            ax.set_xlim(x0 - 0.5, x0 + 2 * half - 0.5)
            ax.set_ylim(y0 + 2 * half - 0.5, y0 - 0.5)
            head = f"{label}: {res.median_error:.1f} px\n" if v == 0 else "\n"
            ax.set_title(f"{head}view {v + 1}", fontsize=6, pad=1, color=colour if v == 0 else "black")
    fig.suptitle(title, fontsize=8)
    fig.tight_layout(pad=0.3, rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------- runs


def run_candidates(figures: bool) -> None:
    rows = []
    if EUROC.is_dir():
        images, poses, K = load_euroc()
        triples = list(range(0, len(images) - 2, 3))
        counts = {"poses": [0, 0], "tracks": [0, 0]}
        items, meds = [], {"poses": [], "tracks": []}
        t0 = time.perf_counter()
        for i in triples:
            imgs = images[i : i + 3]
            cands = track_candidates(imgs)
            for mode in ("poses", "tracks"):
                res = check_all(cands, TrifocalCheckParams(mode=mode), imgs, K=K, poses=poses[i : i + 3])
                counts[mode][0] += len(cands)
                counts[mode][1] += sum(not r.accepted for r in res)
                meds[mode] += [r.median_error for r in res]
                if mode == "poses":
                    items += [(imgs, c, r) for c, r in zip(cands, res, strict=True)]
        secs = time.perf_counter() - t0
        for mode in ("poses", "tracks"):
            m = np.array(meds[mode])
            rows.append(
                [
                    "euroc-v1-01-start",
                    mode,
                    len(triples),
                    counts[mode][0],
                    counts[mode][1],
                    float(np.nanmedian(m)) if len(m) else float("nan"),
                    float(np.nanpercentile(m, 95)) if len(m) else float("nan"),
                ]
            )
        print(f"EuRoC: {len(triples)} triples in {secs:.0f} s")
        if figures:
            figure(
                DOCS / "trifocal_euroc.png",
                "EuRoC V1_01 start, mode poses (ground truth): removed (red) "
                "and kept (green) candidates; view 3: cyan x = transferred",
                items,
            )
    else:
        print(f"EuRoC skipped: {EUROC} not found")
    if CORRIDOR.is_dir():
        images = load_corridor()
        triples = list(range(0, len(images) - 2))
        removed = total = 0
        items, meds = [], []
        for i in triples:
            imgs = images[i : i + 3]
            cands = track_candidates(imgs)
            res = check_all(cands, TrifocalCheckParams(mode="tracks"), imgs)
            total += len(cands)
            removed += sum(not r.accepted for r in res)
            meds += [r.median_error for r in res]
            items += [(imgs, c, r) for c, r in zip(cands, res, strict=True)]
        m = np.array(meds)
        rows.append(
            [
                "corridor-dev ref",
                "tracks",
                len(triples),
                total,
                removed,
                float(np.nanmedian(m)) if len(m) else float("nan"),
                float(np.nanpercentile(m, 95)) if len(m) else float("nan"),
            ]
        )
        reasons: dict[str, int] = {}
        for _, _, r in items:
            if not r.accepted:
                key = r.reason.split(":")[1].split(" ")[1] if "median" not in r.reason else "median error"
                reasons[key] = reasons.get(key, 0) + 1
        print("corridor rejection reasons:", reasons)
        if figures:
            figure(
                DOCS / "trifocal_corridor.png",
                "corridor-dev ref, mode tracks: removed (red) and kept "
                "(green) candidates; view 3: cyan x = transferred",
                items,
            )
    else:
        print(f"corridor skipped: {CORRIDOR} not found")
    print(table(["data", "mode", "triples", "candidates", "removed", "median err px", "p95 err px"], rows))


def run_hallway(figures: bool) -> None:
    """The check inside the seed-001 front end (``slam.frontend.Frontend``) on the rendered hallway.

    A subclass calls it at the start of ``_learn`` exactly as the front end should (see
    docs/results/trifocal.md), on every consecutive keyframe triple of the candidate, in mode "poses"
    with the odometry poses and with the ground-truth poses, and in mode "tracks" (Lucas-Kanade
    tracks of the three keyframe images pooled with all candidates' points); it then lets the
    front end triangulate as usual, to count the candidates the triangulation gate (reprojection
    <= 2 px, parallax >= 3 deg) would have refused anyway.  The front end runs as the pipeline
    runs it (``slam.pipeline.map_keyframes``: ``observe`` then ``learn`` per keyframe), with loop
    closing off.
    """
    from slam.config import RunConfig
    from slam.frontend import Frontend
    from slam.io import open_sequence
    from slam.pipeline import map_keyframes

    seq = open_sequence("synthetic:hallway?seed=0&laps=2&size=small")
    K = seq.camera.K
    variants = ("poses/odometry", "poses/ground truth", "tracks")
    counts = {v: {"checked": 0, "removed": 0, "removed_learnable": 0, "errors": []} for v in variants}
    items: list = []

    class Checked(Frontend):
        def __init__(self, camera, config):
            super().__init__(camera, config)
            self.images: dict[int, np.ndarray] = {}  # keyframe id -> image, for the checks in _learn

        def observe(self, frame):
            # _learn runs inside learn, after observe: keep the keyframe's image under its id.
            obs = super().observe(frame)
            if obs is not None:
                self.images[obs.keyframe.id] = obs.image
            return obs

        def _learn(self, track):
            views = sorted(track.views)
            verdicts = {}
            for v in variants:
                worst = None
                for s in range(len(views) - 2):
                    ks = views[s : s + 3]
                    pts = [track.views[k] for k in ks]
                    if v == "tracks":
                        own = [
                            np.concatenate(
                                [
                                    t.views.get(k, np.full_like(t.corners, np.nan))
                                    for t in [*self._tracks, track]
                                ]
                            )
                            for k in ks
                        ]
                        klt = track_points([self.images[k] for k in ks])
                        r = check_candidate(
                            pts,
                            TrifocalCheckParams(mode="tracks"),
                            tracks=[np.concatenate([a, b]) for a, b in zip(klt, own, strict=True)],
                        )
                    else:
                        attr = "odometry_pose" if v.endswith("odometry") else "gt_pose"
                        r = check_candidate(pts, K=K, poses=[getattr(self.keyframes[k], attr) for k in ks])
                    if worst is None or not r.accepted or r.median_error > worst[0].median_error:
                        worst = (r, ks, pts)
                    if not r.accepted:
                        break
                verdicts[v] = worst
            n0 = len(self.database)
            super()._learn(track)
            learned = len(self.database) > n0
            for v, (r, ks, pts) in verdicts.items():
                c = counts[v]
                c["checked"] += 1
                c["errors"].append(r.median_error)
                if not r.accepted:
                    c["removed"] += 1
                    c["removed_learnable"] += learned
                if v == "poses/odometry":
                    items.append(
                        (
                            [self.images[k] for k in ks],
                            Candidate(track.region.center, track.region.scale, pts),
                            r,
                        )
                    )

    cfg = RunConfig()
    cfg.loops.enabled = False
    f = Checked(seq.camera, cfg)
    t0 = time.perf_counter()
    map_keyframes(seq, cfg, frontend=f)  # no hypotheses: loop closing is off
    rows = []
    for v in variants:
        c = counts[v]
        e = np.array(c["errors"], float)
        rows.append(
            [
                v,
                c["checked"],
                c["removed"],
                c["removed_learnable"],
                float(np.nanmedian(e)),
                float(np.nanpercentile(e, 95)),
            ]
        )
    print(
        f"hallway (seed 0, small, 2 laps, {len(f.keyframes)} keyframes) in {time.perf_counter() - t0:.0f} s"
    )
    print(
        table(
            [
                "mode",
                "candidates checked",
                "removed",
                "removed but triangulated (would be learned)",
                "median err px",
                "p95 err px",
            ],
            rows,
        )
    )
    if figures:
        figure(
            DOCS / "trifocal_hallway.png",
            "rendered hallway, mode poses (odometry): removed (red) and kept "
            "(green) candidates; view 3: cyan x = transferred",
            items,
        )


def _synthetic(collinear: bool, n: int = 300, noise: float = 0.5, outliers: float = 0.3, seed: int = 0):
    """Three cameras looking at points 4-10 m away; centres on a line (a robot driving straight)
    or spread out (a hand-held camera)."""
    rng = np.random.default_rng(seed)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    Ps = []
    for k in range(3):
        R, _ = cv2.Rodrigues(rng.normal(0, 0.05, 3))
        t = np.array([0.3 * k, 0.0, 0.1 * k]) if collinear else np.array([0.3 * k, 0.25 * (k == 1), 0.1 * k])
        Ps.append(K @ np.c_[R, -R @ t])
    X = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(4, 10, n), np.ones(n)]
    clean = []
    for P in Ps:
        h = X @ P.T
        clean.append(h[:, :2] / h[:, 2:])
    noisy = [c + rng.normal(0, noise, c.shape) for c in clean]
    bad = rng.random(n) < outliers
    noisy[2][bad] = rng.uniform([0, 0], [640, 480], (int(bad.sum()), 2))
    return Ps, clean, noisy, bad


def _epipolar_transfer(F31: np.ndarray, F32: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]
    x3 = np.cross(h1 @ F31.T, h2 @ F32.T)
    return x3[:, :2] / x3[:, 2:]


RANSAC_PX = 2.5  # ~2.5 sigma of the transfer error of 0.5 px noise in these geometries (true tensor: ~1 px)


def run_timings(repeats: int) -> None:
    rows, errs = [], []
    for collinear in (False, True):
        case = "collinear centres" if collinear else "general centres"
        Ps, clean, (x1, x2, x3), bad = _synthetic(collinear)
        good = ~bad

        def ours_est(x1=x1, x2=x2, x3=x3):
            return estimate_trifocal(x1, x2, x3, threshold=RANSAC_PX)

        def cv_est(x1=x1, x2=x2, x3=x3):
            F31, m1 = cv2.findFundamentalMat(x1, x3, cv2.FM_RANSAC, RANSAC_PX, 0.999)
            F32, m2 = cv2.findFundamentalMat(x2, x3, cv2.FM_RANSAC, RANSAC_PX, 0.999)
            return F31, F32, (m1.ravel() > 0) & (m2.ravel() > 0)

        t_ours, t_cv = [], []
        for _ in range(repeats):  # interleaved so that both see the same load
            t_ours += measure(ours_est, 1)
            t_cv += measure(cv_est, 1)
        T, inl = ours_est()
        F31, F32, inl_cv = cv_est()
        T_true = tensor_from_cameras(*Ps)
        c1, c2, c3 = (c[good] for c in clean)
        e_ours = np.linalg.norm(transfer_point(T, c1, c2) - c3, axis=1)
        e_true = np.linalg.norm(transfer_point(T_true, x1[good], x2[good]) - c3, axis=1)
        e_cv = np.linalg.norm(_epipolar_transfer(F31, F32, c1, c2) - c3, axis=1)
        tr_ours = measure(lambda T=T, x1=x1, x2=x2: transfer_point(T, x1, x2), repeats)
        tr_fast = measure(lambda T=T, x1=x1, x2=x2: transfer_point(T, x1, x2, correct=False), repeats)
        tr_cv = measure(lambda F31=F31, F32=F32, x1=x1, x2=x2: _epipolar_transfer(F31, F32, x1, x2), repeats)
        frac = f"{int(bad.sum())} of {len(x1)} outliers"
        rows += [
            [
                case,
                "estimate (RANSAC)",
                1e3 * median(t_ours),
                1e3 * median(t_cv),
                median(t_ours) / median(t_cv),
                f"{int((inl & bad).sum())} / {int((inl & good).sum())}",
                f"{int((inl_cv & bad).sum())} / {int((inl_cv & good).sum())}",
            ],
            [
                case,
                "transfer (corrected)",
                1e3 * median(tr_ours),
                1e3 * median(tr_cv),
                median(tr_ours) / median(tr_cv),
                "",
                "",
            ],
            [
                case,
                "transfer (uncorrected)",
                1e3 * median(tr_fast),
                1e3 * median(tr_cv),
                median(tr_fast) / median(tr_cv),
                "",
                "",
            ],
        ]
        errs.append(
            f"{case} ({frac}): median transfer error of the noise-free inlier points with the estimate: "
            f"ours {np.median(e_ours):.3f} px, two-F epipolar transfer {np.nanmedian(e_cv):.3f} px; "
            f"the true tensor on the noisy points {np.median(e_true):.3f} px"
        )
    print(f"synthetic: 300 triplets, 0.5 px noise, 30 % outliers drawn in view 3, RANSAC at {RANSAC_PX} px")
    print(
        table(
            [
                "cameras",
                "step",
                "ours ms",
                "cv2 baseline ms",
                "ratio",
                "ours: outliers kept / inliers found",
                "baseline: outliers kept / inliers found",
            ],
            rows,
        )
    )
    print("\n".join(errs))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timings", action="store_true")
    ap.add_argument("--candidates", action="store_true")
    ap.add_argument("--hallway", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args(argv)
    both = not (a.timings or a.candidates or a.hallway)
    print(environment())
    if a.timings or both:
        run_timings(a.repeats)
    if a.candidates or both:
        run_candidates(not a.no_figures)
    if a.hallway or both:
        run_hallway(not a.no_figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
