"""Point tracks through every frame, for the trifocal check's mode "tracks"."""

from __future__ import annotations

import cv2
import numpy as np


class FrameTracks:
    """Point tracks through every frame, for the trifocal check's mode "tracks".

    At each keyframe, Shi-Tomasi corners start a new set; every set is followed frame by frame
    with pyramidal Lucas-Kanade (a point survives while the backward flow returns within
    ``fb_px``) until the second keyframe after its own, and is then the set of point triplets of
    that keyframe triple.  Frame-to-frame steps are small, so far more corners survive than when
    tracking from keyframe to keyframe directly (the hallway turns 12 degrees a keyframe).
    """

    def __init__(
        self, max_points: int = 500, quality: float = 0.005, min_distance: int = 5, fb_px: float = 0.5
    ):
        # More, weaker corners than cv2's usual 0.01: the rendered walls are low in texture.
        self.max_points, self.quality, self.min_distance = max_points, quality, min_distance
        self.fb_px = fb_px
        self.triplets: dict[tuple[int, ...], list[np.ndarray]] = {}  # keyframe triple -> 3 x (n, 2)
        self._sets: list[tuple[list[int], list[np.ndarray], np.ndarray]] = []  # keyframes, points, alive
        self._prev: np.ndarray | None = None

    def frame(self, image: np.ndarray) -> None:
        """Follow every open set into the next frame."""
        lk = {"winSize": (21, 21), "maxLevel": 3}
        for _, points, alive in self._sets:
            if self._prev is None or not alive.any():
                continue
            p = points[-1][alive].astype(np.float32).reshape(-1, 1, 2)
            q, st, _ = cv2.calcOpticalFlowPyrLK(self._prev, image, p, None, **lk)
            r, st2, _ = cv2.calcOpticalFlowPyrLK(image, self._prev, q, None, **lk)
            ok = (st.ravel() == 1) & (st2.ravel() == 1)
            ok &= np.linalg.norm(r.reshape(-1, 2) - p.reshape(-1, 2), axis=1) <= self.fb_px
            idx = np.flatnonzero(alive)
            points[-1][idx] = q.reshape(-1, 2)
            alive[idx[~ok]] = False
        self._prev = image

    def keyframe(self, kf_id: int, image: np.ndarray) -> None:
        """Record the open sets' points at keyframe ``kf_id`` (after :meth:`frame`); start a new set."""
        open_sets = []
        for kfs, points, alive in self._sets:
            kfs.append(kf_id)
            if len(kfs) == 3:
                self.triplets[tuple(kfs)] = [p[alive] for p in points]
            else:
                points.append(points[-1].copy())  # the next keyframe's slot, moved frame by frame
                open_sets.append((kfs, points, alive))
        corners = cv2.goodFeaturesToTrack(image, self.max_points, self.quality, self.min_distance)
        if corners is not None:
            c = corners.reshape(-1, 2).astype(float)
            open_sets.append(([kf_id], [c, c.copy()], np.ones(len(c), bool)))
        self._sets = open_sets

    def forget(self, before: int) -> None:
        for key in [key for key in self.triplets if key[0] < before]:
            del self.triplets[key]
