"""Pinhole camera model.

Camera frame convention (OpenCV): x right, y down, z forward (optical axis).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """An undistorted pinhole camera.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels (pixel centres at integer coordinates).
    width, height : int
        Image size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> PinholeCamera:
        """Square-pixel camera with the given horizontal field of view and a centred principal point."""
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points (n, 3) to pixels (n, 2); also return their depth (n,)."""
        p = np.atleast_2d(np.asarray(points_camera, dtype=float))
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)
        return uv, z

    def backproject(self, uv: np.ndarray, depth: np.ndarray | float) -> np.ndarray:
        """Camera-frame points (n, 3) of pixels (n, 2) at the given depth (z along the optical axis)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        z = np.broadcast_to(np.asarray(depth, dtype=float), (uv.shape[0],))
        x = (uv[:, 0] - self.cx) / self.fx * z
        y = (uv[:, 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=1)

    def contains(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of pixels (n, 2) inside the image, ``margin`` pixels from its border."""
        uv = np.atleast_2d(uv)
        return (
            (uv[:, 0] >= margin)
            & (uv[:, 1] >= margin)
            & (uv[:, 0] <= self.width - 1 - margin)
            & (uv[:, 1] <= self.height - 1 - margin)
        )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PinholeCamera:
        return cls(
            fx=float(d["fx"]),
            fy=float(d["fy"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            width=int(d["width"]),
            height=int(d["height"]),
        )
