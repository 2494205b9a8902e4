"""KITTI odometry: a sequence folder ``sequences/XX`` with ``image_0/NNNNNN.png`` (rectified
left grey camera), ``calib.txt`` (``P0: `` 3x4 projection matrix), ``times.txt`` (seconds, one line
per image) and the ground truth ``poses/XX.txt`` of the dataset (12 numbers per line: the 3x4
``world_T_camera0`` row-major, world = the first camera).

Ground truth is looked for at ``?gt=FILE``, ``../../poses/XX.txt``, ``poses/XX.txt`` and
``poses.txt`` in the folder; odometry at ``?odometry=FILE`` (TUM) or ``odometry.txt``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geometry.camera import PinholeCamera
from slam.io.common import (
    Calibration,
    FrameRecord,
    SequenceError,
    check_increasing,
    checked_calibration,
    image_sequence,
    parse_options,
    poses_at,
    read_image,
    read_numeric_rows,
    read_numeric_table,
    read_text_file,
    read_tum_trajectory,
    spec_source,
)
from slam.io.sequence import Frame, Sequence, StereoRig

OPTIONS = {"gt": "KITTI pose file", "odometry": "odometry TUM file", "camera": "image folder (image_0)"}


def read_kitti_projection(path: Path, camera: str = "P0") -> np.ndarray:
    """The 3x4 projection matrix ``camera`` (``P0``, ``P1``, ...) of a KITTI ``calib.txt``.

    Raises
    ------
    SequenceError
        Naming the file (and line): missing, not text, no ``camera:`` line, or not 12 finite
        numbers after it.
    """
    if not path.is_file():
        raise SequenceError(f"{path}: missing calibration (KITTI calib.txt with a {camera}: line)")
    for n, line in enumerate(read_text_file(path, "KITTI calib.txt").splitlines(), start=1):
        key, _, rest = line.partition(":")
        if key.strip() == camera:
            fields = rest.split()
            try:
                P = np.array([float(v) for v in fields[:13]], dtype=float)
            except ValueError:
                P = np.zeros(0)
            if P.size != 12 or len(fields) != 12 or not np.isfinite(P).all():
                raise SequenceError(f"{path}:{n}: expected 12 finite numbers after '{camera}:'")
            return P.reshape(3, 4)
    raise SequenceError(f"{path}: no '{camera}:' line")


def read_kitti_calibration(path: Path, camera: str = "P0") -> Calibration:
    """Intrinsics of ``camera`` from a KITTI ``calib.txt`` (rectified images: no distortion).

    Raises
    ------
    SequenceError
        As :func:`read_kitti_projection`, or focal lengths that are not positive.
    """
    P = read_kitti_projection(path, camera)
    return checked_calibration(path, P[0, 0], P[1, 1], P[0, 2], P[1, 2])


def stereo_rig(root: Path, left: PinholeCamera) -> StereoRig:
    """``image_1`` as the second camera of ``image_0`` (already rectified): baseline
    ``-(P1[0,3] - P0[0,3]) / P1[0,0]`` from ``calib.txt``; read only when stereo odometry runs."""
    calib = root / "calib.txt"
    P0, P1 = read_kitti_projection(calib, "P0"), read_kitti_projection(calib, "P1")
    baseline = -(P1[0, 3] - P0[0, 3]) / P1[0, 0]
    if not baseline > 0:
        raise SequenceError(
            f"{calib}: P1 gives a baseline of {baseline:.4g} m; the right camera must be on the right"
        )
    left_T_right = np.eye(4)
    left_T_right[0, 3] = baseline
    image_dir = root / "image_1"

    def right_image(frame: Frame) -> np.ndarray | None:
        return read_image(image_dir / f"{frame.index:06d}.png")

    return StereoRig(
        left.K, (), P1[:, :3].copy(), (), left_T_right, (left.width, left.height), right_image,
        rectified=True, source=str(image_dir),
    )  # fmt: skip


#: A KITTI pose's rotation may depart from orthonormal by this much (the files print 6-7 digits).
ROTATION_TOLERANCE = 1e-3


def read_kitti_poses(path: Path) -> list[np.ndarray]:
    """The 3x4 row-major ``world_T_camera0`` poses of a KITTI pose file, as 4x4 arrays.

    Raises
    ------
    SequenceError
        Naming the file and line: as :func:`slam.io.common.read_numeric_table`, or a rotation
        that is not one (``R^T R`` off the identity by more than ``ROTATION_TOLERANCE``, or a
        reflection).
    """
    rows, lines = read_numeric_rows(path, 12)
    T = np.zeros((len(rows), 4, 4))
    T[:, :3] = rows.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    R = T[:, :3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # entries near the float limit: inf, refused
        off = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2), initial=0.0)
    bad = ~(off <= ROTATION_TOLERANCE) | ~(np.linalg.det(R) > 0) if len(rows) else np.zeros(0, bool)
    if bad.any():
        raise SequenceError(f"{path}:{lines[np.argmax(bad)]}: the 3x3 part is not a rotation matrix")
    # The nearest rotation (SVD): printed digits leave up to ROTATION_TOLERANCE of shear, which the
    # map file and evo refuse in a pose
    U, _, Vt = np.linalg.svd(R)
    T[:, :3, :3] = U @ Vt
    return list(T)


def open_kitti(spec: str) -> Sequence:
    path_text, options = parse_options(spec, OPTIONS)
    root = Path(path_text)
    image_dir = root / options.get("camera", "image_0")
    times_path = root / "times.txt"
    if not times_path.is_file():
        raise SequenceError(f"{times_path}: missing (KITTI timestamps, one line per image)")
    stamps = read_numeric_table(times_path, 1)[:, 0]
    if not len(stamps):
        raise SequenceError(f"{times_path}: empty sequence (no timestamps)")
    check_increasing(stamps, times_path)
    calibration = read_kitti_calibration(root / "calib.txt", "P" + image_dir.name.split("_")[-1])
    records = [FrameRecord(i, float(t), image_dir / f"{i:06d}.png") for i, t in enumerate(stamps)]
    extra = sorted(p.name for p in image_dir.glob("*.png"))[len(stamps) :]
    if extra:
        raise SequenceError(
            f"{times_path}: {len(stamps)} timestamps but more images in {image_dir} ({extra[0]}...)"
        )
    name = root.resolve().name
    candidates = [
        root.parent.parent / "poses" / f"{name}.txt",
        root / "poses" / f"{name}.txt",
        root / "poses.txt",
    ]
    gt_path = Path(options["gt"]) if "gt" in options else next((p for p in candidates if p.is_file()), None)
    if gt_path is not None:
        gt = read_kitti_poses(gt_path)
        if len(gt) != len(stamps):
            raise SequenceError(f"{gt_path}: {len(gt)} poses for {len(stamps)} timestamps in {times_path}")
        for r, T in zip(records, gt, strict=True):
            r.gt_pose = T
    odo_path = Path(options["odometry"]) if "odometry" in options else root / "odometry.txt"
    if odo_path.is_file():
        for r, T in zip(records, poses_at(stamps, read_tum_trajectory(odo_path)), strict=True):
            r.odometry_pose = T
    # the second camera of the pair (stereo odometry) when image_0 is the frames' camera
    stereo = image_dir.name == "image_0" and (root / "image_1").is_dir()
    sequence = image_sequence(
        name, spec_source("kitti", root, spec), records, calibration, times_path,
        {"format": "kitti", "groundtruth": str(gt_path) if gt_path else None,
         "second_camera": "image_1" if stereo else None},
    )  # fmt: skip
    if stereo:
        sequence.stereo = lambda: stereo_rig(root, sequence.camera)
    return sequence
