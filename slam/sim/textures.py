"""Procedural textures of the rendered hallway: one panelled door, distinct posters, plain surfaces.

All drawing is in metres at ``tpm`` texels per metre; the textures are grey floats in [0, 1].
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter, gaussian_filter1d

DOOR_WIDTH, DOOR_HEIGHT = 0.92, 2.1  # metres, frame included


class _Canvas:
    """Drawing in metres on a grey canvas, supersampled 2x and averaged down for anti-aliasing."""

    def __init__(self, width_m: float, height_m: float, tpm: float, value: float) -> None:
        self.k = 2.0 * tpm
        self.shape = (round(height_m * tpm), round(width_m * tpm))
        self.img = np.full((2 * self.shape[0], 2 * self.shape[1]), value, np.float32)

    def _p(self, x: float, y: float) -> tuple[int, int]:
        return round(x * self.k), round(y * self.k)

    def rect(self, x0: float, y0: float, x1: float, y1: float, value: float, thickness: float = -1) -> None:
        t = -1 if thickness < 0 else max(1, round(thickness * self.k))
        cv2.rectangle(self.img, self._p(x0, y0), self._p(x1, y1), float(value), t, cv2.LINE_AA)

    def circle(self, x: float, y: float, r: float, value: float, thickness: float = -1) -> None:
        t = -1 if thickness < 0 else max(1, round(thickness * self.k))
        cv2.circle(self.img, self._p(x, y), max(1, round(r * self.k)), float(value), t, cv2.LINE_AA)

    def poly(self, pts: np.ndarray, value: float) -> None:
        pts = np.round(np.asarray(pts) * self.k).astype(np.int32)
        cv2.fillPoly(self.img, [pts], float(value), cv2.LINE_AA)

    def done(self) -> np.ndarray:
        out = cv2.resize(self.img, self.shape[::-1], interpolation=cv2.INTER_AREA)
        return np.clip(out, 0.0, 1.0).astype(np.float32)


def door_texture(tpm: float) -> np.ndarray:
    """The one door of the hallway (0.92 m x 2.1 m, row 0 at the top): frame, 4 panels, handle, kick plate."""
    W, H, fr = DOOR_WIDTH, DOOR_HEIGHT, 0.06
    c = _Canvas(W, H, tpm, 0.27)
    c.rect(fr - 0.012, fr - 0.012, W - fr + 0.012, H, 0.42)  # frame rebate
    c.rect(fr, fr, W - fr, H, 0.55)  # leaf
    grain = np.random.default_rng(1234).standard_normal(c.img.shape[1]).astype(np.float32)
    c.img += 0.015 * gaussian_filter1d(grain, 3.0)[None, :] * (c.img > 0.5)
    for x0 in (fr + 0.09, W / 2 + 0.045):
        for y0, y1 in ((0.2, 0.98), (1.24, 1.88)):
            x1 = x0 + (W - 2 * fr - 0.27) / 2
            c.rect(x0, y0, x1, y1, 0.34)  # shadowed bevel, top-left
            c.rect(x0 + 0.018, y0 + 0.018, x1, y1, 0.74)  # lit bevel, bottom-right
            c.rect(x0 + 0.018, y0 + 0.018, x1 - 0.018, y1 - 0.018, 0.5)  # recessed panel
    c.rect(fr + 0.03, H - 0.2, W - fr - 0.03, H - 0.02, 0.72)  # kick plate
    c.rect(fr + 0.03, H - 0.2, W - fr - 0.03, H - 0.02, 0.3, 0.006)
    for y in (0.3, 1.8):
        c.rect(fr - 0.02, y, fr + 0.005, y + 0.1, 0.15)  # hinges
    hx, hy = W - fr - 0.08, H - 1.0  # handle at 1 m
    c.rect(hx - 0.03, hy - 0.09, hx + 0.03, hy + 0.11, 0.78)  # back plate
    c.rect(hx - 0.03, hy - 0.09, hx + 0.03, hy + 0.11, 0.2, 0.005)
    c.circle(hx, hy, 0.024, 0.1)
    c.rect(hx - 0.15, hy - 0.013, hx, hy + 0.013, 0.9)  # lever
    c.rect(hx - 0.15, hy - 0.013, hx, hy + 0.013, 0.12, 0.005)
    c.circle(hx, hy + 0.065, 0.009, 0.05)  # keyhole
    c.rect(hx - 0.004, hy + 0.065, hx + 0.004, hy + 0.088, 0.05)
    return c.done()


def poster_texture(rng: np.random.Generator, width_m: float, height_m: float, tpm: float) -> np.ndarray:
    """A high-contrast procedural poster: blocks, discs, rings, polygons, stripes, checks, text marks."""
    W, H = width_m, height_m
    dark = bool(rng.random() < 0.4)
    bg = rng.uniform(0.05, 0.2) if dark else rng.uniform(0.82, 0.95)
    c = _Canvas(W, H, tpm, bg)

    def ink() -> float:
        return float(rng.uniform(0.75, 1.0) if dark else rng.uniform(0.0, 0.3)) if rng.random() < 0.7 else 0.5

    c.rect(0.015, 0.015, W - 0.015, H - 0.015, ink(), rng.uniform(0.006, 0.02))
    kinds = ["block", "disc", "ring", "poly", "stripes", "checks", "text", "text", "block", "poly"]
    for kind in rng.choice(kinds, size=int(rng.integers(10, 15))):
        w, h = rng.uniform(0.15, 0.45) * W, rng.uniform(0.12, 0.4) * H
        x, y = rng.uniform(0.05 * W, 0.95 * W - w), rng.uniform(0.05 * H, 0.95 * H - h)
        v = ink()
        if kind == "block":
            c.rect(x, y, x + w, y + h, v)
        elif kind in ("disc", "ring"):
            r = min(w, h) / 2
            c.circle(x + r, y + r, r, v, -1 if kind == "disc" else r * rng.uniform(0.2, 0.45))
        elif kind == "poly":
            n = int(rng.integers(3, 6))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            c.poly(np.stack([x + w / 2 * (1 + np.cos(ang)), y + h / 2 * (1 + np.sin(ang))], axis=1), v)
        elif kind == "stripes":
            n, vertical = int(rng.integers(3, 7)), rng.random() < 0.5
            for f0, f1 in ((i / n, (i + 0.5) / n) for i in range(n)):
                if vertical:
                    c.rect(x + f0 * w, y, x + f1 * w, y + h, v)
                else:
                    c.rect(x, y + f0 * h, x + w, y + f1 * h, v)
        elif kind == "checks":
            n = int(rng.integers(2, 5))
            for i, j in itertools.product(range(n), repeat=2):
                if (i + j) % 2 == 0:
                    c.rect(x + i * w / n, y + j * h / n, x + (i + 1) * w / n, y + (j + 1) * h / n, v)
        else:  # text-like marks: lines of word blocks
            size = rng.uniform(0.02, 0.04)
            for row in range(int(rng.integers(2, 5))):
                xx, yy = x, y + row * 1.7 * size
                while xx < x + w * 1.5 and yy + size < 0.97 * H:
                    word = rng.uniform(1.5, 5.0) * size
                    c.rect(xx, yy, min(xx + word, 0.97 * W), yy + size, v)
                    xx += word + 0.8 * size
    return c.done()


def plain_texture(
    rng: np.random.Generator, shape: tuple[int, int], base: float, low: float, fine: float, wrap: bool = False
) -> np.ndarray:
    """Smooth low-contrast surface: ``base`` + low-frequency shading (``low``) + fine grain (``fine``)."""
    rows, cols = shape
    if wrap:
        noise = gaussian_filter(rng.standard_normal(shape), 25.0, mode="wrap")
        grain = gaussian_filter(rng.standard_normal(shape), 0.8, mode="wrap")
    else:
        coarse = rng.standard_normal((rows // 80 + 3, cols // 80 + 3)).astype(np.float32)
        noise = cv2.resize(coarse, (cols, rows), interpolation=cv2.INTER_CUBIC)
        grain = cv2.GaussianBlur(rng.standard_normal(shape, dtype=np.float32), (0, 0), 0.8)
    noise = low * noise / max(float(noise.std()), 1e-9)
    grain = fine * grain / max(float(grain.std()), 1e-9)
    return (base + noise + grain).astype(np.float32)
