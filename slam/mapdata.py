"""The data types of a map file (:mod:`slam.mapstore` writes and reads them).

:class:`MapData` is one run's whole map as it is stored: keyframes, landmarks, walls, every factor
with its chi-square, loop hypotheses and the run's meta data.  Arrays in the file are ``.npy``
bytes (:func:`to_npy`, :func:`from_npy`), never pickles.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np

from geometry.camera import PinholeCamera
from geometry.walls import WallModel
from landmarks import Landmark
from landmarks.index import IndexParams
from slam.frontend import Keyframe
from slam.graph import Factor
from slam.loops import LoopHypothesis


class MapFileError(ValueError):
    """A map file that cannot be read; the message names the file and the problem."""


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
class WallLineFactor:
    """A wall-line factor as stored: :func:`slam.wall_factors.wall_line_factor` on the pose of
    keyframe ``keyframe``, tying the image ``segment`` to the visible part of a model line."""

    keyframe: int
    line: int  # into the run's model lines: model_lines(walls, slam.pipeline.run_doors(walls, metadata))
    points3d: np.ndarray  # (2, 3) world, metres: the end points the factor projects
    segment: np.ndarray  # (2, 2) pixels
    sigma_px: float
    huber_px: float | None  # None: Gaussian
    residual_px: float = float("nan")  # at association, from the tracked pose
    chi2: float = float("nan")  # after optimisation: squared end-point distances over sigma^2


@dataclass
class WallPlaneFactor:
    """A wall-plane factor as stored: ``gtsam.OrientedPlane3Factor`` between the pose of keyframe
    ``keyframe`` and wall ``wall`` (:func:`slam.wall_planes.plane_factor`)."""

    keyframe: int
    wall: int  # index into MapData.wall_planes
    plane: np.ndarray  # (4,) the keyframe's measured plane (n, d), camera frame
    sigmas: np.ndarray  # (3,) normal (2, radians) and offset (metres)
    chi2: float = float("nan")  # after optimisation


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
    wall_planes: list[np.ndarray] = field(default_factory=list)  # walls from depth, optimised (n, d)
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
