"""TUM RGB-D: ``rgb.txt``, ``depth.txt`` (``timestamp filename`` lines) and ``groundtruth.txt``
(TUM trajectory), associated by timestamp as the TUM tools' ``associate.py`` does (closest pairs
first, at most 0.02 s apart, each stamp used once).

Calibration: ``?calib=FILE``, else ``calibration.txt`` / ``calibration.yaml`` / ``camera.yaml`` in
the folder, else the published intrinsics of the Freiburg sensor named in the folder name
(``freiburg1``/``2``/``3``).  Depth images: 16-bit PNG, 5000 per metre.  Odometry:
``?odometry=FILE`` or ``odometry.txt`` in the folder (TUM format), else ``--odometry``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.io.common import (
    Calibration,
    FrameRecord,
    SequenceError,
    associate,
    find_calibration,
    image_sequence,
    parse_options,
    poses_at,
    read_text_file,
    read_tum_trajectory,
    spec_source,
)
from slam.io.sequence import Sequence

OPTIONS = {"calib": "calibration file", "gt": "ground-truth TUM file", "odometry": "odometry TUM file"}

# Published calibrations (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)
FREIBURG = {
    "freiburg1": Calibration(
        517.3, 516.5, 318.6, 255.3, 640, 480, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    ),
    "freiburg2": Calibration(
        520.9, 521.0, 325.1, 249.7, 640, 480, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)
    ),
    "freiburg3": Calibration(535.4, 539.2, 320.1, 247.6, 640, 480, ()),
}
DEPTH_SCALE = 5000.0


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """``timestamp filename`` lines of ``rgb.txt`` / ``depth.txt`` (``#`` comments), in time order."""
    lines = read_text_file(path, "TUM file list").splitlines()
    stamps, names = [], []
    for n, line in enumerate(lines, start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            t = float(parts[0])
        except ValueError:
            raise SequenceError(f"{path}:{n}: expected 'timestamp filename', got {line[:60]!r}") from None
        if not np.isfinite(t):
            raise SequenceError(f"{path}:{n}: timestamp {parts[0][:40]!r} is not a finite number")
        if len(parts) < 2:
            raise SequenceError(f"{path}:{n}: no file name after the timestamp")
        if stamps and t <= stamps[-1]:
            raise SequenceError(
                f"{path}:{n}: timestamp {t:.6f} is not after the previous one ({stamps[-1]:.6f})"
            )
        stamps.append(t)
        names.append(parts[1])
    return np.array(stamps), names


def open_tum(spec: str) -> Sequence:
    """Open a TUM RGB-D folder."""
    path_text, options = parse_options(spec, OPTIONS)
    root = Path(path_text)
    rgb_list = root / "rgb.txt"
    if not rgb_list.is_file():
        raise SequenceError(f"{root}: not a TUM RGB-D folder (no rgb.txt)")
    stamps, names = read_file_list(rgb_list)
    if not len(stamps):
        raise SequenceError(f"{rgb_list}: empty sequence (no frames listed)")
    records = [FrameRecord(i, float(t), root / n) for i, (t, n) in enumerate(zip(stamps, names, strict=True))]
    depth_list = root / "depth.txt"
    if depth_list.is_file():
        d_stamps, d_names = read_file_list(depth_list)
        match = associate(stamps, d_stamps)
        for i, r in enumerate(records):
            if i in match:
                r.depth, r.depth_scale = root / d_names[match[i]], DEPTH_SCALE
    gt_path = Path(options["gt"]) if "gt" in options else root / "groundtruth.txt"
    gt = read_tum_trajectory(gt_path) if gt_path.is_file() else None
    odo_path = Path(options["odometry"]) if "odometry" in options else root / "odometry.txt"
    odo = read_tum_trajectory(odo_path) if odo_path.is_file() else None
    for r, g, o in zip(records, poses_at(stamps, gt), poses_at(stamps, odo), strict=True):
        r.gt_pose, r.odometry_pose = g, o
    calibration = find_calibration(root, options.get("calib"))
    if calibration is None:
        known = next((c for key, c in FREIBURG.items() if key in root.resolve().name), None)
        if known is None:
            raise SequenceError(
                f"{root}: missing calibration: give {spec.partition('?')[0]}?calib=FILE, put calibration.txt "
                "or camera.yaml in the folder, or keep the TUM name (freiburg1/2/3) for its published "
                "intrinsics"
            )
        calibration = Calibration(*[getattr(known, f) for f in ("fx", "fy", "cx", "cy", "width", "height")],
                                  known.distortion, "TUM published " + root.name)  # fmt: skip
    return image_sequence(
        root.resolve().name, spec_source("tum", root, spec), records, calibration, rgb_list,
        {"format": "tum", "groundtruth": str(gt_path) if gt else None,
         "odometry_file": str(odo_path) if odo else None},
    )  # fmt: skip
