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


@dataclass
class Sequence:
    """A camera sequence with what is known about it.

    ``frames`` is a callable so that long sequences are produced (rendered or read) lazily.
    """

    name: str
    source: str  # how to get it again, e.g. "synthetic:hallway?seed=0"
    camera: PinholeCamera
    num_frames: int
    frames: Callable[[], Iterator[Frame]]
    wall_model: WallModel | None = None
    metadata: dict = field(default_factory=dict)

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
        {**sequence.metadata, "depth_noise_fraction": fraction},
    )  # fmt: skip
