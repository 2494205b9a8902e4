"""The compiled inner loop of patch verification: every corner's best-correlation shift at once.

Seed 001's verification (:mod:`landmarks.verify`) correlates, in each refinement round, the
window around every corner of the reference patch with the other image resampled in the patch
frame, over all shifts of a small search window, and refines the peak to sub-pixel with a
parabola.  Done corner by corner with OpenCV (``getRectSubPix`` twice, ``matchTemplate``,
``minMaxLoc``, the parabola in Python) most of the time went into the calls, not the arithmetic:
an 11x11 window over 9x9 shifts is 10,000 multiply-adds.  numba compiles this loop once and
caches the machine code beside this file.

It computes what the OpenCV calls did: windows sampled bilinearly with the border replicated
(``getRectSubPix``, pixel ``(i, j)`` of a ``size`` window centred on ``(x, y)`` at
``(x - (size - 1) / 2 + j, y - (size - 1) / 2 + i)``), rounded to float32;
``TM_CCOEFF_NORMED`` with OpenCV's guard, and 0 for a window flatter than quantization noise
(:data:`FLAT_VARIANCE`); the first maximum in row order.  The
window sums are in float64 and the cross sums in float32 (OpenCV's are all float32, in another
order), so scores agree to about 1e-4 (a tie between two shifts may then break the other way).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: A window whose grey levels vary less than 8-bit quantization noise (1 / sqrt(12) grey levels of
#: standard deviation) has no correlation to measure: it scores 0.  OpenCV's float32 sums gave the
#: same answer by accident of rounding; float64 sums would otherwise correlate the noise.
FLAT_VARIANCE = 1.0 / 12.0


@njit(cache=True, inline="always")
def _sample(img: np.ndarray, x: float, y: float) -> np.float32:
    """Bilinear sample of ``img`` at ``(x, y)``, the border replicated."""
    h, w = img.shape
    fx, fy = math.floor(x), math.floor(y)
    ax, ay = x - fx, y - fy
    x0 = min(max(int(fx), 0), w - 1)
    x1 = min(max(int(fx) + 1, 0), w - 1)
    y0 = min(max(int(fy), 0), h - 1)
    y1 = min(max(int(fy) + 1, 0), h - 1)
    top = (1.0 - ax) * img[y0, x0] + ax * img[y0, x1]
    bottom = (1.0 - ax) * img[y1, x0] + ax * img[y1, x1]
    return np.float32((1.0 - ay) * top + ay * bottom)


@njit(cache=True, inline="always")
def _window(img: np.ndarray, cx: float, cy: float, size: int, out: np.ndarray) -> float:
    """``out`` <- the ``size`` x ``size`` window centred on ``(cx, cy)``; returns its std."""
    x0, y0 = cx - 0.5 * (size - 1), cy - 0.5 * (size - 1)
    h, w = img.shape
    fx0, fy0 = math.floor(x0), math.floor(y0)
    # away from the border (one pixel spare for rounding) the clamps are not needed: the same
    # arithmetic as _sample without them
    inside = fx0 >= 0 and fy0 >= 0 and fx0 + size + 1 < w and fy0 + size + 1 < h
    s1 = 0.0
    if inside and fx0 == x0 and fy0 == y0:
        # on the pixel grid (Harris corners are): the bilinear weights are 1 and 0, the samples
        # the pixels themselves
        r0, c0 = int(fy0), int(fx0)
        for i in range(size):
            for j in range(size):
                v = img[r0 + i, c0 + j]
                out[i, j] = v
                s1 += v
    elif inside:
        for i in range(size):
            y = y0 + i
            fy = math.floor(y)
            ay = y - fy
            r0 = int(fy)
            for j in range(size):
                x = x0 + j
                fx = math.floor(x)
                ax = x - fx
                c0 = int(fx)
                top = (1.0 - ax) * img[r0, c0] + ax * img[r0, c0 + 1]
                bottom = (1.0 - ax) * img[r0 + 1, c0] + ax * img[r0 + 1, c0 + 1]
                v = np.float32((1.0 - ay) * top + ay * bottom)
                out[i, j] = v
                s1 += v
    else:
        for i in range(size):
            for j in range(size):
                v = _sample(img, x0 + j, y0 + i)
                out[i, j] = v
                s1 += v
    mean = s1 / (size * size)
    s2 = 0.0
    for i in range(size):
        for j in range(size):
            d = out[i, j] - mean
            s2 += d * d
    return math.sqrt(s2 / (size * size))


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def _cross_row(area: np.ndarray, centred: np.ndarray, v: int, size: int, span: int, out: np.ndarray) -> None:
    """``out[u]`` <- the cross-correlation of ``centred`` with ``area`` shifted by ``(u, v)``.

    Nine shifts at a time (the search's 2 x 4 + 1) in nine scalar sums: independent chains the
    processor overlaps, 2.5x faster than one array of sums updated in memory.  Still float32:
    the rounding moves scores by up to 1e-4 against that array's, and both stay within 1.3e-4
    of float64 sums (these closer: 6.5e-5 at most on 1880 calls recorded from the TUM run).
    """
    u0 = 0
    while u0 + 9 <= span:
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = np.float32(0.0)
        for i in range(size):
            row = area[v + i, u0:]
            for j in range(size):
                c = centred[i, j]
                a0 += row[j] * c
                a1 += row[j + 1] * c
                a2 += row[j + 2] * c
                a3 += row[j + 3] * c
                a4 += row[j + 4] * c
                a5 += row[j + 5] * c
                a6 += row[j + 6] * c
                a7 += row[j + 7] * c
                a8 += row[j + 8] * c
        out[u0], out[u0 + 1], out[u0 + 2], out[u0 + 3], out[u0 + 4] = a0, a1, a2, a3, a4
        out[u0 + 5], out[u0 + 6], out[u0 + 7], out[u0 + 8] = a5, a6, a7, a8
        u0 += 9
    for u in range(u0, span):
        a = np.float32(0.0)
        for i in range(size):
            for j in range(size):
                a += area[v + i, u + j] * centred[i, j]
        out[u] = a


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def ncc_search(
    ref: np.ndarray, wide: np.ndarray, pts: np.ndarray, half: int, radius: int
) -> tuple[np.ndarray, np.ndarray]:
    """Shift (n, 2; NaN for a flat window) and NCC (n; -1 for a flat window) of every corner.

    ``ref``: the reference patch; ``wide``: the other image in the patch frame with a border of
    ``radius`` (patch coordinate p at ``p + radius``); ``pts`` (n, 2): the corners; windows of
    ``2 half + 1`` pixels, shifts of up to ``radius``.
    """
    n = pts.shape[0]
    size = 2 * half + 1
    big = size + 2 * radius
    span = 2 * radius + 1
    shift = np.full((n, 2), np.nan)
    score = np.full(n, -1.0)
    tmpl = np.empty((size, size), np.float32)
    area = np.empty((big, big), np.float32)
    r = np.empty((span, span), np.float32)
    integ1 = np.zeros((big + 1, big + 1))
    integ2 = np.zeros((big + 1, big + 1))
    centred = np.empty((size, size), np.float32)
    crossed = np.empty((span, span), np.float32)
    npx = size * size
    for k in range(n):
        x, y = pts[k, 0], pts[k, 1]
        if _window(ref, x, y, size, tmpl) < 1e-3 or _window(wide, x + radius, y + radius, big, area) < 1e-3:
            continue
        t_sum = 0.0
        for i in range(size):
            for j in range(size):
                t_sum += tmpl[i, j]
        t_mean = t_sum / npx
        t_norm2 = 0.0
        for i in range(size):
            for j in range(size):
                d = tmpl[i, j] - t_mean
                t_norm2 += d * d
        t_norm = math.sqrt(t_norm2)
        # window sums over every shift from the area's integral images
        for i in range(big):
            row1 = 0.0
            row2 = 0.0
            for j in range(big):
                a = area[i, j]
                row1 += a
                row2 += a * a
                integ1[i + 1, j + 1] = integ1[i, j + 1] + row1
                integ2[i + 1, j + 1] = integ2[i, j + 1] + row2
        for i in range(size):
            for j in range(size):
                centred[i, j] = tmpl[i, j] - t_mean
        # the cross-correlation of every shift
        for v in range(span):
            _cross_row(area, centred, v, size, span, crossed[v])
        best, bx, by = -np.inf, 0, 0
        for v in range(span):
            for u in range(span):
                s1 = integ1[v + size, u + size] - integ1[v, u + size] - integ1[v + size, u] + integ1[v, u]
                s2 = integ2[v + size, u + size] - integ2[v, u + size] - integ2[v + size, u] + integ2[v, u]
                cross = float(crossed[v, u])
                var = max(s2 - s1 * s1 / npx, 0.0)
                t = math.sqrt(var) * t_norm
                if var < FLAT_VARIANCE * npx:
                    val = 0.0
                elif abs(cross) < t:
                    val = cross / t
                elif abs(cross) < t * 1.125:
                    val = 1.0 if cross > 0 else -1.0
                else:
                    val = 0.0
                r[v, u] = val
                if r[v, u] > best:
                    best, bx, by = r[v, u], u, v
        dx, dy = float(bx), float(by)
        if 0 < bx < span - 1:
            a, b, c = r[by, bx - 1], r[by, bx], r[by, bx + 1]
            den = a - 2 * b + c
            if den < 0:
                dx += 0.5 * (a - c) / den
        if 0 < by < span - 1:
            a, b, c = r[by - 1, bx], r[by, bx], r[by + 1, bx]
            den = a - 2 * b + c
            if den < 0:
                dy += 0.5 * (a - c) / den
        shift[k, 0] = dx - radius
        shift[k, 1] = dy - radius
        score[k] = best
    return shift, score
