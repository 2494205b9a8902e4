"""What every reader shares: the frames a reader lists (:class:`FrameRecord`), the lazily read
sequence of image files that skips unreadable frames, the ``PATH?key=value`` options and the
source string recorded in the map; and, imported here so that ``from slam.io.common import X``
serves every reader, the trajectories and numeric tables of :mod:`slam.io.tables`, the images of
:mod:`slam.io.images` and the calibrations of :mod:`slam.io.calibration`.

Reliability policy (``docs/formats.md``): a problem with the whole sequence (no frames, no
calibration, a malformed line in a timestamp or trajectory file, timestamps out of order) raises
:class:`SequenceError` naming the file and the line, and the command stops with status 2 before
anything is written; a problem with one frame (missing or corrupt image, no ground-truth or
odometry pose within the association window) skips that frame with a warning on the
``slam.io`` logger naming the file, and the run goes on.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

# before cv2 is loaded: slam.io.images sets OpenCV's bound on a decoded image
from slam.io.images import (
    CUT_SHORT,
    IMAGE_SUFFIXES,
    MAX_IMAGE_PIXELS,
    MAX_IMAGE_SIDE,
    check_image_header,
    declared_image_size,
    decode_image,
    image_size,
    jpeg_cut_short,
    read_image,
    to_grey,
)

# isort: split
import cv2
import numpy as np

from slam.errors import SequenceError
from slam.io.calibration import (
    CALIBRATION_NAMES,
    DISTORTION_COUNTS,
    Calibration,
    Undistorter,
    brief,
    checked_calibration,
    find_calibration,
    read_calibration,
    read_text_file,
    read_yaml,
    text_line_of,
    yaml_matrix,
)
from slam.io.sequence import Frame, Sequence
from slam.io.tables import (
    MAX_ASSOCIATION_DT,
    Trajectory,
    associate,
    check_increasing,
    check_quaternions,
    pose_from_tum,
    poses_at,
    poses_from_tum,
    read_numeric_rows,
    read_numeric_table,
    read_tum_trajectory,
)

__all__ = [
    "CALIBRATION_NAMES",
    "CUT_SHORT",
    "DISTORTION_COUNTS",
    "IMAGE_SUFFIXES",
    "MAX_ASSOCIATION_DT",
    "MAX_IMAGE_PIXELS",
    "MAX_IMAGE_SIDE",
    "Calibration",
    "FrameRecord",
    "SequenceError",
    "Trajectory",
    "Undistorter",
    "associate",
    "brief",
    "check_image_header",
    "check_increasing",
    "check_quaternions",
    "checked_calibration",
    "declared_image_size",
    "decode_image",
    "find_calibration",
    "first_size",
    "image_sequence",
    "image_size",
    "jpeg_cut_short",
    "log",
    "parse_options",
    "pose_from_tum",
    "poses_at",
    "poses_from_tum",
    "read_calibration",
    "read_image",
    "read_numeric_rows",
    "read_numeric_table",
    "read_text_file",
    "read_tum_trajectory",
    "read_yaml",
    "spec_source",
    "text_line_of",
    "to_grey",
    "yaml_matrix",
]

log = logging.getLogger("slam.io")


@dataclass
class FrameRecord:
    """One frame as listed by a reader, before its image is read."""

    index: int
    timestamp: float
    image: Path | Callable[[], np.ndarray | None]
    gt_pose: np.ndarray | None = None
    odometry_pose: np.ndarray | None = None
    depth: Path | None = None
    depth_scale: float = 1.0  # depth image value per metre (TUM: 5000)


def first_size(records: list[FrameRecord], where: Path) -> tuple[int, int]:
    """The size of the first readable image file (for calibrations that do not state it)."""
    for r in records:
        if isinstance(r.image, Path) and r.image.is_file():
            try:
                return image_size(r.image)
            except SequenceError:
                continue
    raise SequenceError(f"{where}: no readable image to take the image size from")


def image_sequence(
    name: str,
    source: str,
    records: list[FrameRecord],
    calibration: Calibration,
    where: Path,
    metadata: dict | None = None,
) -> Sequence:
    """A :class:`Sequence` reading ``records`` lazily, undistorting with ``calibration``.

    Frames whose image is missing, unreadable or of another size are skipped with a warning.
    """
    if not records:
        raise SequenceError(f"{where}: empty sequence (no frames listed)")
    if calibration.width <= 0 or calibration.height <= 0:
        calibration = calibration.with_size(*first_size(records, where))
    undistort = Undistorter(calibration)
    size = (calibration.height, calibration.width)

    def frames() -> Iterator[Frame]:
        yielded = 0
        for r in records:
            image = read_image(r.image) if isinstance(r.image, Path) else r.image()
            if image is None:
                continue
            if image.shape[:2] != size:
                log.warning(
                    "%s: image is %dx%d, the calibration says %dx%d; frame skipped",
                    r.image, image.shape[1], image.shape[0], size[1], size[0],
                )  # fmt: skip
                continue
            depth = None
            if r.depth is not None:
                raw, _ = decode_image(r.depth)
                if raw is None:
                    log.warning("%s: depth image missing or unreadable; frame has no depth", r.depth)
                else:
                    # registered to the distorted colour image (TUM): remapped with it, nearest
                    # neighbour so that no depth is invented across an object's edge
                    depth = undistort(raw.astype(np.float32) / r.depth_scale, cv2.INTER_NEAREST)
            yield Frame(
                index=r.index,
                timestamp=r.timestamp,
                image=undistort(image),
                camera=undistort.camera,
                depth=depth,
                odometry_pose=r.odometry_pose,
                gt_pose=r.gt_pose,
            )
            yielded += 1
        if not yielded:
            # every frame was skipped: nothing to map, and the warnings above say why
            raise SequenceError(f"{where}: empty sequence (none of its {len(records)} images could be read)")

    meta = {
        "has_ground_truth": any(r.gt_pose is not None for r in records),
        "has_odometry": any(r.odometry_pose is not None for r in records),
        "has_depth": any(r.depth is not None for r in records),
        "distortion": list(calibration.distortion),
        "calibration": calibration.source,
        **(metadata or {}),
    }
    return Sequence(name, source, undistort.camera, len(records), frames, None, meta)


def parse_options(spec: str, known: dict[str, str]) -> tuple[str, dict[str, str]]:
    """Split ``PATH?key=value&...`` into the path and options (``known``: key -> help)."""
    path, _, query = spec.partition("?")
    options: dict[str, str] = {}
    for part in filter(None, query.split("&")):
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise SequenceError(f"{spec}: expected key=value after '?', got {part!r}")
        if key not in known:
            raise SequenceError(f"{spec}: unknown option {key!r}; known: {', '.join(known) or 'none'}")
        options[key] = value
    return path, options


def spec_source(fmt: str, path: Path, spec: str) -> str:
    """The source string recorded in the map: ``FORMAT:ABSOLUTE_PATH[?options]``."""
    return f"{fmt}:{path.resolve()}" + (f"?{spec.partition('?')[2]}" if "?" in spec else "")
