"""The data types the stages pass on and the map file stores, defined once: the stages import them
from here, never from each other.

- :class:`Keyframe`: a keyframe of the run (front end);
- :class:`KeyframeObservation`: what the front end saw in a keyframe, read by loop closing;
- :class:`LoopHypothesis`: one keyframe's best loop candidate and its verdict (loop closing);
- :class:`Factor`: a factor of the pose graph, with the hypothesis it comes from (back end);
- :class:`WallLineFactor`, :class:`WallPlaneFactor`: the optional wall factors;
- :class:`MapData`: one run's whole map as :mod:`slam.map.store` writes and reads it.

Arrays in the map file are ``.npy`` bytes (:func:`to_npy`, :func:`from_npy`), never pickles.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np

from geometry.camera import PinholeCamera
from geometry.wall_planes import Plane
from geometry.walls import WallModel
from landmarks import Landmark, Patch, Region
from landmarks.index import IndexParams
from slam.errors import MapFileError  # noqa: F401 (re-exported)


def to_npy(a: np.ndarray | None) -> bytes | None:
    if a is None:
        return None
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)
    return buf.getvalue()


def from_npy(b: bytes | None) -> np.ndarray | None:
    if b is None:
        return None
    return np.load(io.BytesIO(b), allow_pickle=False)


@dataclass
class Keyframe:
    """A keyframe of the run (its image is not kept)."""

    id: int
    frame_index: int
    timestamp: float
    odometry_pose: np.ndarray
    gt_pose: np.ndarray | None
    path_length: float
    num_regions: int = 0
    segments: np.ndarray | None = None  # (m, 2, 2) LSD segments when wall lines are on
    planes: list[Plane] | None = None  # vertical planes of the depth image when walls come from depth


@dataclass
class KeyframeObservation:
    """What the front end saw in a keyframe: its salient regions, normalized patches and their
    descriptors (flat patches and in-image twins dropped), with the image they were found in."""

    keyframe: Keyframe
    image: np.ndarray
    regions: list[Region]
    patches: list[Patch]
    descriptors: np.ndarray


@dataclass
class LoopHypothesis:
    """One query keyframe's best loop candidate and what became of it.

    ``relative_pose`` is ``match_T_query`` (4x4) and ``covariance`` its 6x6 covariance in gtsam's
    Pose3 tangent order (rotation, translation), both set when the geometry was solved.
    """

    query: int
    match: int
    num_tentative: int
    num_verified_landmarks: int = 0
    num_points: int = 0
    num_inliers: int = 0
    rmse_px: float = float("nan")
    score: float = 0.0
    accepted: bool = False
    reason: str = ""
    relative_pose: np.ndarray | None = None
    covariance: np.ndarray | None = None
    landmark_ids: list[int] = field(default_factory=list)
    look_alike: bool = False  # verified, but at a different place: its landmarks repeat


@dataclass
class Factor:
    """A factor as stored in the map file.

    ``measurement`` is a 4x4 pose (prior: ``world_T_camera``; between: ``a_T_b``) and ``covariance``
    6x6 in gtsam's Pose3 tangent order (rotation, translation).
    """

    kind: str  # "prior" | "odometry" | "loop" | "relocalization" (a loop closure to another session)
    keys: tuple[int, ...]
    measurement: np.ndarray
    covariance: np.ndarray
    robust: str = "none"
    active: bool = True
    chi2: float = float("nan")
    hypothesis: int | None = None  # loop factors: the index of the LoopHypothesis they come from


@dataclass
class WallLineFactor:
    """A wall-line factor as stored: :func:`slam.walls.line_factors.wall_line_factor` on the pose of
    keyframe ``keyframe``, tying the image ``segment`` to the visible part of a model line."""

    keyframe: int
    line: int  # into the run's model lines: model_lines(walls, slam.walls.stage.run_doors(walls, metadata))
    points3d: np.ndarray  # (2, 3) world, metres: the end points the factor projects
    segment: np.ndarray  # (2, 2) pixels
    sigma_px: float
    huber_px: float | None  # None: Gaussian
    residual_px: float = float("nan")  # at association, from the tracked pose
    chi2: float = float("nan")  # after optimization: squared end-point distances over sigma^2


@dataclass
class WallPlaneFactor:
    """A wall-plane factor as stored: ``gtsam.OrientedPlane3Factor`` between the pose of keyframe
    ``keyframe`` and wall ``wall`` (:func:`slam.walls.planes.plane_factor`)."""

    keyframe: int
    wall: int  # index into MapData.wall_planes
    plane: np.ndarray  # (4,) the keyframe's measured plane (n, d), camera frame
    sigmas: np.ndarray  # (3,) normal (2, radians) and offset (metres)
    chi2: float = float("nan")  # after optimization


@dataclass
class MapData:
    """Everything a map file holds, in memory."""

    source: str
    camera: PinholeCamera
    config: dict
    keyframes: list[Keyframe] = field(default_factory=list)
    optimized_poses: list[np.ndarray] | None = None
    landmarks: list[Landmark] = field(default_factory=list)
    walls: WallModel | None = None
    factors: list[Factor] = field(default_factory=list)
    wall_line_factors: list[WallLineFactor] = field(default_factory=list)
    wall_planes: list[np.ndarray] = field(default_factory=list)  # walls from depth, optimized (n, d)
    wall_plane_factors: list[WallPlaneFactor] = field(default_factory=list)
    hypotheses: list[LoopHypothesis] = field(default_factory=list)
    loops_in_graph: list[bool] = field(default_factory=list)  # per hypothesis: kept by the gate
    summary: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    descriptor_alphas: np.ndarray | None = None  # seed 000's Gabor distance scales
    trifocal_rejections: list[dict] = field(default_factory=list)
    # the location database's index parameters (IndexParams.to_dict()); the front end's are the defaults
    location_index: dict = field(default_factory=lambda: IndexParams().to_dict())
    # per session, in keyframe order: {"source", "first_keyframe", "keyframes", ...}; empty: one
    sessions: list[dict] = field(default_factory=list)

    def session_of(self, keyframe: int) -> int:
        """The session (0-based) a keyframe belongs to."""
        for i, s in enumerate(self.sessions):
            if s["first_keyframe"] <= keyframe < s["first_keyframe"] + s["keyframes"]:
                return i
        return 0
