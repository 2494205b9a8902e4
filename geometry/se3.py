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
