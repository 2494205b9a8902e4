"""Vertical wall planes from a depth image: back-projection, Open3D RANSAC, weighted refit, merging.

Pure geometry (numpy and Open3D, no gtsam, no I/O).  Planes are ``(n, d)`` with a unit normal
``n`` and ``n . x + d = 0`` for the points ``x`` on them, the convention of
``gtsam.OrientedPlane3`` (Trevor, Rogers and Christensen, *Planar surface SLAM with 3D and 2D
sensors*, ICRA 2012; Kaess, *Simultaneous localization and mapping with infinite planes*, ICRA
2015).  A plane seen by a camera is oriented so that the camera lies on the side its normal
points to (``d > 0`` in the camera frame): the two walls of a corridor then have opposite
normals, and a wall keeps its orientation whichever pose sees it.

The segmentation is the usual sequential RANSAC (Fischler and Bolles 1981) of Open3D's
``PointCloud.segment_plane``: the largest plane is found, its inliers removed and the search
repeated; floors and ceilings are removed as well but only vertical planes (normal nearly
perpendicular to gravity) are returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.camera import PinholeCamera

#: Up in the OpenCV camera frame (x right, y down, z forward) of a level camera: gravity is +y.
CAMERA_UP = (0.0, -1.0, 0.0)


@dataclass(frozen=True)
class PlaneParams:
    """Settings of :func:`segment_planes`.

    Attributes
    ----------
    stride : int
        Every ``stride``-th pixel in both directions is back-projected (4: one in 16).  A wall
        holds thousands of pixels, so thinning them costs the fit little accuracy and the
        segmentation much time (docs/results/wall_planes.md).
    min_depth_m, max_depth_m : float
        Depths outside this range are ignored (0 or NaN are "no measurement" anyway).
    distance_threshold_m : float
        Open3D's RANSAC inlier distance.
    ransac_iterations : int
        RANSAC samples per plane.
    max_planes : int
        Planes searched for (vertical or not) before stopping.
    min_inliers : int
        A plane needs this many back-projected points; the search stops at the first that has
        fewer.
    min_inlier_fraction : float
        ... and this fraction of all the frame's valid points.
    max_tilt_deg : float
        A plane is vertical when its normal is within this angle of the horizontal.
    depth_sigma_fraction, depth_sigma_floor_m : float
        The depth noise assumed for the refit: ``sigma(z) = max(floor, fraction * z)`` (an RGB-D
        sensor's noise grows with range); points are weighted by ``1 / sigma^2`` and kept
        within ``refit_sigmas`` of the refitted plane.
    refit_sigmas : float
        Inlier bound of the refit, in ``sigma(z)``.
    seed : int
        Seed of Open3D's random generator: the same depth image gives the same planes.
    """

    stride: int = 4
    min_depth_m: float = 0.2
    max_depth_m: float = 8.0
    distance_threshold_m: float = 0.05
    ransac_iterations: int = 500
    max_planes: int = 6
    min_inliers: int = 150
    min_inlier_fraction: float = 0.03
    max_tilt_deg: float = 5.0
    depth_sigma_fraction: float = 0.01
    depth_sigma_floor_m: float = 0.005
    refit_sigmas: float = 3.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.stride < 1 or self.ransac_iterations < 1 or self.max_planes < 1 or self.min_inliers < 3:
            raise ValueError("stride, ransac_iterations, max_planes must be >= 1 and min_inliers >= 3")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError(
                f"need 0 < min_depth_m < max_depth_m, got {self.min_depth_m}, {self.max_depth_m}"
            )
        if not (self.distance_threshold_m > 0 and self.depth_sigma_floor_m > 0 and self.refit_sigmas > 0):
            raise ValueError("distance_threshold_m, depth_sigma_floor_m and refit_sigmas must be positive")


@dataclass
class Plane:
    """A plane ``normal . x + d = 0`` fitted to depth points, in the frame they were given in.

    Attributes
    ----------
    normal : ndarray, shape (3,)
        Unit normal, towards the camera that saw it.
    d : float
        Offset; the camera's signed distance to the plane when in its frame.
    inliers : int
        Back-projected points supporting it.
    rms_m : float
        Weighted RMS distance of the inliers to the plane.
    sigmas : ndarray, shape (3,)
        Standard deviations of the fit in ``gtsam.OrientedPlane3``'s error coordinates: the
        normal's two tangent directions (radians, isotropic: the larger of the two) and the
        offset (metres), from the inliers' spread and ``sigma(z)``, assuming independent points.
    centroid : ndarray, shape (3,)
        Weighted mean of the inliers (where the plane was seen).
    """

    normal: np.ndarray
    d: float
    inliers: int
    rms_m: float
    sigmas: np.ndarray
    centroid: np.ndarray

    @property
    def coefficients(self) -> np.ndarray:
        """``(nx, ny, nz, d)``, as ``gtsam.OrientedPlane3`` takes them."""
        return np.r_[self.normal, self.d]


def depth_to_points(
    depth: np.ndarray, camera: PinholeCamera, params: PlaneParams = PlaneParams()
) -> np.ndarray:
    """Back-project a depth image (metres along z) into camera-frame points, shape (n, 3).

    Every ``params.stride``-th pixel; pixels without depth (0, NaN) or outside
    ``[min_depth_m, max_depth_m]`` are left out.
    """
    depth = np.asarray(depth, dtype=float)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(
            f"depth image must be {camera.height}x{camera.width} (the camera's), got {depth.shape}"
        )
    s = params.stride
    v, u = np.mgrid[0 : camera.height : s, 0 : camera.width : s]
    z = depth[::s, ::s]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(z) & (z >= params.min_depth_m) & (z <= params.max_depth_m)
    return camera.backproject(np.c_[u[ok], v[ok]], z[ok])


def fit_plane(points: np.ndarray, params: PlaneParams = PlaneParams()) -> Plane:
    """Weighted least-squares plane through camera-frame points (weights ``1 / sigma(z)^2``).

    The normal is the eigenvector of the smallest eigenvalue of the weighted scatter matrix;
    it is oriented towards the origin (the camera).  ``sigmas`` come from the Gauss-Newton
    information of the point-to-plane residuals, ``J = [x . b1, x . b2, 1] / sigma``, with
    ``b1, b2`` spanning the plane's tangent directions.
    """
    x = np.asarray(points, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 3:
        raise ValueError(f"need at least 3 points of shape (n, 3), got {x.shape}")
    sigma = np.maximum(params.depth_sigma_floor_m, params.depth_sigma_fraction * np.abs(x[:, 2]))
    w = 1.0 / sigma**2
    c = (w[:, None] * x).sum(axis=0) / w.sum()
    y = x - c
    _, vecs = np.linalg.eigh((w[:, None] * y).T @ y)
    n = vecs[:, 0]
    d = -float(n @ c)
    if d < 0:
        n, d = -n, -d
    r = x @ n + d
    rms = float(np.sqrt((w * r**2).sum() / w.sum()))
    b1, b2 = vecs[:, 1], vecs[:, 2]
    J = np.c_[x @ b1, x @ b2, np.ones(len(x))] / sigma[:, None]
    cov = np.linalg.inv(J.T @ J)
    s_n = float(np.sqrt(np.linalg.eigvalsh(cov[:2, :2]).max()))
    return Plane(n, d, len(x), rms, np.array([s_n, s_n, np.sqrt(cov[2, 2])]), c)


def segment_planes(
    depth: np.ndarray,
    camera: PinholeCamera,
    params: PlaneParams = PlaneParams(),
    up: tuple[float, float, float] | np.ndarray = CAMERA_UP,
) -> list[Plane]:
    """The vertical planes of one depth image, in the camera frame, largest first.

    Parameters
    ----------
    depth : ndarray, shape (H, W)
        Metres along the optical axis (0 or NaN where unknown).
    camera : PinholeCamera
        Its intrinsics.
    params : PlaneParams
    up : array-like, shape (3,)
        The up direction in the camera frame (default: a level camera, ``-y``).

    Returns
    -------
    list of Plane
        Vertical planes (normal within ``max_tilt_deg`` of horizontal), each refitted on its
        inliers (:func:`fit_plane`).
    """
    import open3d as o3d  # heavy import, only when planes are wanted

    up = np.asarray(up, dtype=float)
    if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
        raise ValueError(f"up must be a non-zero 3-vector, got {up}")
    up = up / np.linalg.norm(up)
    points = depth_to_points(depth, camera, params)
    need = max(params.min_inliers, int(params.min_inlier_fraction * len(points)))
    o3d.utility.random.seed(params.seed)
    planes: list[Plane] = []
    rest = points
    for _ in range(params.max_planes):
        if len(rest) < need:
            break
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest))
        _, idx = cloud.segment_plane(params.distance_threshold_m, 3, params.ransac_iterations)
        if len(idx) < need:
            break
        inl = np.zeros(len(rest), bool)
        inl[np.asarray(idx)] = True
        plane = fit_plane(rest[inl], params)
        # Refit with the range-dependent noise: RANSAC's fixed threshold keeps too few far points
        # and, near the intersection with another surface, a strip of that one.
        sigma = np.maximum(params.depth_sigma_floor_m, params.depth_sigma_fraction * rest[:, 2])
        near = np.abs(rest @ plane.normal + plane.d) <= params.refit_sigmas * sigma
        if near.sum() >= need:
            plane = fit_plane(rest[near], params)
            inl = near
        rest = rest[~inl]
        if abs(float(plane.normal @ up)) <= np.sin(np.radians(params.max_tilt_deg)):
            planes.append(plane)
    return planes


def plane_to_world(plane: np.ndarray, world_T_camera: np.ndarray) -> np.ndarray:
    """``(n, d)`` of a camera-frame plane in the world frame: ``n_w = R n``, ``d_w = d - n_w . t``."""
    p = np.asarray(plane, dtype=float)
    R, t = world_T_camera[:3, :3], world_T_camera[:3, 3]
    n = R @ p[:3]
    return np.r_[n, p[3] - n @ t]


def plane_to_camera(plane: np.ndarray, world_T_camera: np.ndarray) -> np.ndarray:
    """``(n, d)`` of a world plane in the camera frame (``gtsam.OrientedPlane3.transform``)."""
    p = np.asarray(plane, dtype=float)
    R, t = world_T_camera[:3, :3], world_T_camera[:3, 3]
    return np.r_[R.T @ p[:3], p[3] + p[:3] @ t]


def plane_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Angle between the normals (degrees) and difference of the offsets (metres) of two planes."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    angle = float(np.degrees(np.arccos(np.clip(a[:3] @ b[:3], -1.0, 1.0))))
    return angle, float(abs(a[3] - b[3]))


def wall_planes(walls) -> np.ndarray:
    """World planes ``(n, d)`` of a :class:`geometry.walls.WallModel`'s walls, shape (k, 4).

    Normals point to the left of each wall's ``start -> end`` (the hallway's: into the corridor).
    """
    out = []
    for w in walls.walls:
        n = np.r_[w.normal, 0.0]
        out.append(np.r_[n, -n[:2] @ np.asarray(w.start, dtype=float)])
    return np.array(out).reshape(-1, 4)


def merge_planes(
    planes: np.ndarray,
    weights: np.ndarray | None = None,
    max_angle_deg: float = 5.0,
    max_offset_m: float = 0.15,
) -> tuple[np.ndarray, np.ndarray]:
    """Group world planes into walls: greedily, heaviest first, by normal angle and offset.

    Parameters
    ----------
    planes : ndarray, shape (k, 4)
        ``(n, d)`` in one (world) frame.
    weights : ndarray, shape (k,), optional
        E.g. inlier counts; the heaviest plane seeds each wall, and the wall is the weighted
        mean of its members (normal renormalized).
    max_angle_deg, max_offset_m : float
        A plane joins a wall within both bounds of it.

    Returns
    -------
    walls : ndarray, shape (m, 4)
    labels : ndarray of int, shape (k,)
        The wall of each plane.
    """
    p = np.asarray(planes, dtype=float).reshape(-1, 4)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=float)
    labels = np.full(len(p), -1)
    walls = []
    for i in np.argsort(-w, kind="stable"):
        if labels[i] >= 0:
            continue
        free = np.flatnonzero(labels < 0)
        angle = np.degrees(np.arccos(np.clip(p[free, :3] @ p[i, :3], -1, 1)))
        member = free[(angle <= max_angle_deg) & (np.abs(p[free, 3] - p[i, 3]) <= max_offset_m)]
        labels[member] = len(walls)
        m = (w[member, None] * p[member]).sum(axis=0) / w[member].sum()
        norm = np.linalg.norm(m[:3])
        walls.append(np.r_[m[:3] / norm, m[3] / norm])
    return np.array(walls).reshape(-1, 4), labels
