"""A video file read through OpenCV, with a calibration file.

Calibration (required): ``?calib=FILE``, else ``VIDEO.yaml`` / ``VIDEO.txt`` next to the video
(same stem), else ``calibration.yaml|.txt`` / ``camera.yaml`` in its folder.  Timestamps: the
container's presentation times (``CAP_PROP_POS_MSEC``).  Ground truth and odometry:
``?gt=FILE`` / ``?odometry=FILE`` (TUM format, times from the start of the video).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2

from slam.io.common import (
    SequenceError,
    Undistorter,
    find_calibration,
    parse_options,
    poses_at,
    read_calibration,
    read_tum_trajectory,
    spec_source,
    to_grey,
)
from slam.io.sequence import Frame, Sequence

log = logging.getLogger("slam.io")

OPTIONS = {"calib": "calibration file", "gt": "ground-truth TUM file", "odometry": "odometry TUM file"}


def open_video(spec: str) -> Sequence:
    import numpy as np

    path_text, options = parse_options(spec, OPTIONS)
    path = Path(path_text)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise SequenceError(f"{path}: OpenCV cannot open the video (unknown codec or not a video)")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    size = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = capture.get(cv2.CAP_PROP_FPS) or 0.0
    capture.release()
    if count <= 0:
        raise SequenceError(f"{path}: empty sequence (the video has no frames)")
    calibration = None
    if "calib" in options:
        calibration = read_calibration(options["calib"])
    else:
        side = next(
            (path.with_suffix(s) for s in (".yaml", ".yml", ".txt") if path.with_suffix(s).is_file()), None
        )
        calibration = read_calibration(side) if side else find_calibration(path.parent, None)
    if calibration is None:
        raise SequenceError(
            f"{path}: missing calibration: give {path_text}?calib=FILE or put {path.stem}.yaml "
            f"(or {path.stem}.txt: 'fx fy cx cy [k1 k2 p1 p2 [k3]]') next to it"
        )
    if not calibration.width:
        calibration = calibration.with_size(*size)
    if (calibration.width, calibration.height) != size:
        raise SequenceError(
            f"{calibration.source}: calibration is for {calibration.width}x{calibration.height}, "
            f"the video {path} is {size[0]}x{size[1]}"
        )
    undistort = Undistorter(calibration)
    gt = read_tum_trajectory(Path(options["gt"])) if "gt" in options else None
    odo = read_tum_trajectory(Path(options["odometry"])) if "odometry" in options else None

    def frames() -> Iterator[Frame]:
        cap = cv2.VideoCapture(str(path))
        try:
            for i in range(count):
                ok, image = cap.read()
                if not ok:
                    log.warning(
                        "%s: the video ends after %d of %d frames (truncated or corrupt)", path, i, count
                    )
                    return
                ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t = ms / 1000.0 if ms > 0 or i == 0 else (i / fps if fps else float(i))
                (g,), (o,) = poses_at(np.array([t]), gt), poses_at(np.array([t]), odo)
                yield Frame(i, t, undistort(to_grey(image)), undistort.camera, None, o, g)
        finally:
            cap.release()

    meta = {
        "format": "video",
        "fps": fps,
        "has_ground_truth": gt is not None,
        "has_odometry": odo is not None,
        "has_depth": False,
        "distortion": list(calibration.distortion),
        "calibration": calibration.source,
    }
    return Sequence(path.stem, spec_source("video", path, spec), undistort.camera, count, frames, None, meta)
