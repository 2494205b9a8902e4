"""Multi-view triangulation (linear DLT, Hartley & Zisserman Sec. 12.2), vectorized over points."""

from __future__ import annotations

import numpy as np


def triangulate_points(
    projections: list[np.ndarray], points: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate m points seen in n views.

    Parameters
    ----------
    projections : list of ndarray, shape (3, 4)
        Camera matrices ``K [R | t]`` of the n views.
    points : list of ndarray, shape (m, 2)
        Pixel coordinates of the same m points in each view.

    Returns
    -------
    X : ndarray, shape (m, 3)
        Triangulated points (NaN where the solution is at infinity).
    errors : ndarray, shape (m, n)
        Reprojection error of each point in each view, pixels (inf behind a camera).
    """
    P = np.stack(projections)  # (n, 3, 4)
    x = np.stack(points, axis=1)  # (m, n, 2)
    rows_u = x[..., 0:1] * P[None, :, 2, :] - P[None, :, 0, :]  # (m, n, 4)
    rows_v = x[..., 1:2] * P[None, :, 2, :] - P[None, :, 1, :]
    A = np.concatenate([rows_u, rows_v], axis=1)  # (m, 2n, 4)
    _, _, vt = np.linalg.svd(A)
    Xh = vt[:, -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = Xh[:, :3] / Xh[:, 3:4]
    X[~np.isfinite(X).all(axis=1)] = np.nan
    proj = np.einsum("nij,mj->mni", P, np.c_[X, np.ones(len(X))])  # (m, n, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = proj[..., :2] / proj[..., 2:3]
        errors = np.linalg.norm(uv - x, axis=2)
    errors[~(proj[..., 2] > 0)] = np.inf
    errors[~np.isfinite(errors)] = np.inf
    return X, errors


def projection_matrix(K: np.ndarray, world_T_camera: np.ndarray) -> np.ndarray:
    """``K [R | t]`` of a camera at ``world_T_camera`` (maps world points to pixels)."""
    R = world_T_camera[:3, :3]
    t = world_T_camera[:3, 3]
    return K @ np.c_[R.T, -R.T @ t]
