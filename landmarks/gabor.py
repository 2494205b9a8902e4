"""The "gabor" descriptor: Manjunath and Ma's Gabor texture features, 48 numbers.

Seed 000 (Kadir–Brady salient regions with Gabor descriptors), sec. 3.2: the salient regions are
matched by the Gabor wavelet features of Manjunath and Ma ("Texture features for browsing and
retrieval of image data", IEEE PAMI 18(8), 1996): a bank of 4 scales x 6 orientations, and for every
filter the mean ``mu_mn`` and the standard deviation ``sigma_mn`` of the magnitude of its response
over the region, 48 numbers.  Two regions are compared by

``d(i, j) = sum_mn |(mu_mn(i) - mu_mn(j)) / alpha(mu_mn)| + |(sigma_mn(i) - sigma_mn(j)) / alpha(sigma_mn)|``

where the alphas are the standard deviations of the components over a reference set
(:func:`fit_alphas`): a plain float array, stored with the database so that distances are the same
after a reload (:func:`alphas_to_bytes`, :func:`alphas_from_bytes`; ``.npy`` bytes, no pickle).

How the features are computed, and why:

- each region is resampled into a ``patch_size`` square covering ``margin`` times its diameter,
  from the full-resolution image (seed 000, sec. 4: patches come from the 480x640 image "so that
  they show enough detail for Gabor filter matching"); the sample is taken from the level of a
  Gaussian pyramid (built once per image) that is at most 2x finer than the patch, so that
  shrinking a large region does not alias and no per-region blur of the image is needed;
  resampling to the region's size makes the features follow the detector's scale;
- the bank is Manjunath and Ma's design (eqs. 1-4 of their paper: ``U_l = 0.05``, ``U_h = 0.4``
  cycles/pixel, ``a = (U_h / U_l)^(1 / (S - 1))``, their ``sigma_u``, ``sigma_v`` that make
  neighbouring filters touch at half height), built once per patch size in the frequency domain
  with unit peak gain and a zero DC term; all patches of an image are filtered at once by one
  batched FFT;
- the statistics are taken over the region's disc (inscribed in the patch for ``margin = 1``).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft
from scipy.spatial.distance import cdist

from landmarks.types import Region

DESCRIPTOR_NAME = "gabor"

__all__ = [
    "DESCRIPTOR_NAME",
    "GaborParams",
    "alphas_from_bytes",
    "alphas_to_bytes",
    "describe",
    "describe_patches",
    "fit_alphas",
    "gabor_bank",
    "gabor_distance",
    "region_patches",
]


@dataclass(frozen=True)
class GaborParams:
    """Parameters of the Gabor texture descriptor.

    Attributes
    ----------
    scales, orientations : int
        Seed 000, sec. 3.2: "The Gabor filter bank uses 4 scales and 6 orientations".
    lower_frequency, upper_frequency : float
        Centre frequencies of the coarsest and finest filters, cycles per patch pixel
        (Manjunath and Ma 1996: ``U_l = 0.05``, ``U_h = 0.4``).
    patch_size : int
        Side of the square each region is resampled into (a power of two keeps the FFT fast).
    margin : float
        The patch covers ``margin`` times the region's diameter; the statistics are taken over the
        region's disc, so with ``margin > 1`` the filters see context beyond it.
    """

    scales: int = 4
    orientations: int = 6
    lower_frequency: float = 0.05
    upper_frequency: float = 0.4
    patch_size: int = 32
    margin: float = 1.0

    @property
    def dimension(self) -> int:
        return 2 * self.scales * self.orientations


def _design(scales: int, orientations: int, ul: float, uh: float) -> tuple[float, float, float]:
    """``a``, ``sigma_u`` and ``sigma_v`` of Manjunath and Ma's bank (their eqs. 3-4)."""
    if scales < 2 or orientations < 1 or not 0 < ul < uh <= 0.5:
        raise ValueError(
            f"bad Gabor bank: {scales} scales, {orientations} orientations, frequencies {ul}..{uh} "
            "(need >= 2 scales, >= 1 orientation, 0 < U_l < U_h <= 0.5)"
        )
    a = (uh / ul) ** (1.0 / (scales - 1))
    ln2 = np.log(2.0)
    sigma_u = (a - 1) * uh / ((a + 1) * np.sqrt(2 * ln2))
    sigma_v = (
        np.tan(np.pi / (2 * orientations))
        * (uh - 2 * ln2 * sigma_u**2 / uh)
        / np.sqrt(2 * ln2 - (2 * ln2) ** 2 * sigma_u**2 / uh**2)
    )
    return a, sigma_u, sigma_v


