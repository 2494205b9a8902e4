"""Sequence readers on real frames: EuRoC as shipped, the other layouts written by the tests."""

import numpy as np
import pytest
from conftest import shared_dataset

EUROC = "euroc-v1-01-start"


@pytest.fixture(scope="module")
def euroc():
    return shared_dataset(EUROC)


def _T_BS(root):
    import yaml

    text = (root / "mav0/cam0/sensor.yaml").read_text().replace("%YAML:1.0", "")
    return np.array(yaml.safe_load(text)["T_BS"]["data"], float).reshape(4, 4)


def test_euroc_camera_poses_are_body_ground_truth_composed_with_T_BS(euroc):
    from evo.tools import file_interface

    from slam.io import open_sequence

    seq = open_sequence(str(euroc), odometry="gt")
    assert seq.metadata["format"] == "euroc" and len(seq) == 95
    frames = list(seq)
    assert len(frames) == 95
    # independent path: evo's TUM reader, the yaml's T_BS, nearest ground-truth stamp
    gt = file_interface.read_tum_trajectory_file(str(euroc / "groundtruth.txt"))
    T_BS = _T_BS(euroc)
    for f in frames:
        j = int(np.argmin(np.abs(gt.timestamps - f.timestamp)))
        assert abs(gt.timestamps[j] - f.timestamp) < 1e-4
        np.testing.assert_allclose(f.gt_pose, gt.poses_se3[j] @ T_BS, atol=1e-6)
    # the undistorted image is a pinhole camera of the same size, with valid pixels to the border
    cam = frames[0].camera
    assert (cam.width, cam.height) == (752, 480) and frames[0].image.shape == (480, 752)
    assert frames[0].image.dtype == np.uint8
    assert (frames[0].image[[0, -1], :] > 0).mean() > 0.95  # alpha 0: no black rim


def test_euroc_undistortion_straightens_the_distortion_model(euroc):
    """A pixel of the distorted image lands where OpenCV's point undistortion puts it."""
    import cv2

    from slam.io import open_sequence

    frame = next(iter(open_sequence(str(euroc), odometry="gt")))
    raw = cv2.imread(str(sorted((euroc / "mav0/cam0/data").glob("*.png"))[0]), cv2.IMREAD_GRAYSCALE)
    K = np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])
    dist = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
    corners = cv2.goodFeaturesToTrack(raw, 30, 0.05, 20).reshape(-1, 2)
    moved = cv2.undistortPoints(corners.reshape(-1, 1, 2), K, dist, P=frame.camera.K).reshape(-1, 2)
    inside = frame.camera.contains(moved, margin=8)
    # the same corners found again in the undistorted image within a pixel
    found = cv2.goodFeaturesToTrack(frame.image, 200, 0.02, 5).reshape(-1, 2)
    gaps = np.array([np.min(np.linalg.norm(found - p, axis=1)) for p in moved[inside]])
    assert inside.sum() >= 10 and np.median(gaps) < 1.0


def test_sequence_without_odometry_lists_the_choices(euroc):
    from slam.io import SequenceError, open_sequence

    # EuRoC's second camera gives stereo odometry without --odometry (tests/test_odometry_visual.py);
    # asked for its own odometry explicitly, it has none
    with pytest.raises(SequenceError) as err:
        open_sequence(str(euroc), odometry="sequence")
    msg = str(err.value)
    assert "no odometry" in msg and "gt-noisy:SEED" in msg and "--odometry" in msg and "TUM" in msg
    with pytest.raises(SequenceError, match="unknown drift parameter 'sigma'"):
        open_sequence(str(euroc), odometry="gt-noisy:0?sigma=1")
    with pytest.raises(SequenceError, match="no such file"):
        open_sequence(str(euroc), odometry="nowhere.txt")


