"""Wall-line factors: an observed image segment tied to a 3D line of the wall model.

The residual of the factor on a keyframe pose ``x`` (``world_T_camera``, ``Pose3``) is the signed
distance, in pixels, of each projected end point of the model line to the infinite image line
through the observed segment::

    r_k = l . pi(K, x^-1 P_k),   k = 1, 2,   l = (a, b, c) with a^2 + b^2 = 1

so two residuals per observation (the line's direction along itself is not observed; the end
points of a detected segment are not the model line's).  The Jacobian is analytic: gtsam's
``Pose3.transformTo`` gives the camera-frame point's derivative in the pose's tangent space, the
pinhole projection and the line's dot product are differentiated by hand (checked against
central differences in the tests).
"""

from __future__ import annotations

from functools import partial

import gtsam
import numpy as np


def image_line(segment: np.ndarray) -> np.ndarray:
    """Homogeneous line ``(a, b, c)``, ``a^2 + b^2 = 1``, through the two end points ``segment``
    (2, 2) in pixels."""
    p, q = np.asarray(segment, dtype=float).reshape(2, 2)
    if not np.isfinite([p, q]).all() or np.linalg.norm(q - p) < 1e-9:
        raise ValueError(f"an image segment needs two distinct finite end points, got {p} and {q}")
    line = np.cross([*p, 1.0], [*q, 1.0])
    return line / np.hypot(line[0], line[1])


def line_residuals(
    world_T_camera: gtsam.Pose3,
    K: np.ndarray,
    model_line: np.ndarray,
    line: np.ndarray,
    H: np.ndarray | None = None,
) -> np.ndarray:
    """Signed pixel distances (2,) of the projected end points of ``model_line`` (2, 3, world) to
    ``line``; with ``H`` (2, 6), also their Jacobian in the pose's tangent space (rotation first)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    r = np.empty(2)
    for k, P in enumerate(np.asarray(model_line, dtype=float)):
        D = np.zeros((3, 6), order="F")
        X, Y, Z = world_T_camera.transformTo(P, D)
        if Z <= 1e-6:
            raise ValueError(f"model line end point {P} is behind the camera (depth {Z:.3g} m)")
        u, v = fx * X / Z + cx, fy * Y / Z + cy
        r[k] = line[0] * u + line[1] * v + line[2]
        if H is not None:
            # d(u, v) / d(X, Y, Z) of the pinhole, then the line's gradient (a, b).
            J = np.array([[fx / Z, 0.0, -fx * X / Z**2], [0.0, fy / Z, -fy * Y / Z**2]])
            H[k] = line[:2] @ J @ D
    return r


def _error(
    K: np.ndarray, model_line: np.ndarray, line: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values,
    jacobians: list[np.ndarray] | None,
) -> np.ndarray:  # fmt: skip
    pose = values.atPose3(this.keys()[0])
    if jacobians is None:
        return line_residuals(pose, K, model_line, line)
    H = np.zeros((2, 6))
    r = line_residuals(pose, K, model_line, line, H)
    jacobians[0] = H
    return r


def wall_line_factor(
    key: int,
    K: np.ndarray,
    model_line: np.ndarray,
    segment: np.ndarray,
    sigma_px: float = 1.5,
    huber_px: float | None = 3.0,
) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` on pose ``key`` tying ``segment`` (2, 2 pixels) to ``model_line``.

    Parameters
    ----------
    key : the keyframe pose's gtsam key (``world_T_camera``).
    K : (3, 3) intrinsics of the (undistorted) image.
    model_line : (2, 3) end points of the wall model's line, world frame, metres.
    segment : (2, 2) end points of the detected image segment, pixels.
    sigma_px : standard deviation of each end-point distance (LSD segments: about a pixel).
    huber_px : Huber threshold in pixels, against wrong associations; None for a Gaussian.
    """
    noise: gtsam.noiseModel.Base = gtsam.noiseModel.Isotropic.Sigma(2, sigma_px)
    if huber_px is not None:
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(huber_px / sigma_px), noise
        )
    model_line = np.asarray(model_line, dtype=float).reshape(2, 3)
    error = partial(_error, np.asarray(K, dtype=float), model_line, image_line(segment))
    return gtsam.CustomFactor(noise, [key], error)