def _transfer(
    m: int, orientations: int, ul: float, uh: float, scales: int, size: int, grid: int
) -> np.ndarray:
    """Filters of scale ``m`` (orientations, grid, grid) at the ``grid`` lowest frequencies of a
    ``size``-point DFT, in ``fft2`` order (the full bank when ``grid == size``)."""
    a, sigma_u, sigma_v = _design(scales, orientations, ul, uh)
    f = np.fft.fftfreq(grid) * grid / size  # cycles per patch pixel
    u, v = np.meshgrid(f, f)  # u along x (columns), v along y (rows)
    s = a**m  # m = 0 is the finest filter (U_h), as in Manjunath and Ma
    out = np.empty((orientations, grid, grid), np.float32)
    for n in range(orientations):
        t = n * np.pi / orientations
        ur = u * np.cos(t) + v * np.sin(t)
        vr = -u * np.sin(t) + v * np.cos(t)
        out[n] = np.exp(-0.5 * (((s * ur - uh) / sigma_u) ** 2 + ((s * vr) / sigma_v) ** 2))
        out[n, 0, 0] = 0.0  # no DC: the features ignore the mean grey level
    return out


@lru_cache(maxsize=16)
def _plan(scales: int, orientations: int, ul: float, uh: float, size: int, margin: float) -> list:
    """Per scale: the DFT grid it needs, its filters on that grid and the disc mask there.

    A coarse filter passes only low frequencies: beyond ``U_m + 3 sigma_u,m`` its gain is below
    1 %.  Its response is therefore computed from the ``grid`` lowest frequencies only, i.e.
    sampled every ``size / grid`` pixels: the same values on a coarser grid, at a fraction of the
    inverse-FFT cost (32-pixel patches: grids 32, 24, 12 and 8; at least 8 so that the disc
    statistics keep enough samples).
    """
    if size < 8:
        raise ValueError(f"Gabor patches need at least 8 pixels a side, got {size}")
    a, sigma_u, _ = _design(scales, orientations, ul, uh)
    plan = []
    for m in range(scales):
        reach = (uh + 3 * sigma_u) / a**m
        grid = int(min(size, max(8, 2 * np.ceil(reach * size))))
        bank = _transfer(m, orientations, ul, uh, scales, size, grid)
        pos = np.arange(grid) * size / grid  # patch coordinates of the samples
        c = (size - 1) / 2.0
        mask = (((pos[None, :] - c) ** 2 + (pos[:, None] - c) ** 2) <= (size / (2.0 * margin)) ** 2).astype(
            np.float32
        )
        rows = np.r_[0 : (grid + 1) // 2, size - grid // 2 : size]  # the grid's frequencies
        bank.setflags(write=False)
        plan.append((grid, rows, bank, mask.ravel() / mask.sum(), (grid / size) ** 2))
    return plan


def gabor_bank(params: GaborParams | None = None, size: int | None = None) -> np.ndarray:
    """Transfer functions of the bank, shape (scales, orientations, size, size), float32.

    Entry ``[m, n]`` is centred at frequency ``U_h / a^m`` along the direction ``theta_n = n pi / K``
    (the wave vector, in image coordinates: x right, y down), laid out as ``numpy.fft.fft2``.
    """
    p = params or GaborParams()
    n = size or p.patch_size
    args = (p.orientations, p.lower_frequency, p.upper_frequency, p.scales, n, n)
    return np.stack([_transfer(m, *args) for m in range(p.scales)])


def describe_patches(patches: np.ndarray, params: GaborParams | None = None) -> np.ndarray:
    """Gabor features of square patches.

    Parameters
    ----------
    patches : ndarray, shape (n, P, P) or (P, P)
        Grey patches (any real dtype).  The statistics are taken over the disc of diameter
        ``P / margin`` at the centre.
    params : GaborParams, optional

    Returns
    -------
    ndarray, shape (n, 2 * scales * orientations), float64
        ``[mu_00, sigma_00, mu_01, sigma_01, ...]``: scale-major (m = 0 finest), orientation minor.
    """
    p = params or GaborParams()
    x = np.asarray(patches, np.float32)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[1] != x.shape[2]:
        raise ValueError(f"expected square patches of shape (n, P, P), got {x.shape}")
    n, size = x.shape[0], x.shape[1]
    if n == 0:
        return np.zeros((0, p.dimension))
    spectrum = scipy.fft.fft2(x, workers=1)
    plan = _plan(p.scales, p.orientations, p.lower_frequency, p.upper_frequency, size, p.margin)
    out = np.empty((n, p.scales, p.orientations, 2))
    for m, (grid, rows, bank, weights, gain) in enumerate(plan):
        sub = spectrum[:, rows][:, :, rows] if grid < size else spectrum
        resp = scipy.fft.ifft2(sub[:, None] * bank[None], workers=1)
        mag = np.abs(resp).reshape(n, p.orientations, -1)
        mag *= np.float32(gain)  # a grid-point inverse DFT is (grid / size)^2 of the full one
        mean = mag @ weights  # masked means as matrix-vector products (BLAS)
        var = np.maximum((mag * mag) @ weights - mean * mean, 0.0)
        out[:, m, :, 0], out[:, m, :, 1] = mean, np.sqrt(var)
    return out.reshape(n, -1)


def region_patches(image: np.ndarray, regions: list[Region], params: GaborParams | None = None) -> np.ndarray:
    """Resample each region into a ``patch_size`` square covering ``margin`` x its diameter.

    The image is a grey (H, W) array; each patch is sampled (bilinear, reflected borders) from the
    finest Gaussian-pyramid level that is no more than 2x finer than the patch.

    Returns
    -------
    ndarray, shape (n, patch_size, patch_size), float32
    """
    p = params or GaborParams()
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"expected a grey (H, W) image, got shape {image.shape}")
    size = p.patch_size
    out = np.empty((len(regions), size, size), np.float32)
    if not regions:
        return out
    step = np.array([2.0 * r.scale * p.margin / size for r in regions])  # image px per patch px
    if np.any(~np.isfinite(step)) or np.any(step <= 0):
        raise ValueError("every region needs a positive, finite scale")
    levels = np.clip(np.floor(np.log2(np.maximum(step, 1.0))).astype(int), 0, 8)
    pyramid = [image.astype(np.float32)]
    for _ in range(int(levels.max())):
        if min(pyramid[-1].shape) < 2:
            break
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    c = (size - 1) / 2.0
    for i, r in enumerate(regions):
        lv = min(int(levels[i]), len(pyramid) - 1)
        f = 2.0**lv
        k = step[i] / f
        # level-l pixel centres: x_l = (x + 0.5) / f - 0.5
        cx, cy = (r.center[0] + 0.5) / f - 0.5, (r.center[1] + 0.5) / f - 0.5
        A = np.array([[k, 0.0, cx - k * c], [0.0, k, cy - k * c]])
        out[i] = cv2.warpAffine(
            pyramid[lv],
            A,
            (size, size),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REFLECT_101,
        )
    return out


