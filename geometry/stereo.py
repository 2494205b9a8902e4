"""Stereo geometry: rectification of a calibrated pair and sparse disparities along its rows.

Pure functions over arrays (OpenCV and numpy).  Rectification is Bouguet's (``cv2.stereoRectify``:
both cameras rotated so that their image rows are the epipolar lines, the right camera's centre
on the left camera's x axis); the disparities of chosen points are found by searching their row
of the other image by normalized cross-correlation, with a left-right consistency check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rectification:
    """A rectified stereo pair (OpenCV's ``R1, R2, P1, P2``).

    Attributes
    ----------
    R1, R2 : np.ndarray
        3x3 rotations from each camera's frame to its rectified frame (``x_rect = R1 @ x_left``).
    P1, P2 : np.ndarray
        3x4 projection matrices of the rectified cameras (same intrinsics; ``P2[0, 3] = -f b``).
    size : tuple of int
        ``(width, height)``.
    """

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    size: tuple[int, int]

    @property
    def baseline(self) -> float:
        """The baseline ``b`` (metres, positive when the second camera is on the right)."""
        return float(-(self.P2[0, 3] - self.P1[0, 3]) / self.P2[0, 0])

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics of the rectified cameras."""
        return np.asarray(self.P1[:, :3], float)


def rectify(
    left_K: np.ndarray,
    left_distortion,
    right_K: np.ndarray,
    right_distortion,
    size: tuple[int, int],
    left_T_right: np.ndarray,
) -> Rectification:
    """Bouguet's rectification of a calibrated pair (``cv2.stereoRectify``, zero disparity at
    infinity, ``alpha = 0``: only valid pixels in the rectified images).

    ``left_T_right``: the right camera's pose in the left camera's frame (4x4).
    """
    import cv2

    right_T_left = np.linalg.inv(np.asarray(left_T_right, float))
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        np.asarray(left_K, float), np.asarray(left_distortion, float), np.asarray(right_K, float),
        np.asarray(right_distortion, float), tuple(int(s) for s in size), right_T_left[:3, :3],
        right_T_left[:3, 3].reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0,
    )  # fmt: skip
    return Rectification(R1, R2, P1, P2, (int(size[0]), int(size[1])))


def row_search(
    left: np.ndarray,
    right: np.ndarray,
    points: np.ndarray,
    half: int = 5,
    max_disparity: int = 160,
    min_score: float = 0.7,
    uniqueness: float = 0.05,
) -> np.ndarray:
    """Disparities of ``points`` (n, 2) of a rectified pair by searching their row; NaN where none.

    Each point's ``(2 half + 1)`` square patch of ``left`` is compared along the same rows of
    ``right`` over disparities ``0 .. max_disparity`` by normalized cross-correlation
    (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``); the best score must reach ``min_score`` and
    beat the best one more than two pixels away by ``uniqueness`` (a repeated texture has no
    single answer), and a parabola through the peak gives the sub-pixel disparity.  A search, not
    KLT started at zero disparity: that loses near points whose disparity is more than its
    pyramid bridges.
    """
    import cv2

    h, w = left.shape
    out = np.full(len(points), np.nan)
    for k, (x, y) in enumerate(np.rint(np.asarray(points, float)).astype(int)):
        if not (half <= y < h - half and half <= x < w - half):
            continue
        lo = max(half, x - max_disparity)
        template = left[y - half : y + half + 1, x - half : x + half + 1]
        strip = right[y - half : y + half + 1, lo - half : x + half + 1]
        scores = cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED).ravel()  # at x' = lo .. x
        best = int(np.argmax(scores))
        if not scores[best] >= min_score:
            continue
        away = np.abs(np.arange(len(scores)) - best) > 2
        if away.any() and scores[away].max() > scores[best] - uniqueness:
            continue
        offset = 0.0
        if 0 < best < len(scores) - 1:
            a, b, c = scores[best - 1], scores[best], scores[best + 1]
            denom = a - 2 * b + c
            offset = 0.5 * (a - c) / denom if denom < 0 else 0.0
        out[k] = x - (lo + best + offset)
    return out


def row_disparities(
    left: np.ndarray,
    right: np.ndarray,
    points: np.ndarray,
    half: int = 5,
    max_disparity: int = 160,
    min_disparity: float = 0.5,
    lr_max_px: float = 1.0,
) -> np.ndarray:
    """Disparities ``u_left - u_right`` of ``points`` (n, 2) of a rectified pair; NaN where none.

    Each point's row is searched (:func:`row_search`, left into right), and the match searched
    back (right into left, the left-right consistency check of stereo matching): kept when the
    two agree within ``lr_max_px`` and the disparity is at least ``min_disparity`` (a farther
    point has no usable depth).  Normalized cross-correlation rather than KLT: the two cameras'
    exposures differ, which NCC ignores and KLT's brightness constancy does not (on EuRoC, 75 % of
    the corners matched against 49 % for KLT refinement).
    """
    d = row_search(left, right, points, half, max_disparity)
    ok = np.isfinite(d) & (d >= min_disparity)
    if not ok.any():
        return np.full(len(points), np.nan)
    p = np.asarray(points, float).reshape(-1, 2)
    matched = p[ok] - np.column_stack([d[ok], np.zeros(ok.sum())])
    # back from the right image: flipped images turn "search leftwards" into the same search
    back = row_search(
        right[:, ::-1],
        left[:, ::-1],
        np.column_stack([left.shape[1] - 1 - matched[:, 0], matched[:, 1]]),
        half,
        max_disparity,
    )
    agree = np.abs(back - d[ok]) <= lr_max_px
    out = np.full(len(points), np.nan)
    out[np.flatnonzero(ok)[agree]] = d[ok][agree]
    return out