def test_gt_noisy_odometry_is_seeded_and_drifts_per_the_model(euroc):
    from geometry.se3 import invert
    from slam.io import open_sequence
    from slam.io.odometry import DriftModel, noisy_trajectory

    a = list(open_sequence(str(euroc), odometry="gt-noisy:3"))
    b = list(open_sequence(str(euroc), odometry="gt-noisy:3"))
    c = list(open_sequence(str(euroc), odometry="gt-noisy:4"))
    odo = [f.odometry_pose for f in a]
    np.testing.assert_array_equal(odo, [f.odometry_pose for f in b])  # reproducible
    assert not np.allclose(odo, [f.odometry_pose for f in c])  # the seed matters
    gt = [f.gt_pose for f in a]
    np.testing.assert_allclose(odo[0], gt[0])  # starts at the truth ...
    np.testing.assert_allclose(odo, noisy_trajectory(gt, [f.timestamp for f in a], 3, DriftModel()))
    # ... and drifts: the 4.7 s hover's yaw bias alone is 0.2 deg/s
    err = invert(gt[-1]) @ odo[-1]
    angle = np.degrees(np.arccos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)))
    assert 0.3 < angle < 3.0
    assert np.linalg.norm(err[:3, 3]) < 0.05
    # a noise-free model with no bias reproduces the ground truth
    zero = DriftModel(0, 0, 0, 0, 0, 0, 0)
    np.testing.assert_allclose(noisy_trajectory(gt, [f.timestamp for f in a], 0, zero), gt, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# The other layouts, written by the tests from the first EuRoC frames.  Every reader must give
# the frames the EuRoC reader gives: the same undistorted images and the same camera poses.

N = 10


@pytest.fixture(scope="module")
def reference(euroc):
    """The first N EuRoC frames as the EuRoC reader gives them, and their raw image files."""
    from slam.io import open_sequence

    frames = list(open_sequence(str(euroc), odometry="gt"))[:N]
    raw = sorted((euroc / "mav0/cam0/data").glob("*.png"))[:N]
    return frames, raw


def _write_tum_file(path, stamps, poses):
    from evo.core.trajectory import PoseTrajectory3D
    from evo.tools import file_interface

    file_interface.write_tum_trajectory_file(
        str(path), PoseTrajectory3D(poses_se3=list(poses), timestamps=np.asarray(stamps))
    )


def _same_frames(frames, ref, image_atol=0, pose_key="gt_pose", stamps=None):
    assert len(frames) == len(ref)
    for f, r in zip(frames, ref, strict=True):
        assert f.camera == r.camera
        diff = np.abs(f.image.astype(int) - r.image.astype(int))
        assert diff.max() <= image_atol, f"frame {f.index}: images differ by {diff.max()}"
        np.testing.assert_allclose(getattr(f, pose_key), r.gt_pose, atol=1e-6)


# cam0's sensor.yaml, written again in the other calibration formats
EUROC_K = [458.654, 0.0, 367.215, 0.0, 457.296, 248.375, 0.0, 0.0, 1.0]
EUROC_D = [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]


def test_tum_rgbd_layout_with_depth_association(reference, tmp_path):
    import cv2

    from slam.io import detect_format, open_sequence

    frames, raw = reference
    root = tmp_path / "rgbd_dataset_test"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, depth = ["# timestamp filename"], ["# timestamp filename"]
    for k, (f, path) in enumerate(zip(frames, raw, strict=True)):
        name = f"{f.timestamp:.6f}.png"
        (root / "rgb" / name).write_bytes(path.read_bytes())
        rgb.append(f"{f.timestamp:.6f} rgb/{name}")
        if k != 4:  # frame 4 has no depth image: it must stay without depth, not borrow one
            td = f.timestamp + 0.007  # the Kinect's depth and colour stamps differ by a few ms
            cv2.imwrite(str(root / "depth" / f"{td:.6f}.png"), np.full((480, 752), 5000 * (k + 1), np.uint16))
            depth.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(depth) + "\n")
    # ground truth at other instants than the images (mocap): 3 ms off
    _write_tum_file(
        root / "groundtruth.txt", [f.timestamp + 0.003 for f in frames], [f.gt_pose for f in frames]
    )
    (root / "calibration.yaml").write_text(
        "%YAML:1.0\nimage_width: 752\nimage_height: 480\n"
        f"camera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: {EUROC_K}\n"
        f"distortion_coefficients: {EUROC_D}\n"
    )
    assert detect_format(root) == "tum"
    seq = open_sequence(str(root), odometry="gt")
    got = list(seq)
    _same_frames(got, frames)
    assert got[4].depth is None
    for k in (0, 3, 9):
        assert got[k].depth.dtype == np.float32 and np.all(got[k].depth == k + 1)  # metres


def test_tum_association_takes_closest_pairs_first():
    from slam.io.common import associate

    # 1.00 is closest to 1.005, so 1.011 must not take it even though it comes later
    assert associate([1.011, 1.0, 2.0], [1.005, 1.03, 5.0]) == {1: 0, 0: 1}
    assert associate([1.0], [1.02]) == {}  # the window is open: 0.02 s apart is not a match


