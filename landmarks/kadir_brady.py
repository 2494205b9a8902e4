"""The "kadir-brady" detector: scale saliency over circular windows.

Kadir and Brady, "Saliency, scale and image description" (IJCV 2001), as used by seed 000
(Kadir–Brady salient regions with Gabor descriptors; sec. 3.1 and 4.1): for every pixel and every
window diameter, the entropy ``H`` of the grey-level histogram of the circular window; a scale is
salient where ``H`` peaks over scale, and its saliency is ``Y = H * W``, ``W`` being the inter-scale
dissimilarity of the histograms, ``W(s) = s^2 / (2s - 1) * sum_d |p(d, s) - p(d, s - 1)| / ds``.
Only scale-space peaks supported by enough surrounding peaks become regions (seed 000: 30), and
those are clustered into one region each (the mean position and scale of the supporting peaks, as in
Kadir, Zisserman and Brady, ECCV 2004), strongest first, one per neighbourhood.

Speed: the histograms of all windows are counted at once from one integral histogram (one
integral image per grey-level bin): a circular window is a staircase of ``disc_steps`` centred
rectangles, and every rectangle costs four look-ups per position whatever its size, so the cost
does not depend on the diameters.  Positions are evaluated every ``stride`` pixels of the coarse
image; entropies come from a table of ``c log2 c`` over the integer counts.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from landmarks.types import Region

DETECTOR_NAME = "kadir-brady"

__all__ = [
    "DETECTOR_NAME",
    "KadirBradyParams",
    "SaliencyMaps",
    "detect",
    "disc_rectangles",
    "entropy_from_counts",
    "local_entropy",
    "scale_saliency",
    "window_histograms",
]


@dataclass(frozen=True)
class KadirBradyParams:
    """Parameters of the Kadir–Brady scale-saliency detector.

    Attributes
    ----------
    diameters : tuple of int
        Window diameters in pixels of the coarse image.  Seed 000, sec. 4.1: "the entropy is
        calculated for 5 scales with a diameter of 20, 26, 32, 38 and 44 pixels".
    coarse_size : (width, height)
        The image is resized (aspect kept) to this many pixels before detection; regions are
        returned in the input image's coordinates.  Seed 000, sec. 4: salient regions are found
        on a coarse 240x320 image and the patches are extracted from the 480x640 one, so a 640x480
        frame is halved; a portrait or wider frame keeps the same pixel count, and one already
        this small is used as it is.
    min_support : int
        A scale-space peak becomes a region only when at least this many entropy peaks surround
        it (within its radius and one scale step), counted at full pixel density: with ``stride``
        > 1 the count needed is ``min_support / stride**2``.  Seed 000, sec. 4.1: "Only regions
        which are supported by 30 surrounding peaks in entropy will be selected".
    n_bins : int
        Grey-level histogram bins.  Seed 000 does not say; 16 is the usual choice of Kadir and
        Brady's software and keeps a 20 px window's histogram (about 300 pixels) well filled.
    stride : int
        Window positions are evaluated every ``stride`` coarse pixels (2: a quarter of the
        positions; the smallest window still spans 10 of them).
    disc_steps : int
        Centred rectangles whose union approximates each circular window (equal area).
    max_regions : int
        At most this many regions, most salient first (seed 000, sec. 4.4: "about 10-20 salient
        regions per image").
    min_saliency_fraction : float
        Peaks less salient than this fraction of the image's most salient one are ignored (the
        global saliency threshold of Kadir, Zisserman and Brady; seed 000 gives none).
    """

    diameters: tuple[int, ...] = (20, 26, 32, 38, 44)
    coarse_size: tuple[int, int] = (320, 240)
    min_support: int = 30
    n_bins: int = 16
    stride: int = 2
    disc_steps: int = 3
    max_regions: int = 20
    min_saliency_fraction: float = 0.1


@dataclass
class SaliencyMaps:
    """Scale-saliency maps on the evaluation grid of the coarse image.

    Attributes
    ----------
    entropy : ndarray, shape (S, h, w)
        Entropy (bits) per diameter at positions ``offset + stride * (i, j)`` of the coarse image.
    dissimilarity : ndarray, shape (S, h, w)
        Inter-scale weight ``W`` at the interior diameters (zero at the first and the last,
        which cannot be peaks).
    saliency : ndarray, shape (S, h, w)
        ``H * W`` where ``H`` peaks over scale, zero elsewhere (first and last diameters are never
        peaks: a peak needs a neighbour on each side).
    offset : int
        Coarse-image coordinate of grid position 0 (the largest window's half size).
    stride : int
    factor : float
        Input-image pixels per coarse pixel.
    """

    entropy: np.ndarray
    dissimilarity: np.ndarray
    saliency: np.ndarray
    offset: int
    stride: int
    factor: float


@lru_cache(maxsize=64)
def disc_rectangles(diameter: float, steps: int = 3) -> tuple[tuple[int, int], ...]:
    """Half-extents ``(a, b)`` of centred rectangles ``[-a, a] x [-b, b]`` whose union is a disc.

    The corners lie on a circle at angles ``(2i - 1) * 90 / (2 * steps)`` degrees, whose radius is
    chosen so that the union has (nearly) the disc's area ``pi d^2 / 4`` in whole pixels.  Widths
    decrease and heights increase.
    """
    if diameter <= 0 or steps < 1:
        raise ValueError(f"disc needs a positive diameter and >= 1 step, got {diameter}, {steps}")
    phi = (2 * np.arange(1, steps + 1) - 1) * np.pi / (4 * steps)
    cos, sin = np.cos(phi), np.sin(phi)
    target = np.pi * diameter**2 / 4
    best: tuple[float, list[tuple[int, int]]] = (np.inf, [])
    # Integer half-extents cannot hit the area exactly: try corner radii around the disc's and
    # keep the staircase whose pixel count is nearest to it.
    for r in np.linspace(0.45, 0.65, 41) * diameter:
        rects: list[tuple[int, int]] = []
        for c, s in zip(cos, sin, strict=True):
            # a pixel-centred rectangle [-a, a] spans 2a + 1 pixels
            a, b = max(0, round(r * c - 0.5)), max(0, round(r * s - 0.5))
            if not rects or (a, b) != rects[-1]:
                rects.append((a, b))
        area = _staircase_area(rects)
        if abs(area - target) < best[0]:
            best = (abs(area - target), rects)
    return tuple(best[1])


def _staircase_area(rects) -> int:
    area = (2 * rects[0][0] + 1) * (2 * rects[0][1] + 1)
    for (_, b0), (a1, b1) in itertools.pairwise(rects):
        area += (2 * a1 + 1) * (2 * b1 - 2 * b0)
    return area


def _quantize(image: np.ndarray, n_bins: int) -> np.ndarray:
    if image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 grey image, got dtype {image.dtype}")
    if image.ndim != 2:
        raise ValueError(f"expected a grey (H, W) image, got shape {image.shape}")
    if not 2 <= n_bins <= 256:
        raise ValueError(f"n_bins must be in [2, 256], got {n_bins}")
    return ((image.astype(np.uint16) * n_bins) >> 8).astype(np.uint8)


def window_histograms(
    image: np.ndarray, diameters: tuple[int, ...], n_bins: int = 16, stride: int = 1, steps: int = 3
) -> tuple[np.ndarray, np.ndarray, int]:
    """Grey-level histograms of circular windows at every grid position, for every diameter.

    Parameters
    ----------
    image : ndarray, shape (H, W), uint8
    diameters : tuple of int
    n_bins : int
    stride : int
        Grid step, pixels.
    steps : int
        Rectangles per disc (:func:`disc_rectangles`).

    Returns
    -------
    counts : ndarray, shape (S, h, w, n_bins), int16
        Pixel counts per bin; the grid covers the positions where the largest window fits.
    areas : ndarray, shape (S,)
        Pixels per window.
    offset : int
        Image coordinate (x and y) of grid position 0.
    """
    q = _quantize(image, n_bins)
    rects = [disc_rectangles(d, steps) for d in diameters]
    margin = max(max(max(a, b) for a, b in r) for r in rects)
    H, W = q.shape
    h = (H - 2 * margin - 1) // stride + 1
    w = (W - 2 * margin - 1) // stride + 1
    if h < 1 or w < 1:
        raise ValueError(f"image {W}x{H} is smaller than the largest window ({2 * margin + 1} px)")
    onehot = (q[..., None] == np.arange(n_bins, dtype=np.uint8)).view(np.uint8)
    # Integral histogram, wrapped to int16: differences of wrapped sums are exact while a window
    # holds fewer than 32768 pixels, and int16 halves the memory traffic of the look-ups.
    ii = cv2.integral(onehot).astype(np.int16)
    # Polyphase components of the integral image, each contiguous: every look-up of the grid is
    # then a plain 2D slice of one of them (contiguous rows) instead of a strided gather.
    phases = [
        [np.ascontiguousarray(ii[py::stride, px::stride]) for px in range(stride)] for py in range(stride)
    ]

    def view(y: int, x: int) -> np.ndarray:
        return phases[y % stride][x % stride][y // stride : y // stride + h, x // stride : x // stride + w]

    def box(a: int, b: int, out: np.ndarray, add: bool) -> None:
        """``out (+/-)= `` the count of the rectangle [-a, a] x [-b, b] around every grid position."""
        y0, y1 = margin - b, margin + b + 1
        x0, x1 = margin - a, margin + a + 1
        if add:
            out += view(y1, x1)
            out -= view(y0, x1)
        else:
            out -= view(y1, x1)
            out += view(y0, x1)
        if add:
            out -= view(y1, x0)
            out += view(y0, x0)
        else:
            out += view(y1, x0)
            out -= view(y0, x0)

    counts = np.empty((len(diameters), h, w, n_bins), np.int16)
    areas = np.empty(len(diameters))
    for k, rs in enumerate(rects):
        acc = counts[k]
        acc[...] = 0
        box(*rs[0], acc, True)
        for (_, b0), (a1, b1) in itertools.pairwise(rs):
            # staircase: add the taller, narrower rectangle minus its overlap with the previous
            box(a1, b1, acc, True)
            box(a1, b0, acc, False)
        areas[k] = _staircase_area(rs)
    return counts, areas, margin


def _xlogx_table(n: int) -> np.ndarray:
    c = np.arange(n + 1, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(c > 0, c * np.log2(c), 0.0).astype(np.float32)


def entropy_from_counts(counts: np.ndarray, area: float | np.ndarray) -> np.ndarray:
    """Shannon entropy in bits of histograms ``counts`` (last axis: bins) of ``area`` pixels.

    ``H = log2 N - sum_d c_d log2 c_d / N``, in float64 (the detector's fast path uses a float32
    table of ``c log2 c`` over the integer counts instead).
    """
    counts = np.asarray(counts)
    area = np.asarray(area, dtype=np.float64)
    if np.any(area <= 0):
        raise ValueError("histogram area must be positive")
    c = counts.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(c > 0, c * np.log2(c), 0.0).sum(axis=-1)
    return np.maximum(np.log2(area) - s / area, 0.0)


def local_entropy(image: np.ndarray, diameter: int, n_bins: int = 16, stride: int = 1) -> np.ndarray:
    """Entropy (bits) of the grey levels in a circular window at every position where it fits."""
    counts, areas, _ = window_histograms(image, (diameter,), n_bins, stride)
    return entropy_from_counts(counts[0], areas[0])


def _coarse(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float]:
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 grey (H, W) image, got {image.dtype} of shape {image.shape}")
    H, W = image.shape
    factor = float(np.sqrt(H * W / (size[0] * size[1])))
    if factor <= 1.0:
        return image, 1.0
    w, h = round(W / factor), round(H / factor)
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA), H / h


def scale_saliency(image: np.ndarray, params: KadirBradyParams | None = None) -> SaliencyMaps:
    """Entropy, inter-scale dissimilarity and saliency maps of a grey uint8 image (coarse grid)."""
    params = params or KadirBradyParams()
    if len(params.diameters) < 3:
        raise ValueError("scale saliency needs at least 3 diameters (a peak has two neighbours)")
    coarse, factor = _coarse(image, params.coarse_size)
    counts, areas, offset = window_histograms(
        coarse, params.diameters, params.n_bins, params.stride, params.disc_steps
    )
    ones = np.ones(params.n_bins, np.float32)  # sums over the bins as a matrix-vector product (BLAS)
    table = _xlogx_table(int(areas.max()))
    inv_area = (1.0 / areas).astype(np.float32)[:, None, None]
    entropy = np.log2(areas).astype(np.float32)[:, None, None] - (np.take(table, counts) @ ones) * inv_area
    radii = np.asarray(params.diameters, np.float64) / 2
    # Only the interior scales can be peaks, so W is needed at scales 1 .. S-2 (each from its
    # smaller neighbour); int16 counts times float32 reciprocals give float32 directly.
    p = counts[:-1] * inv_area[:-1, ..., None]
    s, ds = radii[1:-1], np.diff(radii)[:-1]
    weight = (s * s / (2 * s - 1) / ds).astype(np.float32)[:, None, None]
    dissimilarity = np.zeros_like(entropy)
    dissimilarity[1:-1] = (np.abs(p[1:] - p[:-1]) @ ones) * weight
    saliency = np.zeros_like(entropy)
    peak = (entropy[1:-1] > entropy[:-2]) & (entropy[1:-1] > entropy[2:])
    saliency[1:-1] = np.where(peak, entropy[1:-1] * dissimilarity[1:-1], 0.0)
    return SaliencyMaps(entropy, dissimilarity, saliency, offset, params.stride, factor)


def detect(image: np.ndarray, params: KadirBradyParams | None = None) -> list[Region]:
    """Detect Kadir–Brady salient regions in a grey uint8 image.

    Parameters
    ----------
    image : ndarray, shape (H, W), uint8
        Grey image at full resolution; detection runs on its ``coarse_height`` version.
    params : KadirBradyParams, optional
        Defaults follow seed 000.

    Returns
    -------
    list of Region
        Circular regions (``shape = scale**2 * I``), ``center`` (x, y) and ``scale`` (window
        radius) in the input image's pixels, ``saliency`` = ``H * W`` of the region's strongest
        peak, most salient first.
    """
    params = params or KadirBradyParams()
    maps = scale_saliency(image, params)
    Y = maps.saliency
    S, h, w = Y.shape
    peaks = (Y > 0).astype(np.float32)
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    radii = np.asarray(params.diameters, np.float64) / 2 / params.stride  # grid units
    need = params.min_support / params.stride**2
    y_max = float(Y.max())
    if y_max <= 0:
        return []
    cand_s, cand_y, cand_x, cand_cx, cand_cy, cand_r, cand_sal = [], [], [], [], [], [], []
    for k in range(1, S - 1):
        # Support: peaks at this scale and its two neighbours within the window's radius (a box
        # of the disc's area), counted with their coordinate sums so that the region is the
        # mean of its supporting peaks (Kadir, Zisserman and Brady's clustering).
        side = 2 * round(radii[k] * np.sqrt(np.pi) / 2) + 1  # odd: centred on the position
        near = peaks[k - 1] + peaks[k] + peaks[k + 1]
        rs = (radii[k - 1] * peaks[k - 1] + radii[k] * peaks[k] + radii[k + 1] * peaks[k + 1]).astype(
            np.float32
        )
        box = lambda m, side=side: cv2.boxFilter(  # noqa: E731
            m, -1, (side, side), normalize=False, borderType=cv2.BORDER_CONSTANT
        )
        n = box(near)
        ok = (Y[k] >= params.min_saliency_fraction * y_max) & (n >= need)
        # one candidate per neighbourhood at this scale: the local saliency maximum
        ok &= Y[k] >= cv2.dilate(Y[k], np.ones((3, 3), np.uint8))
        iy, ix = np.nonzero(ok)
        if not len(iy):
            continue
        nn = n[iy, ix]
        cand_s.append(np.full(len(iy), k))
        cand_y.append(iy)
        cand_x.append(ix)
        cand_cx.append(box(near * gx)[iy, ix] / nn)
        cand_cy.append(box(near * gy)[iy, ix] / nn)
        cand_r.append(box(rs)[iy, ix] / nn)
        cand_sal.append(Y[k, iy, ix])
    if not cand_s:
        return []
    cx, cy, r, sal = (np.concatenate(v) for v in (cand_cx, cand_cy, cand_r, cand_sal))
    order = np.argsort(-sal, kind="stable")
    kept: list[int] = []
    for i in order:
        if kept:
            d = np.hypot(cx[kept] - cx[i], cy[kept] - cy[i])
            # a peak inside an accepted region (or holding its centre) is part of that region
            if np.any(d < np.maximum(r[kept], r[i])):
                continue
        kept.append(int(i))
        if len(kept) >= params.max_regions:
            break
    f, st, off = maps.factor, maps.stride, maps.offset
    regions = []
    for i in kept:
        # grid -> coarse pixel centres -> input pixel centres
        centre = (np.array([cx[i], cy[i]], np.float64) * st + off + 0.5) * f - 0.5
        radius = float(r[i] * st * f)
        regions.append(Region(centre, np.eye(2) * radius**2, radius, float(sal[i]), DETECTOR_NAME))
    return regions
