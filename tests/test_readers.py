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

    with pytest.raises(SequenceError) as err:
        open_sequence(str(euroc))
    msg = str(err.value)
    assert "no odometry" in msg and "gt-noisy:SEED" in msg and "--odometry" in msg and "TUM" in msg
    with pytest.raises(SequenceError, match="unknown drift parameter 'sigma'"):
        open_sequence(str(euroc), odometry="gt-noisy:0?sigma=1")
    with pytest.raises(SequenceError, match="no such file"):
        open_sequence(str(euroc), odometry="nowhere.txt")


def test_gt_noisy_odometry_is_seeded_and_drifts_per_the_model(euroc):
    from geometry.se3 import invert
    from slam.io import open_sequence
    from slam.odometry import DriftModel, noisy_trajectory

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
