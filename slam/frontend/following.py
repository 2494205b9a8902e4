"""Re-finding a landmark candidate in the next keyframe: among its regions, else by optical flow.

A candidate (a patch seen in the last keyframes, not yet learned) is looked for first among the
new keyframe's regions whose descriptors are most similar, each verified by seed 001's iterative
homography refinement (:func:`landmarks.verify_match`); regions are not perfectly repeatable, so
failing that, its corners are followed by pyramidal Lucas-Kanade from their last view and the
flow's homography is verified the same way.

With depth (RGB-D, stereo), where the candidate should be is known: its anchor points moved by
the odometry (:func:`predicted_corners`).  Lucas-Kanade then starts there (a hand-held camera
turns further between keyframes than its pyramid reaches), regions far from it are not verified
(``[frontend] track_gate_deg``), and a candidate predicted wholly out of view is not followed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from geometry.camera import PinholeCamera
from geometry.homography import ransac_homography
from landmarks import MatchResult, Patch, verify_match
from landmarks.classify import descriptor_similarities
from landmarks.threads import map_in_threads
from slam.config import FrontendConfig


@dataclass
class Candidate:
    """What re-finding needs of a candidate: its patch and corners, its descriptor, and its corners
    in the last view it was verified in (NaN where lost)."""

    pixels: np.ndarray
    corners: np.ndarray
    descriptor: np.ndarray
    last: np.ndarray


def predicted_corners(
    anchor_points: np.ndarray | None, kf_T_anchor: np.ndarray, camera: PinholeCamera, last: np.ndarray
) -> np.ndarray | None:
    """Where a candidate's corners (m, 2) should be in a keyframe: its anchor points from depth
    (m, 3; NaN rows without depth), moved by the odometry ``kf_T_anchor``; None without depth
    (fewer than 3 points) or with a point behind the camera.  Points without depth move with the
    median of those with, from ``last``."""
    if anchor_points is None:
        return None
    has = np.isfinite(anchor_points[:, 2])
    if has.sum() < 3:
        return None
    pc = anchor_points @ kf_T_anchor[:3, :3].T + kf_T_anchor[:3, 3]
    uv, z = camera.project(pc)
    if not (z[has] > 0).all():
        return None
    seen = has & np.isfinite(last[:, 0])
    shift = np.median(uv[seen] - last[seen], axis=0) if seen.any() else np.zeros(2)
    # corners lost in the last view (NaN there) keep their anchor-based prediction or none
    return np.where(has[:, None], uv, last + shift)


def _mapped_centroid(patch_to_image: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Where ``patch_to_image`` puts the centroid of patch ``corners``."""
    c = patch_to_image @ np.append(corners.mean(axis=0), 1.0)
    return c[:2] / c[2]


def regions_to_try(
    cand: Candidate,
    patches: list[Patch],
    descriptors: np.ndarray,
    taken: set[int],
    guess: np.ndarray | None,
    cfg: FrontendConfig,
    focal_px: float,
    alphas: np.ndarray | None = None,
) -> list[int]:
    """Of the two regions most similar to the candidate, those at least ``track_similarity``
    similar, not ``taken``, and (with a prediction ``guess``) within ``track_gate_deg`` of it."""
    if not len(descriptors):
        return []
    if guess is not None:
        gate_px = np.tan(np.radians(cfg.track_gate_deg)) * focal_px
        known = np.isfinite(guess[:, 0])
        centre = guess[known].mean(axis=0)
    sim = descriptor_similarities(descriptors, cand.descriptor[None], cfg.descriptor, alphas)[:, 0]
    tries = []
    for j in np.argsort(-sim, kind="stable")[:2]:
        if sim[j] < cfg.track_similarity or int(j) in taken:
            continue
        G = patches[j].image_T_patch
        if guess is not None and np.hypot(*(_mapped_centroid(G, cand.corners[known]) - centre)) > gate_px:
            continue
        tries.append(int(j))
    return tries


def match_among_regions(
    cands: list[Candidate],
    guesses: list[np.ndarray | None],
    grey: np.ndarray,
    patches: list[Patch],
    descriptors: np.ndarray,
    taken: set[int],
    cfg: FrontendConfig,
    focal_px: float,
    alphas: np.ndarray | None = None,
) -> list[tuple[MatchResult | None, int | None]]:
    """Each candidate's verified match among its :func:`regions_to_try`, in turn, and that
    region (None, None where none verified); ``taken`` receives them.

    A candidate takes its first region that verifies and that no candidate before it took: the
    result of trying them one after another.  The verifications themselves are independent, so
    they all run first, on two threads; the few that a sequential search would have skipped (a
    second region after a first that verified, a region an earlier candidate took) cost less than
    the wait.
    """
    tries = [
        regions_to_try(c, patches, descriptors, taken, g, cfg, focal_px, alphas)
        for c, g in zip(cands, guesses, strict=True)
    ]
    jobs = [
        (c.pixels, grey, patches[j].image_T_patch, None, c.corners)
        for c, js in zip(cands, tries, strict=True)
        for j in js
    ]
    results = iter(map_in_threads(verify_match, jobs))
    out: list[tuple[MatchResult | None, int | None]] = []
    for js in tries:
        found: tuple[MatchResult | None, int | None] = (None, None)
        for j in js:
            res = next(results)
            if found[0] is None and j not in taken and res.verified:
                taken.add(j)
                found = (res, j)
        out.append(found)
    return out


def match_by_flow(
    cands: list[Candidate],
    guesses: list[np.ndarray | None],
    prev_image: np.ndarray,
    image: np.ndarray,
    grey: np.ndarray,
    min_points: int,
) -> list[MatchResult | None]:
    """Each candidate's corners followed by Lucas-Kanade from its last view (or from ``guess``),
    the flow's homography verified; None where it failed.

    One Lucas-Kanade call for all candidates: each point is tracked on its own, so this is the
    per-candidate result with the image pyramids built once.
    """
    out: list[MatchResult | None] = [None] * len(cands)
    requests = []  # (candidate, its corners with a last position, start, initial)
    for i, (cand, guess) in enumerate(zip(cands, guesses, strict=True)):
        ok = np.isfinite(cand.last[:, 0])
        if ok.sum() >= min_points:
            requests.append((i, ok, cand.last[ok], cand.last[ok] if guess is None else guess[ok]))
    if not requests:
        return out
    start = np.concatenate([r[2] for r in requests]).astype(np.float32).reshape(-1, 1, 2)
    initial = np.concatenate([r[3] for r in requests]).astype(np.float32).reshape(-1, 1, 2)
    moved, status, _ = cv2.calcOpticalFlowPyrLK(
        prev_image, image, start, initial, winSize=(15, 15), maxLevel=3, flags=cv2.OPTFLOW_USE_INITIAL_FLOW
    )
    ends = np.cumsum([len(r[2]) for r in requests])[:-1]
    moved_each = np.split(moved.reshape(-1, 2), ends)
    flowed, jobs = [], []
    for (i, ok, _, _), to, st in zip(requests, moved_each, np.split(status.ravel(), ends), strict=True):
        good = st == 1
        if good.sum() < min_points:
            continue
        H, _ = ransac_homography(cands[i].corners[ok][good], to[good], 2.0)
        if H is None:
            continue
        flowed.append(i)
        jobs.append((cands[i].pixels, grey, H, None, cands[i].corners))
    # the candidates' verifications are independent (each its own homography and corners)
    for i, res in zip(flowed, map_in_threads(verify_match, jobs), strict=True):
        if res.verified:
            out[i] = res
    return out
