"""Odometry from a sequence's own cameras: ``--odometry rgbd`` (KLT + depth + PnP) on TUM RGB-D and
``--odometry stereo`` on EuRoC and a KITTI layout, chosen without ``--odometry`` when the sequence
has no odometry of its own."""

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_dataset, write_kitti_hallway

ROOT = Path(__file__).resolve().parents[1]
TUM = "rgbd_dataset_freiburg1_rpy-start"
EUROC = "euroc-v1-01-start"


def rpe_1s(gt: list, est: list, stamps: list) -> float:
    """Translation RMSE of evo's RPE over 1 s (evo counts the delta in frames: 1 s of frames)."""
    from evo.core import metrics
    from evo.main_rpe import rpe

    from slam.evaluation.trajectory import evo_trajectory

    frames = round(1.0 / np.median(np.diff(stamps)))
    res = rpe(evo_trajectory(gt, stamps), evo_trajectory(est, stamps), metrics.PoseRelation.translation_part,
              delta=frames, delta_unit=metrics.Unit.frames, all_pairs=False)  # fmt: skip
    return float(res.stats["rmse"])


def _trajectories(frames):
    return [f.gt_pose for f in frames], [f.odometry_pose for f in frames], [f.timestamp for f in frames]


@pytest.fixture(scope="module")
def euroc():
    return shared_dataset(EUROC)


def test_feature_rgbd_on_tum_is_chosen_without_a_flag_and_as_good_as_dense():
    from geometry.se3 import rotation_angle
    from slam.evaluation.trajectory import ate_rmse
    from slam.io import open_sequence

    seq = open_sequence(str(shared_dataset(TUM)))  # no odometry of its own, depth: rgbd
    assert seq.metadata["odometry"] == "rgbd" and seq.source.endswith("?odometry=rgbd")
    frames = list(seq)
    assert len(frames) == 150
    gt, odo, ts = _trajectories(frames)
    np.testing.assert_allclose(odo[0], gt[0], atol=1e-9)  # chained from the first true pose
    ate = ate_rmse(gt, odo, ts)
    # measured: 0.048 m; Open3D's dense odometry (rgbd-dense) 0.048 m on the same frames, 20-35x slower
    # (docs/benchmarks.md).  The camera mostly turns: a constant pose scores 0.079 m, so the
    # rotation, not ATE, tells odometry from none: 3.7 deg RMSE from the first true pose (dense
    # 4.0 deg, a constant pose 49 deg)
    assert ate < 0.065, ate
    assert ate < ate_rmse(gt, [odo[0]] * len(odo), ts)
    angles = [rotation_angle(np.linalg.inv(a) @ b) for a, b in zip(gt, odo, strict=True)]
    rot = np.degrees(np.sqrt(np.mean(np.square(angles))))
    assert rot < 6.0, rot


def test_stereo_on_euroc_is_chosen_without_a_flag_and_drifts_under_5cm_a_second(euroc):
    from slam.evaluation.trajectory import ate_rmse
    from slam.io import open_sequence

    seq = open_sequence(str(euroc))
    assert seq.metadata["odometry"] == "stereo" and seq.metadata["second_camera"] == "mav0/cam1"
    frames = list(seq)
    assert len(frames) == 95
    gt, odo, ts = _trajectories(frames)
    np.testing.assert_allclose(odo[0], gt[0], atol=1e-9)
    # the poses are the frames' (unrectified cam0) camera: 1 s apart they agree with the truth
    rpe = rpe_1s(gt, odo, ts)
    assert rpe < 0.05, rpe  # the target; measured 0.8 mm (the hover moves 2.3 cm in 4.7 s)
    assert rpe < 0.005, rpe
    assert ate_rmse(gt, odo, ts) < 0.005


