"""Frames and sequences: what the front end consumes."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from geometry.camera import PinholeCamera
from geometry.walls import WallModel


@dataclass
class Frame:
    """One camera frame.

    Poses are 4x4 ``world_T_camera`` matrices (camera frame: x right, y down, z forward).
    """

    index: int
    timestamp: float
    image: np.ndarray  # (H, W) uint8 grey
    camera: PinholeCamera
    depth: np.ndarray | None = None  # (H, W) float32 metres along z, if the sensor has it
    odometry_pose: np.ndarray | None = None  # integrated odometry, drifts
    gt_pose: np.ndarray | None = None  # ground truth, for evaluation only


@dataclass(frozen=True)
class StereoRig:
    """The second camera of a stereo pair, as a reader describes it (``--odometry stereo``).

    The frames' images are the left camera's, undistorted to ``Frame.camera``; the right
    camera's images are read on demand (:attr:`right_image`), only by stereo odometry, so that
    other runs do not pay for them.  Rectification (``cv2.stereoRectify``) is computed from these
    fields by :func:`geometry.stereo.rectify`; it rotates the left camera, and stereo odometry
    turns its poses back into the frames' (unrectified) camera.

    Attributes
    ----------
    left_K, left_distortion : np.ndarray, tuple of float
        The left camera's intrinsics and OpenCV distortion as calibrated (before undistortion).
    right_K, right_distortion : np.ndarray, tuple of float
        The right camera's.
    left_T_right : np.ndarray
        4x4 pose of the right camera in the left camera's frame (EuRoC: ``inv(T_BS0) @ T_BS1``).
    size : tuple of int
        ``(width, height)`` of both cameras' images.
    right_image : Callable[[Frame], np.ndarray | None]
        The right camera's grey image taken with a frame (as read: distorted, not rectified), or
        ``None`` when it is missing or unreadable (a warning names the file).
    rectified : bool
        The images are a rectified pair already (KITTI): no rectification, no undistortion.
    source : str
        Where the second camera is (for messages), e.g. ``.../mav0/cam1``.
    """

    left_K: np.ndarray
    left_distortion: tuple[float, ...]
    right_K: np.ndarray
    right_distortion: tuple[float, ...]
    left_T_right: np.ndarray
    size: tuple[int, int]
    right_image: Callable[[Frame], np.ndarray | None]
    rectified: bool = False
    source: str = ""

    @property
    def baseline(self) -> float:
        """Distance between the two optical centres (metres)."""
        return float(np.linalg.norm(self.left_T_right[:3, 3]))


@dataclass
class Sequence:
    """A camera sequence with what is known about it.

    ``frames`` is a callable so that long sequences are produced (rendered or read) lazily.
    ``stereo``, for a reader whose sequence has a second camera (EuRoC ``cam1``, KITTI
    ``image_1``; ``metadata["second_camera"]`` says which), builds its :class:`StereoRig`: a
    callable, so that its calibration and image listing are read only when stereo odometry runs.
    """

    name: str
    source: str  # how to get it again, e.g. "synthetic:hallway?seed=0"
    camera: PinholeCamera
    num_frames: int
    frames: Callable[[], Iterator[Frame]]
    wall_model: WallModel | None = None
    metadata: dict = field(default_factory=dict)
    stereo: Callable[[], StereoRig] | None = None

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def __len__(self) -> int:
        return self.num_frames


def with_depth_noise(sequence: Sequence, fraction: float = 0.01, seed: int = 0) -> Sequence:
    """The sequence with Gaussian depth noise of ``fraction`` of the range added to every frame.

    For evaluation on rendered sequences, whose depth is exact; frame ``i``'s noise is drawn from
    ``numpy.random.default_rng((seed, i))``, so a run is reproducible.
    """

    def frames():
        for f in sequence:
            if f.depth is not None:
                rng = np.random.default_rng((seed, f.index))
                depth = f.depth.astype(np.float32)
                f = replace(
                    f, depth=depth + (fraction * depth * rng.standard_normal(depth.shape)).astype(np.float32)
                )
            yield f

    return Sequence(
        sequence.name, sequence.source, sequence.camera, sequence.num_frames, frames, sequence.wall_model,
        {**sequence.metadata, "depth_noise_fraction": fraction}, sequence.stereo,
    )  # fmt: skip
