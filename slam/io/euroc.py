"""EuRoC MAV (ASL folder layout): ``mav0/cam0/data.csv``, ``mav0/cam0/data/<ns>.png``,
``mav0/cam0/sensor.yaml``; ground truth as the EuRoC CSV
(``mav0/state_groundtruth_estimate0/data.csv``) or a TUM text file (``groundtruth.txt``).

Ground truth is of the body (IMU) frame; camera poses are ``world_T_body @ T_BS`` with
``T_BS`` = body_T_camera from ``sensor.yaml``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.io.common import (
    Calibration,
    FrameRecord,
    SequenceError,
    Trajectory,
    check_increasing,
    check_quaternions,
    image_sequence,
    log,
    poses_at,
    poses_from_tum,
    read_calibration,
    read_image,
    read_numeric_rows,
    read_text_file,
    read_tum_trajectory,
    read_yaml,
    yaml_matrix,
)
from slam.io.sequence import Frame, Sequence, StereoRig

OPTIONS = {"camera": "camera folder under mav0 (default cam0)", "gt": "ground-truth file (TUM or EuRoC CSV)"}


def root_of(path: Path) -> Path | None:
    """The dataset root (the folder holding ``mav0``) if ``path`` is a EuRoC folder."""
    for root in (path, path.parent):
        if (root / "mav0" / "cam0" / "data.csv").is_file():
            return root
    return None


def read_body_T_sensor(path: Path) -> np.ndarray:
    """``T_BS`` (body_T_sensor, 4x4) of a EuRoC ``sensor.yaml``."""
    d = read_yaml(path)
    if "T_BS" not in d:
        raise SequenceError(f"{path}: no T_BS (body-to-sensor extrinsics)")
    T = yaml_matrix(d["T_BS"], path, "T_BS", (4, 4))
    with np.errstate(over="ignore", invalid="ignore"):  # entries of 1e200 are refused, not warned about
        rigid = np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5) and np.allclose(T[3], [0, 0, 0, 1])
    if not rigid:
        raise SequenceError(f"{path}: T_BS is not a rigid transform")
    # Re-orthonormalize: the file's 12 printed digits leave 1e-9 of shear, which evo rejects as
    # not a valid SE(3) at its default tolerance after composition.
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ Vt
    return T


def read_euroc_groundtruth(path: Path) -> Trajectory:
    """Ground truth as the EuRoC CSV (``#timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z, ...``)
    or, for any other file, TUM text (``t tx ty tz qx qy qz qw``)."""
    if path.suffix.lower() != ".csv":
        return read_tum_trajectory(path)
    table, lines = read_numeric_rows(path, tuple(range(8, 40)))
    if not len(table):
        raise SequenceError(f"{path}: empty ground-truth file")
    stamps = table[:, 0] * 1e-9
    check_increasing(stamps, path)
    # EuRoC quaternions are scalar first (w x y z); TUM's are scalar last.
    tum = np.column_stack([table[:, 1:4], table[:, 5:8], table[:, 4]])
    check_quaternions(tum[:, 3:], path, lines)
    return Trajectory(stamps, poses_from_tum(tum), path)


def find_groundtruth(root: Path) -> Path | None:
    for p in (root / "groundtruth.txt", root / "mav0" / "state_groundtruth_estimate0" / "data.csv"):
        if p.is_file():
            return p
    return None


def open_euroc(spec: str) -> Sequence:
    """Open a EuRoC folder (``spec``: the folder holding ``mav0``, with options ``?camera=cam1``,
    ``?gt=FILE``)."""
    path_text, options = _split(spec)
    root = root_of(Path(path_text))
    if root is None:
        raise SequenceError(f"{path_text}: not a EuRoC folder (no mav0/cam0/data.csv)")
    cam_dir = root / "mav0" / options.get("camera", "cam0")
    listing = cam_dir / "data.csv"
    if not listing.is_file():
        raise SequenceError(f"{listing}: no such file")
    sensor = cam_dir / "sensor.yaml"
    if not sensor.is_file():
        raise SequenceError(f"{sensor}: missing calibration (intrinsics, distortion and T_BS)")
    calibration: Calibration = read_calibration(sensor)
    body_T_camera = read_body_T_sensor(sensor)
    records = _read_listing(listing, cam_dir / "data")
    gt_path = Path(options["gt"]) if "gt" in options else find_groundtruth(root)
    gt = read_euroc_groundtruth(gt_path) if gt_path is not None else None
    stamps = np.array([r.timestamp for r in records])
    for r, T in zip(records, poses_at(stamps, gt), strict=True):
        r.gt_pose = None if T is None else T @ body_T_camera
    name = root.name
    # the second camera of the pair (stereo odometry) when cam0 is the frames' camera
    right_dir = root / "mav0" / "cam1"
    stereo = cam_dir.name == "cam0" and (right_dir / "data.csv").is_file()
    sequence = image_sequence(
        name,
        f"euroc:{root.resolve()}" + (f"?{spec.partition('?')[2]}" if "?" in spec else ""),
        records,
        calibration,
        listing,
        {
            "format": "euroc",
            "body_T_camera": body_T_camera.tolist(),
            "groundtruth": str(gt_path) if gt_path else None,
            "second_camera": "mav0/cam1" if stereo else None,
        },
    )
    if stereo:
        sequence.stereo = lambda: stereo_rig(right_dir, calibration, body_T_camera, stamps)
    return sequence


#: Largest time difference (seconds) of a left and a right image taken as a stereo pair.
STEREO_PAIR_DT = 0.001


def stereo_rig(right_dir: Path, left: Calibration, body_T_left: np.ndarray, stamps: np.ndarray) -> StereoRig:
    """The second camera ``right_dir`` (``mav0/cam1``) as a :class:`StereoRig`: its calibration,
    extrinsics ``inv(T_BS_cam0) @ T_BS_cam1`` and the image taken with each left frame (same time
    stamp within :data:`STEREO_PAIR_DT`).  Read only when stereo odometry runs."""
    sensor = right_dir / "sensor.yaml"
    if not sensor.is_file():
        raise SequenceError(
            f"{sensor}: missing calibration of the second camera (intrinsics, distortion, T_BS)"
        )
    right = read_calibration(sensor)
    if (right.width, right.height) != (left.width, left.height):
        raise SequenceError(
            f"{sensor}: resolution {right.width}x{right.height}, "
            f"the first camera's is {left.width}x{left.height}"
        )
    left_T_right = np.linalg.inv(body_T_left) @ read_body_T_sensor(sensor)
    records = _read_listing(right_dir / "data.csv", right_dir / "data")
    right_stamps = np.array([r.timestamp for r in records])
    j = np.clip(np.searchsorted(right_stamps, stamps), 1, max(len(right_stamps) - 1, 1))
    j = np.where(np.abs(right_stamps[j - 1] - stamps) < np.abs(right_stamps[j] - stamps), j - 1, j)
    j = np.minimum(j, len(right_stamps) - 1)
    paired = np.abs(right_stamps[j] - stamps) <= STEREO_PAIR_DT
    paths = [records[k].image if ok else None for k, ok in zip(j, paired, strict=True)]

    def right_image(frame: Frame) -> np.ndarray | None:
        path = paths[frame.index] if 0 <= frame.index < len(paths) else None
        image = None if path is None else read_image(path)
        if image is not None and image.shape[:2] != (left.height, left.width):
            log.warning("%s: image is %dx%d, the calibration says %dx%d; no stereo depth with this frame",
                        path, image.shape[1], image.shape[0], left.width, left.height)  # fmt: skip
            return None
        return image

    return StereoRig(
        left.K, tuple(left.distortion), right.K, tuple(right.distortion), left_T_right,
        (left.width, left.height), right_image, source=str(right_dir),
    )  # fmt: skip


def _split(spec: str):
    from slam.io.common import parse_options

    return parse_options(spec, OPTIONS)


def _read_listing(listing: Path, image_dir: Path) -> list[FrameRecord]:
    """``#timestamp [ns],filename`` rows; out-of-order or malformed rows name the line."""
    records = []
    prev = None
    lines = read_text_file(listing, "EuRoC image listing").splitlines()
    for n, line in enumerate(lines, start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        stamp, sep, name = (s.strip() for s in line.partition(","))
        # ASCII digits only (str.isdigit takes superscripts int() refuses), at most 20 (uint64 ns)
        if not sep or not (stamp.isascii() and stamp.isdigit() and len(stamp) <= 20) or not name:
            raise SequenceError(f"{listing}:{n}: expected 'timestamp_ns,filename', got {line[:60]!r}")
        t = int(stamp)
        if prev is not None and t <= prev:
            raise SequenceError(f"{listing}:{n}: timestamp {t} is not after the previous one ({prev})")
        prev = t
        records.append(FrameRecord(len(records), t * 1e-9, image_dir / name))
    if not records:
        raise SequenceError(f"{listing}: empty sequence (no frames listed)")
    return records