def test_kitti_layout(reference, tmp_path):
    import cv2

    from geometry.se3 import invert
    from slam.io import open_sequence

    frames, _ = reference
    seq_dir = tmp_path / "dataset" / "sequences" / "07"
    (seq_dir / "image_0").mkdir(parents=True)
    (tmp_path / "dataset" / "poses").mkdir()
    t0, T0 = frames[0].timestamp, frames[0].gt_pose
    for k, f in enumerate(frames):  # KITTI images are rectified: write the undistorted ones
        cv2.imwrite(str(seq_dir / "image_0" / f"{k:06d}.png"), f.image)
    K = frames[0].camera.K
    P = np.hstack([K, np.zeros((3, 1))])
    (seq_dir / "calib.txt").write_text(
        "".join(f"P{i}: " + " ".join(repr(float(v)) for v in P.ravel()) + "\n" for i in range(4))
    )
    (seq_dir / "times.txt").write_text("".join(f"{f.timestamp - t0:.6e}\n" for f in frames))
    rel = [invert(T0) @ f.gt_pose for f in frames]
    (tmp_path / "dataset" / "poses" / "07.txt").write_text(
        "".join(" ".join(f"{v:.12e}" for v in T[:3].ravel()) + "\n" for T in rel)
    )
    got = list(open_sequence(str(seq_dir), odometry="gt-noisy:1"))
    assert len(got) == N and got[0].camera == frames[0].camera
    for g, f, T in zip(got, frames, rel, strict=True):
        assert np.array_equal(g.image, f.image) and g.timestamp == pytest.approx(f.timestamp - t0, abs=1e-6)
        np.testing.assert_allclose(g.gt_pose, T, atol=1e-9)


def test_image_folder_with_calibration_and_trajectories(reference, euroc, tmp_path):
    from slam.io import detect_format, open_sequence

    frames, raw = reference
    folder = tmp_path / "frames"
    folder.mkdir()
    for path in raw:  # EuRoC names: nanoseconds
        (folder / path.name).write_bytes(path.read_bytes())
    (folder / "sensor.yaml").write_bytes((euroc / "mav0/cam0/sensor.yaml").read_bytes())
    stamps = [f.timestamp for f in frames]
    _write_tum_file(folder / "groundtruth.txt", stamps, [f.gt_pose for f in frames])
    _write_tum_file(tmp_path / "vo.txt", stamps, [f.gt_pose for f in frames])
    assert detect_format(folder) == "folder"
    seq = open_sequence(f"{folder}?odometry={tmp_path / 'vo.txt'}")
    assert seq.metadata["timestamps"] == "file names"
    got = list(seq)
    _same_frames(got, frames)
    _same_frames(got, frames, pose_key="odometry_pose")
    # without odometry the sequence asks for a source
    from slam.io import SequenceError

    with pytest.raises(SequenceError, match="no odometry"):
        open_sequence(str(folder))


def test_video_with_calibration_file(reference, tmp_path):
    import cv2

    from slam.io import detect_format, open_sequence

    frames, raw = reference
    video = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 20, (752, 480), isColor=False)
    for path in raw:
        writer.write(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))
    writer.release()
    k, d = EUROC_K, EUROC_D
    (tmp_path / "flight.txt").write_text(" ".join(str(v) for v in (k[0], k[4], k[2], k[5], *d)) + "\n")
    t0 = frames[0].timestamp
    _write_tum_file(tmp_path / "gt.txt", [f.timestamp - t0 for f in frames], [f.gt_pose for f in frames])
    assert detect_format(video) == "video"
    got = list(open_sequence(f"{video}?gt={tmp_path / 'gt.txt'}", odometry="gt"))
    _same_frames(got, frames, image_atol=1)  # FFV1 is lossless; the grey -> BGR -> grey trip may round
    assert [g.timestamp for g in got] == pytest.approx([f.timestamp - t0 for f in frames], abs=1e-3)