def describe(image: np.ndarray, regions: list[Region], params: GaborParams | None = None) -> np.ndarray:
    """Gabor features (n, 48) of the regions of a grey image (see :func:`describe_patches`)."""
    return describe_patches(region_patches(image, regions, params), params)


def fit_alphas(reference: np.ndarray, min_fraction: float = 1e-6) -> np.ndarray:
    """The alphas of the distance: per-component standard deviations over a reference set.

    Parameters
    ----------
    reference : ndarray, shape (n, d)
        Feature vectors of a reference set (at least 2).
    min_fraction : float
        A component with (nearly) no spread over the reference set would divide by zero; its
        alpha is raised to this fraction of the largest alpha.

    Returns
    -------
    ndarray, shape (d,), float64
    """
    ref = np.asarray(reference, np.float64)
    if ref.ndim != 2:
        raise ValueError(f"reference set must be a (n, d) matrix, got shape {ref.shape}")
    if ref.shape[0] < 2:
        raise ValueError(f"reference set needs at least 2 feature vectors for alphas, got {ref.shape[0]}")
    if not np.all(np.isfinite(ref)):
        raise ValueError("reference set contains NaN or infinite values")
    alphas = ref.std(axis=0)
    top = float(alphas.max())
    if top <= 0:
        raise ValueError("reference set has no spread: all its feature vectors are equal")
    return np.maximum(alphas, min_fraction * top)


def _check_alphas(alphas: np.ndarray, d: int) -> np.ndarray:
    a = np.asarray(alphas, np.float64)
    if a.shape != (d,):
        raise ValueError(f"alphas must have shape ({d},), got {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError("alphas must be positive and finite")
    return a


def gabor_distance(a: np.ndarray, b: np.ndarray, alphas: np.ndarray) -> np.ndarray:
    """Seed 000's normalized distance between every row of ``a`` (n, d) and of ``b`` (m, d): (n, m).

    A 1-D ``a`` or ``b`` is one row; the result keeps two dimensions.
    """
    a2, b2 = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
    if a2.ndim != 2 or b2.ndim != 2 or a2.shape[1] != b2.shape[1]:
        raise ValueError(f"feature matrices must be (n, d) and (m, d), got {a2.shape} and {b2.shape}")
    al = _check_alphas(alphas, a2.shape[1])
    if not len(a2) or not len(b2):
        return np.zeros((len(a2), len(b2)))
    return cdist(a2 / al, b2 / al, metric="cityblock")


def alphas_to_bytes(alphas: np.ndarray) -> bytes:
    """Alphas as ``.npy`` bytes (no pickle), for the map file."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(alphas, np.float64), allow_pickle=False)
    return buf.getvalue()


def alphas_from_bytes(data: bytes) -> np.ndarray:
    """Alphas back from :func:`alphas_to_bytes` (pickled content is refused)."""
    a = np.load(io.BytesIO(data), allow_pickle=False)
    if a.ndim != 1:
        raise ValueError(f"stored alphas must be one-dimensional, got shape {a.shape}")
    return _check_alphas(a, a.shape[0])