def test_stereo_depth_of_the_rectified_pair_is_metric(euroc):
    """Corners of a EuRoC frame get stereo depth along the rectified rows; the rectified baseline
    is the distance between the two T_BS's cameras."""
    from slam.io import open_sequence
    from slam.visual_odometry.stereo import StereoPoints
    from slam.visual_odometry.tracking import TrackerConfig

    seq = open_sequence(str(euroc), odometry="gt")
    rig = seq.stereo()
    assert rig.baseline == pytest.approx(0.110, abs=0.002)  # the VI-Sensor's 11 cm
    frame = next(iter(seq))
    points = StereoPoints(rig, frame.camera, TrackerConfig())
    assert points.baseline == pytest.approx(rig.baseline, rel=1e-6)
    import cv2

    corners = cv2.goodFeaturesToTrack(frame.image, 300, 0.01, 12).reshape(-1, 2)
    X = points(frame, corners)
    ok = np.isfinite(X).all(axis=1)
    assert ok.mean() > 0.4  # measured 0.5: the others leave the rectified view or their row
    # the wall of V1_01's room the hovering camera faces: measured 2.00 m on the first frames
    # (10-90 %: 1.42-2.35 m); each point projects back onto its corner (the frame's camera)
    assert np.median(X[ok, 2]) == pytest.approx(2.0, abs=0.2)
    uv, _ = frame.camera.project(X[ok])
    np.testing.assert_allclose(uv, corners[ok], atol=1e-3)


def test_slam_run_without_odometry_runs_stereo_and_says_so(euroc, tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "slam.cli", "run", str(euroc), "--out", str(tmp_path / "m.db"), "--json"],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["odometry"] == "stereo" and summary["frames"] == 95


def _kitti_from_euroc(euroc: Path, out: Path, frames: int = 40) -> tuple[Path, list]:
    """EuRoC's first frames rectified and written as a KITTI sequence (image_0, image_1, calib.txt
    with P0/P1, times.txt, poses.txt of the rectified left camera)."""
    import cv2

    from geometry.stereo import rectify
    from slam.io import open_sequence

    seq = open_sequence(str(euroc), odometry="gt")
    rig = seq.stereo()
    rect = rectify(
        rig.left_K, rig.left_distortion, rig.right_K, rig.right_distortion, rig.size, rig.left_T_right
    )
    size = rig.size
    left_maps = cv2.initUndistortRectifyMap(seq.camera.K, None, rect.R1, rect.P1, size, cv2.CV_32FC1)
    right_maps = cv2.initUndistortRectifyMap(
        rig.right_K, np.asarray(rig.right_distortion), rect.R2, rect.P2, size, cv2.CV_32FC1
    )
    (out / "image_0").mkdir(parents=True)
    (out / "image_1").mkdir()
    cam_T_rect = np.eye(4)
    cam_T_rect[:3, :3] = rect.R1.T
    times, poses = [], []
    for i, f in zip(range(frames), seq, strict=False):
        cv2.imwrite(str(out / f"image_0/{i:06d}.png"), cv2.remap(f.image, *left_maps, cv2.INTER_LINEAR))
        cv2.imwrite(str(out / f"image_1/{i:06d}.png"),
                    cv2.remap(rig.right_image(f), *right_maps, cv2.INTER_LINEAR))  # fmt: skip
        times.append(f"{f.timestamp - 1403715273.0:.6f}")
        poses.append(f.gt_pose @ cam_T_rect)
    (out / "times.txt").write_text("\n".join(times) + "\n")
    (out / "calib.txt").write_text(
        "".join(f"{name}: " + " ".join(f"{v:.12e}" for v in P.ravel()) + "\n"
                for name, P in (("P0", rect.P1), ("P1", rect.P2)))
    )  # fmt: skip
    (out / "poses.txt").write_text(
        "".join(" ".join(f"{v:.9f}" for v in T[:3].ravel()) + "\n" for T in poses)
    )  # fmt: skip
    return out, poses


def test_stereo_on_euroc_rectified_into_a_kitti_layout(euroc, tmp_path):
    from slam.io import open_sequence

    root, truth = _kitti_from_euroc(euroc, tmp_path / "seq")
    seq = open_sequence(str(root))  # no odometry.txt, image_1 beside image_0: stereo
    assert seq.metadata["format"] == "kitti" and seq.metadata["odometry"] == "stereo"
    frames = list(seq)
    gt, odo, ts = _trajectories(frames)
    np.testing.assert_allclose(gt[-1], truth[-1], atol=1e-6)
    assert rpe_1s(gt, odo, ts) < 0.005
    end = np.linalg.norm(odo[-1][:3, 3] - gt[-1][:3, 3])
    assert end < 0.005, end