@pytest.mark.parametrize("version", [1, 2])
def test_ros_bag_written_with_rosbags(reference, tmp_path, version):
    import cv2
    from rosbags.typesys import Stores, get_typestore

    from slam.io import detect_format, open_sequence

    frames, raw = reference
    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image, Info, Odometry = (
        T["sensor_msgs/msg/Image"],
        T["sensor_msgs/msg/CameraInfo"],
        T["nav_msgs/msg/Odometry"],
    )
    geo = {n: T[f"geometry_msgs/msg/{n}"] for n in ("Pose", "PoseWithCovariance", "Point", "Quaternion",
                                                    "Twist", "TwistWithCovariance", "Vector3")}  # fmt: skip
    from scipy.spatial.transform import Rotation

    def header(t, seq=0):
        stamp = Time(sec=int(t), nanosec=round((t - int(t)) * 1e9))
        return (
            Header(seq=seq, stamp=stamp, frame_id="cam0")
            if version == 1
            else Header(stamp=stamp, frame_id="cam0")
        )

    k, d = EUROC_K, EUROC_D
    eye9 = np.eye(3).ravel()
    P = np.hstack([np.array(k).reshape(3, 3), np.zeros((3, 1))]).ravel()
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    if version == 1:
        from rosbags.rosbag1 import Writer

        bag, serialize = tmp_path / "flight.bag", store.serialize_ros1
        writer = Writer(bag)
    else:
        from rosbags.rosbag2 import Writer

        bag, serialize = tmp_path / "flight", store.serialize_cdr
        writer = Writer(bag, version=9)
    with writer:
        image_c = writer.add_connection("/cam0/image_raw", Image.__msgtype__, typestore=store)
        info_c = writer.add_connection("/cam0/camera_info", Info.__msgtype__, typestore=store)
        odom_c = writer.add_connection("/odom", Odometry.__msgtype__, typestore=store)
        for n, (f, path) in enumerate(zip(frames, raw, strict=True)):
            ns = round(f.timestamp * 1e9)
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            msg = Image(header=header(f.timestamp, n), height=480, width=752, encoding="mono8",
                        is_bigendian=0, step=752, data=img.ravel())  # fmt: skip
            writer.write(image_c, ns, serialize(msg, Image.__msgtype__))
            cal = dict(header=header(f.timestamp, n), height=480, width=752, distortion_model="plumb_bob",
                       binning_x=0, binning_y=0, roi=roi)  # fmt: skip
            names = ("D", "K", "R", "P") if version == 1 else ("d", "k", "r", "p")
            cal.update(zip(names, (np.array(d), np.array(k), eye9, P), strict=True))
            writer.write(info_c, ns, serialize(Info(**cal), Info.__msgtype__))
            q = Rotation.from_matrix(f.gt_pose[:3, :3]).as_quat()
            x, y, z = f.gt_pose[:3, 3]
            pose = geo["Pose"](position=geo["Point"](x=x, y=y, z=z),
                               orientation=geo["Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))  # fmt: skip
            vec = geo["Vector3"](x=0.0, y=0.0, z=0.0)
            odom = Odometry(
                header=header(f.timestamp + 0.002, n), child_frame_id="cam0",
                pose=geo["PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=geo["TwistWithCovariance"](
                    twist=geo["Twist"](linear=vec, angular=vec), covariance=np.zeros(36)
                ),
            )  # fmt: skip
            writer.write(odom_c, ns + 2_000_000, serialize(odom, Odometry.__msgtype__))
    assert detect_format(bag) == "bag"
    seq = open_sequence(f"{bag}?odometry=/odom")
    assert seq.metadata["image_topic"] == "/cam0/image_raw"
    got = list(seq)
    assert [g.timestamp for g in got] == pytest.approx([f.timestamp for f in frames], abs=1e-9)
    _same_frames(got, frames, pose_key="odometry_pose")
    from slam.io import SequenceError

    with pytest.raises(SequenceError, match="no topic '/nope'"):
        open_sequence(f"{bag}?image=/nope")


def test_kitti_poses_printed_to_four_digits_come_back_rigid(tmp_path):
    from scipy.spatial.transform import Rotation

    from slam.io.kitti import read_kitti_poses

    rng = np.random.default_rng(3)
    R = Rotation.random(20, random_state=rng).as_matrix()
    rows = np.concatenate([R, rng.normal(size=(20, 3, 1))], axis=2).reshape(20, 12)
    path = tmp_path / "00.txt"
    path.write_text("".join(" ".join(f"{v:.4f}" for v in row) + "\n" for row in rows))
    poses = np.array(read_kitti_poses(path))
    Rs = poses[:, :3, :3]
    np.testing.assert_allclose(Rs.transpose(0, 2, 1) @ Rs, np.broadcast_to(np.eye(3), (20, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(Rs, R, atol=2e-4)  # the nearest rotation: within the printed digits
