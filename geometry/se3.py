"""SE(3) helpers on 4x4 homogeneous matrices (``world_T_camera`` convention).

``a_T_b`` maps points from frame b into frame a: ``p_a = a_T_b @ p_b``.
"""

from __future__ import annotations

import numpy as np

#: Rotation taking a forward-looking camera frame (x right, y down, z forward) into a robot body
#: frame (x forward, y left, z up).
BODY_R_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 pose from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).ravel()
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform."""
    R = T[:3, :3]
    return make_pose(R.T, -R.T @ T[:3, 3])


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverses of a stack ``(..., n+1, n+1)`` of homogeneous rigid transforms (2D or 3D)."""
    n = T.shape[-1] - 1
    out = np.zeros_like(T)
    out[..., :n, :n] = np.swapaxes(T[..., :n, :n], -1, -2)
    out[..., :n, n] = -np.einsum("...ji,...j->...i", T[..., :n, :n], T[..., :n, n])
    out[..., n, n] = 1.0
    return out


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a_T_b`` from two poses in a common frame: ``inv(w_T_a) @ w_T_b``."""
    return invert(a) @ b


def rot_z(yaw: float) -> np.ndarray:
    """Rotation about the z axis by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """Pose of a robot body moving on the floor (z up), heading ``yaw`` from the x axis."""
    return make_pose(rot_z(yaw), [x, y, z])


def body_T_camera(height: float, forward: float = 0.0) -> np.ndarray:
    """Mounting of a forward-looking camera ``height`` metres above the body origin."""
    return make_pose(BODY_R_CAMERA, [forward, 0.0, height])


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix in radians, in [0, pi]."""
    c = np.clip((np.trace(R[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.arccos(c))


def pose_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (same unit as the poses) and rotation (degrees) between two poses."""
    d = relative(a, b)
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(rotation_angle(d[:3, :3])))


def chart_coordinates(T: np.ndarray) -> np.ndarray:
    """gtsam's local coordinates at the identity (its log maps) of rigid motions ``T`` (k, 3, 3)
    or (k, 4, 4).

    The residual a ``BetweenFactor`` whitens, ``Local(measured, a^-1 b)``, is this of
    ``measured^-1 a^-1 b``: ``Pose2::Logmap`` ``(v, w)`` in 2D, ``Pose3::Logmap`` ``(omega, u)``
    in 3D, the rotation and the translation with the left Jacobian taken out (``t = V u``).
    Vectorized so that a residual per edge of a 20,000-edge graph costs one pass of numpy.
    """
    T = np.asarray(T, float)
    if T.shape[-1] == 3:  # Pose2's log map: t = V(w) v with V = [[s, c - 1], [1 - c, s]] / w
        w = np.arctan2(T[:, 1, 0], T[:, 0, 0])
        s, c1 = T[:, 1, 0], 1.0 - T[:, 0, 0]
        turning = np.abs(w) >= 1e-10
        k = np.where(turning, w / np.where(turning, s * s + c1 * c1, 1.0), 1.0)
        x, y = T[:, 0, 2], T[:, 1, 2]
        vx = np.where(turning, k * (s * x + c1 * y), x)
        vy = np.where(turning, k * (s * y - c1 * x), y)
        return np.stack([vx, vy, w], axis=1)
    R, t = T[:, :3, :3], T[:, :3, 3]
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    skew = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.sin(angle)
    small = angle < 1e-6
    scale = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.where(small, 1.0, sin)))
    omega = scale[:, None] * skew
    near_pi = np.pi - angle < 1e-4  # the skew part vanishes: the axis from the column of R + I
    for k in np.flatnonzero(near_pi):
        M = R[k] + np.eye(3)
        c = int(np.argmax((M**2).sum(axis=0)))
        axis = M[:, c] / np.linalg.norm(M[:, c])
        omega[k] = angle[k] * (axis if axis @ skew[k] >= 0 else -axis)  # the sign gtsam takes
    # u = t - 1/2 [w] t + (1 - (a/2) cot(a/2)) / a^2 [w]^2 t, as gtsam's Pose3::Logmap
    wt = np.cross(omega, t)
    wwt = np.cross(omega, wt)
    big = angle > 1e-10
    safe = np.where(big, angle, 1.0)
    coefficient = np.where(big, (1.0 - (safe / 2.0) / np.tan(safe / 2.0)) / safe**2, 1.0 / 12.0)
    u = t - 0.5 * wt + coefficient[:, None] * wwt
    return np.concatenate([omega, u], axis=1)
