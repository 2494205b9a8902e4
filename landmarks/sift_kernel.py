"""SIFT descriptors of many normalized patches at once, equal to OpenCV's one patch at a time.

:func:`landmarks.patch_descriptor.describe_patch_sift` describes a normalized patch by one SIFT
descriptor (Lowe, IJCV 2004) at its centre, upright, its grid spread over the patch.  OpenCV's
``SIFT.compute`` does that for one image at a time and builds a scale-space pyramid of six levels
for the one it samples; called once per patch it was a fifth of a place query's time.  The same
arithmetic here, for a batch: the first pyramid level (OpenCV's Gaussian blur of each patch), the
gradients, their orientation and magnitude by OpenCV's own ``phase``/``magnitude`` (its fast
arctangent), the Gaussian window by its ``exp``, then the trilinear histogram, its circular wrap,
the 0.2 clipping, the scaling by 512 and the rounding compiled in float32 in OpenCV's order, at a
third of the time.  The result has equalled OpenCV's on every patch tested (thousands of real and
synthetic ones, a test holds it); it is not equal by construction in one respect: OpenCV's vector
code sums the norm's squares in lanes, as many as the CPU's vectors hold, this code in order, so
the norm's last bits may differ, which has not moved any value so far.

The patch's keypoint is the one :func:`landmarks.patch_descriptor.describe_patch_sift` gives
OpenCV: centre ``((n - 1) / 2, (n - 1) / 2)``, size ``n / 6``, angle 0, octave 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np
from numba import njit

WIDTH, BINS = 4, 8  # SIFT's 4 x 4 grid of 8-bin orientation histograms
SIGMA, INIT_SIGMA = np.float32(1.6), np.float32(0.5)  # OpenCV's SIFT: pyramid and assumed blur
CHUNK = 32  # patches processed together: their arrays stay in the cache


@lru_cache(maxsize=8)
def _samples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pixels OpenCV samples in an ``n`` x ``n`` patch (boolean (n-2, n-2) over its interior,
    row by row) and, per sample, the histogram row and column coordinates and the Gaussian weight."""
    hist_width = np.float32(3.0) * (np.float32(n / 6.0) * np.float32(0.5))  # 3 x the keypoint's scale
    radius = round(float(hist_width) * np.sqrt(2.0) * (WIDTH + 1) * 0.5)
    centre = int(np.rint(np.float32((n - 1) / 2.0)))
    step = np.float32(1.0) / hist_width
    offsets = np.arange(1, n - 1) - centre  # interior pixels only: the gradient needs both sides
    rot = (offsets.astype(np.float32) * step).astype(np.float32)
    bins = rot + np.float32(WIDTH // 2) - np.float32(0.5)
    inside = (np.abs(offsets) <= radius) & (bins > -1) & (bins < WIDTH)
    mask = inside[:, None] & inside[None, :]
    r_rot, c_rot = np.meshgrid(rot, rot, indexing="ij")
    rbin, cbin = np.meshgrid(bins, bins, indexing="ij")
    arg = (c_rot * c_rot + r_rot * r_rot) * np.float32(-1.0 / (WIDTH * WIDTH * 0.5))
    weight = cv2.exp(arg[mask].reshape(1, -1).astype(np.float32)).ravel()
    return mask, rbin[mask].astype(np.float32), cbin[mask].astype(np.float32), weight


@njit(cache=True, nogil=True)
def _descriptors(
    ori: np.ndarray,
    mag: np.ndarray,
    rbins: np.ndarray,
    cbins: np.ndarray,
    weight: np.ndarray,
    out: np.ndarray,
) -> None:
    """SIFT vectors (rows of ``out``, values 0-255) from each patch's sample orientations (degrees)
    and magnitudes, in OpenCV's order of operations (float32 throughout)."""
    d, nb = WIDTH, BINS
    hist = np.zeros((d + 2) * (d + 2) * (nb + 2), np.float32)
    dst = np.empty(d * d * nb, np.float32)
    per_degree = np.float32(nb / 360.0)
    for p in range(ori.shape[0]):
        hist[:] = 0
        for k in range(ori.shape[1]):
            obin = np.float32(ori[p, k] * per_degree)
            m = np.float32(mag[p, k] * weight[k])
            r0, c0, o0 = int(np.floor(rbins[k])), int(np.floor(cbins[k])), int(np.floor(obin))
            rb = np.float32(rbins[k] - np.float32(r0))
            cb = np.float32(cbins[k] - np.float32(c0))
            ob = np.float32(obin - np.float32(o0))
            if o0 < 0:
                o0 += nb
            if o0 >= nb:
                o0 -= nb
            v_r1 = np.float32(m * rb)
            v_r0 = np.float32(m - v_r1)
            v_rc11 = np.float32(v_r1 * cb)
            v_rc10 = np.float32(v_r1 - v_rc11)
            v_rc01 = np.float32(v_r0 * cb)
            v_rc00 = np.float32(v_r0 - v_rc01)
            v_rco111 = np.float32(v_rc11 * ob)
            v_rco101 = np.float32(v_rc10 * ob)
            v_rco011 = np.float32(v_rc01 * ob)
            v_rco001 = np.float32(v_rc00 * ob)
            idx = ((r0 + 1) * (d + 2) + c0 + 1) * (nb + 2) + o0
            hist[idx] += np.float32(v_rc00 - v_rco001)
            hist[idx + 1] += v_rco001
            hist[idx + (nb + 2)] += np.float32(v_rc01 - v_rco011)
            hist[idx + (nb + 3)] += v_rco011
            hist[idx + (d + 2) * (nb + 2)] += np.float32(v_rc10 - v_rco101)
            hist[idx + (d + 2) * (nb + 2) + 1] += v_rco101
            hist[idx + (d + 3) * (nb + 2)] += np.float32(v_rc11 - v_rco111)
            hist[idx + (d + 3) * (nb + 2) + 1] += v_rco111
        for i in range(d):  # the orientation histograms are circular
            for j in range(d):
                idx = ((i + 1) * (d + 2) + (j + 1)) * (nb + 2)
                hist[idx] += hist[idx + nb]
                hist[idx + 1] += hist[idx + nb + 1]
                for o in range(nb):
                    dst[(i * d + j) * nb + o] = hist[idx + o]
        # (OpenCV's vector loop sums the squares in lanes: a different rounding of the norm's
        # last bits, which has not moved any value on the test's patches)
        norm2 = np.float32(0.0)
        for k in range(len(dst)):
            norm2 = np.float32(norm2 + np.float32(dst[k] * dst[k]))
        threshold = np.float32(np.float32(np.sqrt(norm2)) * np.float32(0.2))
        norm2 = np.float32(0.0)
        for k in range(len(dst)):
            v = min(dst[k], threshold)
            dst[k] = v
            norm2 = np.float32(norm2 + np.float32(v * v))
        scale = np.float32(np.float32(512.0) / max(np.float32(np.sqrt(norm2)), np.float32(1.1920929e-07)))
        for k in range(len(dst)):
            out[p, k] = min(max(np.rint(np.float32(dst[k] * scale)), np.float32(0.0)), np.float32(255.0))


def sift_descriptors(pixels: Sequence[np.ndarray]) -> np.ndarray:
    """OpenCV's SIFT descriptor (n, 128), float32 values 0-255, of each square patch, at its centre.

    Parameters
    ----------
    pixels : sequence of ndarray, each (s, s)
        Normalized patches, grey values (clipped to 0-255 and truncated to bytes, as OpenCV is given
        them); patches of different sizes are described by size.

    Returns
    -------
    ndarray, shape (n, 128), float32

    Raises
    ------
    ValueError
        A patch that is not a square 2-D array.
    """
    for p in pixels:
        if p.ndim != 2 or p.shape[0] != p.shape[1]:
            raise ValueError(f"a SIFT patch must be square, got shape {p.shape}")
    out = np.zeros((len(pixels), WIDTH * WIDTH * BINS), np.float32)
    sizes = np.array([p.shape[0] for p in pixels])
    for size in np.unique(sizes):
        rows = np.flatnonzero(sizes == size)
        for start in range(0, len(rows), CHUNK):
            chunk = rows[start : start + CHUNK]
            out[chunk] = _describe_same_size([pixels[i] for i in chunk], int(size))
    return out


def _describe_same_size(pixels: list[np.ndarray], n: int) -> np.ndarray:
    mask, rbins, cbins, weight = _samples(n)
    grey = _as_bytes(np.stack(pixels))
    # the first level of OpenCV's pyramid: each patch blurred from the assumed 0.5 to 1.6 by the
    # same call OpenCV's SIFT makes (same size, border, sigma: the same code path on any CPU)
    sigma = float(np.sqrt(max(SIGMA * SIGMA - INIT_SIGMA * INIT_SIGMA, np.float32(0.01))))
    blurred = np.empty_like(grey)
    for patch, out in zip(grey, blurred, strict=True):
        cv2.GaussianBlur(patch, (0, 0), sigma, dst=out, sigmaY=sigma)
    dx, dy = _gradients(blurred, mask)
    flat_dx, flat_dy = dx.reshape(1, -1), dy.reshape(1, -1)
    ori = cv2.phase(flat_dx, flat_dy, angleInDegrees=True).reshape(dx.shape)
    mag = cv2.magnitude(flat_dx, flat_dy).reshape(dx.shape)
    descriptors = np.empty((len(pixels), WIDTH * WIDTH * BINS), np.float32)
    _descriptors(ori, mag, rbins, cbins, weight, descriptors)
    return descriptors


@njit(cache=True, nogil=True)
def _as_bytes(patches: np.ndarray) -> np.ndarray:
    """Patches (m, n, n) as OpenCV gets them (clipped to 0-255, truncated to bytes), in float32."""
    out = np.empty(patches.shape, np.float32)
    for p in range(patches.shape[0]):
        for y in range(patches.shape[1]):
            for x in range(patches.shape[2]):
                out[p, y, x] = np.float32(int(min(max(patches[p, y, x], 0.0), 255.0)))
    return out


@njit(cache=True, nogil=True)
def _gradients(blurred: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences (x to the right, y upwards, as OpenCV's SIFT takes them) at the sampled
    interior pixels, (m, samples) each."""
    m, n = blurred.shape[0], blurred.shape[2]
    count = 0
    for i in range(n - 2):
        for j in range(n - 2):
            count += mask[i, j]
    dx = np.empty((m, count), np.float32)
    dy = np.empty((m, count), np.float32)
    for p in range(m):
        k = 0
        for r in range(1, n - 1):
            for c in range(1, n - 1):
                if mask[r - 1, c - 1]:
                    dx[p, k] = blurred[p, r, c + 1] - blurred[p, r, c - 1]
                    dy[p, k] = blurred[p, r - 1, c] - blurred[p, r + 1, c]
                    k += 1
    return dx, dy
