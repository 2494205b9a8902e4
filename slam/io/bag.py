"""ROS 1 (``.bag``) and ROS 2 (folder with ``metadata.yaml``, or a ``.db3`` / ``.mcap`` file)
bags through ``rosbags``.

Options: ``?image=/topic`` (``sensor_msgs/Image`` or ``CompressedImage``; default: the only image
topic), ``?odometry=/topic`` (``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``; or a TUM
file), ``?gt=/topic`` (same types, or a TUM file), ``?camera_info=/topic``
(``sensor_msgs/CameraInfo``; default: the only one) or ``?calib=FILE``.  Times are the messages'
header stamps.  Odometry and ground-truth poses are taken as ``world_T_camera`` (no TF tree is
read): record them in the camera's optical frame.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from slam.io.common import (
    Calibration,
    SequenceError,
    Trajectory,
    Undistorter,
    check_image_header,
    pose_from_tum,
    poses_at,
    read_calibration,
    read_tum_trajectory,
    spec_source,
    to_grey,
)
from slam.io.sequence import Frame, Sequence

log = logging.getLogger("slam.io")

OPTIONS = {
    "image": "image topic",
    "odometry": "odometry topic or TUM file",
    "gt": "ground-truth topic or TUM file",
    "camera_info": "CameraInfo topic",
    "calib": "calibration file",
}
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")


def _stamp(msg, bag_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is not None and (header.stamp.sec or header.stamp.nanosec):
        return header.stamp.sec + header.stamp.nanosec * 1e-9
    return bag_ns * 1e-9


def decode_image(msg, msgtype: str, where: str = "bag image") -> np.ndarray | None:
    """Grey uint8 image of a ``sensor_msgs`` Image (mono8/16, bgr8, rgb8, bgra8, rgba8) or
    CompressedImage; ``None`` for other encodings and for a raw image whose data does not hold
    the size its fields declare.  A compressed image declaring more pixels than
    :func:`slam.io.common.check_image_header` allows raises :class:`SequenceError` (``where``
    names it)."""
    if msgtype.endswith("CompressedImage"):
        data = bytes(msg.data)
        check_image_header(data, where)
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        return None if image is None else to_grey(image)
    channels = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono16": 1, "16UC1": 1}
    enc = msg.encoding
    if enc not in channels:
        return None
    dtype = np.uint16 if enc in ("mono16", "16UC1") else np.uint8
    if (
        msg.step < msg.width * channels[enc] * np.dtype(dtype).itemsize
        or len(msg.data) != msg.height * msg.step
    ):
        return None  # the fields do not describe the data: an undecodable frame
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)
    c = channels[enc]
    image = (
        rows[:, : msg.width * c * np.dtype(dtype).itemsize]
        .copy()
        .view(dtype)
        .reshape(msg.height, msg.width, c)
    )
    if dtype == np.uint16 and msg.is_bigendian:
        image = image.byteswap()
    if enc.startswith("rgb"):
        image = image[..., [2, 1, 0, 3][:c]]
    return to_grey(image[..., 0] if c == 1 else image)


def _pose(msg) -> np.ndarray:
    p = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    q, t = p.orientation, p.position
    return pose_from_tum(np.array([t.x, t.y, t.z, q.x, q.y, q.z, q.w]))


def open_bag(spec: str) -> Sequence:
    from rosbags.highlevel import AnyReader

    path_text, options = _options(spec)
    path = Path(path_text)
    bag_path = (
        path.parent
        if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file()
        else path
    )
    try:
        reader = AnyReader([bag_path])
        reader.open()
    except Exception as exc:  # rosbags raises its own error types per backend
        raise SequenceError(f"{path}: rosbags cannot open the bag ({exc})") from exc
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        image_topic = _topic(options.get("image"), topics, IMAGE_TYPES, "image", path)
        trajectories = {}
        for key in ("odometry", "gt"):
            value = options.get(key)
            if value is None:
                trajectories[key] = None
            elif value in topics:
                trajectories[key] = _read_poses(reader, value, topics, path)
            elif Path(value).is_file():
                trajectories[key] = read_tum_trajectory(Path(value))
            else:
                raise SequenceError(f"{path}: ?{key}={value}: neither a topic of the bag nor a file; "
                                    f"topics: {', '.join(sorted(topics))}")  # fmt: skip
        calibration = _calibration(reader, options, topics, path)
        stamps = []
        conns = [c for c in reader.connections if c.topic == image_topic]
        for conn, ns, raw in reader.messages(connections=conns):
            stamps.append(_stamp(reader.deserialize(raw, conn.msgtype), ns))
        if calibration.width <= 0:
            conn, ns, raw = next(reader.messages(connections=conns))
            first = decode_image(
                reader.deserialize(raw, conn.msgtype), conn.msgtype, f"{path}: {image_topic}"
            )
            if first is None:
                raise SequenceError(
                    f"{path}: {image_topic}: first image undecodable (needed for the image size)"
                )
            calibration = calibration.with_size(first.shape[1], first.shape[0])
    finally:
        reader.close()
    if not stamps:
        raise SequenceError(f"{path}: empty sequence (no messages on {image_topic})")
    undistort = Undistorter(calibration)
    gt_poses = poses_at(np.array(stamps), trajectories["gt"])
    odo_poses = poses_at(np.array(stamps), trajectories["odometry"])

    def frames() -> Iterator[Frame]:
        with AnyReader([bag_path]) as r:
            conns = [c for c in r.connections if c.topic == image_topic]
            for i, (conn, _ns, raw) in enumerate(r.messages(connections=conns)):
                msg = r.deserialize(raw, conn.msgtype)
                image = decode_image(msg, conn.msgtype, f"{path}: {image_topic} message {i}")
                if image is None or image.shape != (calibration.height, calibration.width):
                    log.warning("%s: %s message %d: undecodable image (encoding %s or size); frame skipped",
                                path, image_topic, i, getattr(msg, "encoding", "compressed"))  # fmt: skip
                    continue
                yield Frame(i, stamps[i], undistort(image), undistort.camera, None, odo_poses[i], gt_poses[i])

    meta = {
        "format": "bag",
        "image_topic": image_topic,
        "has_ground_truth": trajectories["gt"] is not None,
        "has_odometry": trajectories["odometry"] is not None,
        "has_depth": False,
        "distortion": list(calibration.distortion),
        "calibration": calibration.source,
    }
    return Sequence(
        path.stem, spec_source("bag", path, spec), undistort.camera, len(stamps), frames, None, meta
    )


def _options(spec: str):
    from slam.io.common import parse_options

    return parse_options(spec, OPTIONS)


def _topic(name: str | None, topics: dict[str, str], types: tuple[str, ...], what: str, path: Path) -> str:
    of_type = sorted(t for t, m in topics.items() if m in types)
    if name is not None:
        if name not in topics:
            raise SequenceError(f"{path}: no topic {name!r}; topics: {', '.join(sorted(topics))}")
        if topics[name] not in types:
            raise SequenceError(f"{path}: topic {name} is {topics[name]}, not {' or '.join(types)}")
        return name
    if len(of_type) != 1:
        found = ", ".join(of_type) if of_type else "none"
        raise SequenceError(
            f"{path}: choose the {what} topic with ?{what}=/topic ({' or '.join(types)}: {found})"
        )
    return of_type[0]


def _read_poses(reader, topic: str, topics: dict[str, str], path: Path) -> Trajectory:
    if topics[topic] not in POSE_TYPES:
        raise SequenceError(f"{path}: topic {topic} is {topics[topic]}, not {' or '.join(POSE_TYPES)}")
    conns = [c for c in reader.connections if c.topic == topic]
    stamps, poses = [], []
    for conn, ns, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        stamps.append(_stamp(msg, ns))
        poses.append(_pose(msg))
    order = np.argsort(stamps, kind="stable")
    return Trajectory(np.asarray(stamps)[order], [poses[i] for i in order], path)


def _calibration(reader, options: dict, topics: dict[str, str], path: Path) -> Calibration:
    if "calib" in options:
        return read_calibration(options["calib"])
    infos = sorted(t for t, m in topics.items() if m == "sensor_msgs/msg/CameraInfo")
    topic = options.get("camera_info") or (infos[0] if len(infos) == 1 else None)
    if topic is None:
        raise SequenceError(
            f"{path}: missing calibration: no single sensor_msgs/CameraInfo topic "
            f"({', '.join(infos) or 'none'}); give ?camera_info=/topic or ?calib=FILE"
        )
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, _ns, raw in reader.messages(connections=conns):
        info = reader.deserialize(raw, conn.msgtype)
        # ROS 1 spells the fields K and D, ROS 2 k and d
        K = np.asarray(getattr(info, "k", None) if hasattr(info, "k") else info.K, float).reshape(3, 3)
        dist = np.asarray(getattr(info, "d", None) if hasattr(info, "d") else info.D, float)
        if info.distortion_model not in ("plumb_bob", "rational_polynomial", "") and len(dist):
            raise SequenceError(
                f"{path}: {topic}: distortion model {info.distortion_model!r} is not supported"
            )
        return Calibration(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(info.width), int(info.height),
                           tuple(float(v) for v in dist), f"{path}:{topic}")  # fmt: skip
    raise SequenceError(f"{path}: topic {topic} has no messages")
