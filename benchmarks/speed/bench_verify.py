"""The patch verification's homography fits: the compiled RANSAC against OpenCV's, on real images.

On the HPatches ``v_churchill`` sequence (image 1 against 2-6, resized to ``--width``), every
region of image 1 is verified (``landmarks.verify.verify_match``) against its three most similar
regions of the other image, as ``tests/test_seed001.py`` does.  Run twice in the same process,
once with each fitter in the refinement's update (``landmarks.verify._fit_update``):

- per fit: ms a call of ``cv2.findHomography(..., cv2.RANSAC, 1.5)`` and of
  ``geometry.homography.ransac_homography`` on the same recorded point sets, the inlier share
  each found, and how often the inlier sets are equal;
- whole: seconds of all verifications, matches verified, the worst patch-corner error of each
  verified match's map against the ground-truth homography (median, 90th percentile), and the
  shuffled pairings (regions far from the true location) accepted.

    python benchmarks/speed/bench_verify.py [--width 640]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py

import cv2
import numpy as np
from _common import SHARED_DATA, environment, median, table

import landmarks.verify as verify
from geometry.homography import ransac_homography
from landmarks import detect_regions, extract_patches
from landmarks.patch_descriptor import describe_patch

CORNERS = np.array([[0, 0], [60, 0], [60, 60], [0, 60]], float).reshape(-1, 1, 2)


def _load(root: Path, k: int, width: int) -> tuple[np.ndarray, float]:
    img = cv2.imread(str(root / f"{k}.png"), cv2.IMREAD_GRAYSCALE)
    s = width / img.shape[1]
    return cv2.resize(img, (width, round(img.shape[0] * s)), interpolation=cv2.INTER_AREA), s


def _opencv_fit(src: np.ndarray, dst: np.ndarray, min_homography_points: int) -> np.ndarray | None:
    """The refinement's update as it was: OpenCV's RANSAC for the homography."""
    spread = verify._min_spread(src) if len(src) > 2 else 0.0
    if len(src) >= min_homography_points and spread >= 8.0:
        H, _ = cv2.findHomography(src, dst, cv2.RANSAC, 1.5)
        return H
    A, _ = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=1.5)
    return None if A is None else np.vstack([A, [0.0, 0.0, 1.0]])


def verify_all(root: Path, width: int, fit, record: list | None = None) -> dict:
    """All verifications of image 1 against 2-6 with ``fit`` as the update; their figures."""
    img1, s = _load(root, 1, width)
    S = np.diag([s, s, 1.0])
    r1 = detect_regions(img1)
    p1 = extract_patches(img1, r1)
    d1 = np.stack([describe_patch(p.pixels) for p in p1])
    rng = np.random.default_rng(0)

    def recording(src, dst, m):
        spread = verify._min_spread(src) if len(src) > 2 else 0.0
        if record is not None and len(src) >= m and spread >= 8.0:
            record.append((src.copy(), dst.copy()))
        return fit(src, dst, m)

    original = verify._fit_update
    verify._fit_update = recording
    errors, accepted, seconds = [], 0, 0.0
    try:
        for k in range(2, 7):
            img2, _ = _load(root, k, width)
            H = S @ np.loadtxt(root / f"H_1_{k}") @ np.linalg.inv(S)
            r2 = detect_regions(img2)
            p2 = extract_patches(img2, r2)
            d2 = np.stack([describe_patch(p.pixels) for p in p2])
            sim = d1 @ d2.T
            centres = np.array([r.center for r in r2])
            mapped = cv2.perspectiveTransform(np.array([r.center for r in r1]).reshape(-1, 1, 2), H).reshape(
                -1, 2
            )
            for i in range(len(r1)):
                for j in np.argsort(-sim[i])[:3]:
                    if sim[i, j] < 0.5:
                        continue
                    t = time.perf_counter()
                    res = verify.verify_match(p1[i].pixels, img2, p2[j].image_T_patch)
                    seconds += time.perf_counter() - t
                    if res.verified:
                        truth = cv2.perspectiveTransform(
                            p1[i].to_image(CORNERS.reshape(-1, 2)).reshape(-1, 1, 2), H
                        )
                        est = cv2.perspectiveTransform(CORNERS, res.homography)
                        errors.append(float(np.linalg.norm((truth - est).reshape(-1, 2), axis=1).max()))
                        break
                far = np.flatnonzero(np.linalg.norm(centres - mapped[i], axis=1) > 3 * r1[i].scale)
                if len(far):
                    j = int(rng.choice(far))
                    t = time.perf_counter()
                    accepted += verify.verify_match(p1[i].pixels, img2, p2[j].image_T_patch).verified
                    seconds += time.perf_counter() - t
    finally:
        verify._fit_update = original
    e = np.array(errors)
    return {
        "verified": len(e),
        "median_px": float(np.median(e)) if len(e) else float("nan"),
        "p90_px": float(np.percentile(e, 90)) if len(e) else float("nan"),
        "shuffled_accepted": accepted,
        "seconds": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=640)
    args = ap.parse_args()
    root = SHARED_DATA / "hpatches-v-churchill"
    if not root.is_dir():
        sys.exit(f"{root}: not found (the shared HPatches sequence)")
    print(environment())
    grid = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 1]], float)
    ransac_homography(grid, grid, 1.5)  # compiled (and cached) before anything is timed
    fits: list = []
    whole_cv = verify_all(root, args.width, _opencv_fit, fits)
    whole_new = verify_all(root, args.width, verify._fit_update)
    rows, equal, share_cv, share_new = [], 0, [], []
    t_cv, t_new = [], []
    for src, dst in fits:
        t = time.perf_counter()
        _, m_cv = cv2.findHomography(src, dst, cv2.RANSAC, 1.5)
        t_cv.append(time.perf_counter() - t)
        t = time.perf_counter()
        _, m_new = ransac_homography(src, dst, 1.5)
        t_new.append(time.perf_counter() - t)
        m_cv = np.zeros(len(src), bool) if m_cv is None else m_cv.ravel().astype(bool)
        equal += bool(np.array_equal(m_cv, m_new))
        share_cv.append(m_cv.mean())
        share_new.append(m_new.mean())
    print(f"\n{len(fits)} homography fits recorded from the verifications (width {args.width} px)")
    rows = [
        ["cv2.findHomography RANSAC", f"{1000 * np.mean(t_cv):.3f}", f"{median(share_cv):.2f}", "1.0"],
        ["ransac_homography (numba)", f"{1000 * np.mean(t_new):.3f}", f"{median(share_new):.2f}",
         f"{np.mean(t_cv) / np.mean(t_new):.1f}x faster"],
    ]  # fmt: skip
    print(table(["fitter", "ms a fit", "median inlier share", "speed"], rows))
    print(f"equal inlier sets: {equal} of {len(fits)}")
    print("\nthe whole verification with each fitter in the refinement's update:")
    rows = [
        [name, str(w["verified"]), f"{w['median_px']:.2f}", f"{w['p90_px']:.2f}", str(w["shuffled_accepted"]),
         f"{w['seconds']:.2f}"]
        for name, w in (("OpenCV RANSAC", whole_cv), ("compiled RANSAC", whole_new))
    ]  # fmt: skip
    print(table(["fitter", "verified", "median px", "p90 px", "shuffled accepted", "s"], rows))


if __name__ == "__main__":
    main()
