"""A folder of images, in natural name order, with optional side files.

- timestamps: ``times.txt`` (one per image, seconds), else numeric file names (19 digits and
  more: nanoseconds, as EuRoC; otherwise seconds), else ``index / fps`` (``?fps=``, default 10);
- calibration (required): ``?calib=FILE`` or ``calibration.yaml|.txt``, ``camera.yaml``,
  ``sensor.yaml`` in the folder (:func:`slam.io.common.read_calibration`);
- ground truth and odometry: ``?gt=FILE`` / ``?odometry=FILE`` or ``groundtruth.txt`` /
  ``odometry.txt`` in the folder, TUM format, associated by timestamp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.io.common import (
    IMAGE_SUFFIXES,
    FrameRecord,
    SequenceError,
    check_increasing,
    find_calibration,
    image_sequence,
    parse_options,
    poses_at,
    read_numeric_table,
    read_tum_trajectory,
    spec_source,
)
from slam.io.sequence import Sequence

OPTIONS = {
    "calib": "calibration file",
    "gt": "ground-truth TUM file",
    "odometry": "odometry TUM file",
    "fps": "frame rate when the names carry no time",
}


def list_images(folder: Path) -> list[Path]:
    from natsort import natsorted  # evo's dependency: "img2" before "img10"

    return natsorted(
        (p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: p.name
    )


def image_timestamps(folder: Path, images: list[Path], fps: float) -> tuple[np.ndarray, str]:
    """Timestamps of the images and where they came from."""
    times = folder / "times.txt"
    if times.is_file():
        stamps = read_numeric_table(times, 1)[:, 0]
        if len(stamps) != len(images):
            raise SequenceError(f"{times}: {len(stamps)} timestamps for {len(images)} images in {folder}")
        check_increasing(stamps, times)
        return stamps, str(times)
    try:
        stems = [p.stem for p in images]
        stamps = np.array([int(s) * 1e-9 if s.isdigit() and len(s) >= 19 else float(s) for s in stems])
    except ValueError:
        return np.arange(len(images)) / fps, f"index / {fps:g} fps"
    if not np.isfinite(stamps).all():  # "nan.png", "inf.png": names, not times
        return np.arange(len(images)) / fps, f"index / {fps:g} fps"
    order = np.argsort(stamps, kind="stable")
    if np.any(np.diff(stamps[order]) <= 0):
        i = int(np.flatnonzero(np.diff(stamps[order]) <= 0)[0])
        raise SequenceError(f"{images[order[i + 1]]}: same timestamp as {images[order[i]].name}")
    return stamps, "file names"


def open_folder(spec: str) -> Sequence:
    path_text, options = parse_options(spec, OPTIONS)
    folder = Path(path_text)
    images = list_images(folder)
    if not images:
        raise SequenceError(f"{folder}: empty sequence (no {', '.join(IMAGE_SUFFIXES)} images)")
    try:
        fps = float(options.get("fps", 10))
    except ValueError:
        fps = float("nan")
    if not 0 < fps < float("inf"):
        raise SequenceError(f"{spec}: fps must be a positive number")
    stamps, stamp_source = image_timestamps(folder, images, fps)
    order = np.argsort(stamps, kind="stable")  # numeric names: time order, not name order
    images, stamps = [images[i] for i in order], stamps[order]
    records = [FrameRecord(i, float(t), p) for i, (t, p) in enumerate(zip(stamps, images, strict=True))]
    trajectories = {}
    for key, default in (("gt", "groundtruth.txt"), ("odometry", "odometry.txt")):
        path = Path(options[key]) if key in options else folder / default
        trajectories[key] = read_tum_trajectory(path) if path.is_file() else None
    gt, odo = poses_at(stamps, trajectories["gt"]), poses_at(stamps, trajectories["odometry"])
    for r, g, o in zip(records, gt, odo, strict=True):
        r.gt_pose, r.odometry_pose = g, o
    calibration = find_calibration(folder, options.get("calib"))
    if calibration is None:
        raise SequenceError(
            f"{folder}: missing calibration: give {path_text}?calib=FILE or put calibration.yaml, "
            "calibration.txt ('fx fy cx cy [k1 k2 p1 p2 [k3]]') or camera.yaml in the folder"
        )
    return image_sequence(
        folder.resolve().name, spec_source("folder", folder, spec), records, calibration, folder,
        {"format": "folder", "timestamps": stamp_source},
    )  # fmt: skip