def test_stereo_on_a_rendered_kitti_layout_in_motion(tmp_path):
    """The small hallway rendered as a KITTI stereo pair (12 cm baseline, 320x240, 6 s of driving
    with a turn), exact ground truth: stereo odometry follows the motion."""
    from slam.io import open_sequence

    n, baseline = 60, 0.12
    root = tmp_path / "hall"
    write_kitti_hallway(root, n, baseline)
    seq = open_sequence(str(root))
    assert seq.metadata["odometry"] == "stereo" and seq.stereo().baseline == pytest.approx(baseline)
    frames = list(seq)
    gt, odo, _ = _trajectories(frames)
    travelled = np.sum(np.linalg.norm(np.diff([T[:3, 3] for T in gt], axis=0), axis=1))
    assert travelled > 5.5
    end = np.linalg.norm(odo[-1][:3, 3] - gt[-1][:3, 3])
    # measured 0.15 m after 5.9 m (2.5 %; few corners on the hallway's plain walls, depth to 8 m
    # from 12 cm); feature RGB-D odometry with exact depth: 0.06 m
    assert end < 0.3, end


def test_stereo_and_rgbd_errors_name_the_problem(euroc, tmp_path):
    import shutil

    from slam.io import SequenceError, open_sequence

    mono = tmp_path / "mono"
    (mono / "mav0").mkdir(parents=True)
    shutil.copytree(euroc / "mav0" / "cam0", mono / "mav0" / "cam0")
    shutil.copy(euroc / "groundtruth.txt", mono)
    with pytest.raises(SequenceError, match=r"--odometry stereo needs a second camera \(mav0/cam1\)"):
        open_sequence(str(mono), odometry="stereo")
    # monocular without odometry: status 2 listing the sources, as before
    with pytest.raises(SequenceError, match="no odometry") as err:
        open_sequence(str(mono))
    assert "gt-noisy:SEED" in str(err.value) and "stereo" in str(err.value)
    with pytest.raises(SequenceError, match="needs depth images"):
        open_sequence(str(euroc), odometry="rgbd")
    with pytest.raises(SequenceError, match="unknown stereo odometry parameter 'corners'"):
        open_sequence(str(euroc), odometry="stereo?corners=3")
    with pytest.raises(SequenceError, match="max_corners must be an integer"):
        open_sequence(str(euroc), odometry="stereo?max_corners=3.5")
    # a second camera without its calibration: named when stereo odometry is asked for
    broken = tmp_path / "broken"
    shutil.copytree(euroc / "mav0", broken / "mav0")
    (broken / "mav0" / "cam1" / "sensor.yaml").unlink()
    with pytest.raises(SequenceError, match=r"cam1/sensor\.yaml: missing calibration of the second camera"):
        open_sequence(str(broken), odometry="stereo")


def test_tracking_loss_keeps_the_previous_motion_with_a_warning(caplog):
    """A blank frame in the middle of the rendered hallway: too few inliers, the previous motion
    is assumed (with a warning) and the tracker recovers on the next frames."""
    import dataclasses

    from slam.sim.hallway import HallwayConfig, make_hallway
    from slam.visual_odometry.rgbd import rgbd_frames
    from slam.visual_odometry.tracking import TrackerConfig

    seq = make_hallway(HallwayConfig(size="small", resolution=(320, 240)))
    frames = [f for f, _ in zip(seq, range(20), strict=False)]
    frames[10] = dataclasses.replace(frames[10], image=np.zeros_like(frames[10].image))
    stats: dict = {}
    with caplog.at_level(logging.WARNING, logger="slam.visual_odometry"):
        out = list(rgbd_frames(iter(frames), TrackerConfig(), stats))
    assert stats["failures"] >= 1
    assert any("frame 10" in r.message and "previous motion is assumed" in r.message for r in caplog.records)
    step = np.linalg.inv(out[9].odometry_pose) @ out[10].odometry_pose
    before = np.linalg.inv(out[8].odometry_pose) @ out[9].odometry_pose
    np.testing.assert_allclose(step, before, atol=1e-9)  # constant velocity through the blank frame
    end = np.linalg.norm(out[-1].odometry_pose[:3, 3] - out[-1].gt_pose[:3, 3])
    assert end < 0.1, end
