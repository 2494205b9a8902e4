"""``--odometry rgbd`` (feature-based: KLT, depth, PnP) and ``rgbd-dense`` (Open3D's dense RGB-D
odometry) on a TUM RGB-D layout of the rendered hallway."""

import cv2
import numpy as np
import pytest

from slam.io.tum import DEPTH_SCALE
from slam.sim.hallway import HallwayConfig, make_hallway

FRAMES = 40  # 4 m along the first straight at 10 Hz


def _tum_line(t: float, T: np.ndarray) -> str:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w, TUM's order
    return f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q))


@pytest.fixture(scope="module")
def tum_hallway(tmp_path_factory):
    """The small hallway's first frames as a TUM RGB-D folder: grey PNGs, 16-bit depth PNGs at
    5000 per metre (the depth stamps 5 ms after the images, to be associated), ground truth
    and a one-line calibration file; returns the folder and the true poses."""
    root = tmp_path_factory.mktemp("tum_hallway")
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    seq = make_hallway(HallwayConfig(size="small", resolution=(320, 240)))
    rgb, depth, gt, poses = ["# rgb"], ["# depth"], ["# ground truth"], []
    for f, _ in zip(seq, range(FRAMES), strict=False):
        t = 1000.0 + f.timestamp
        cv2.imwrite(str(root / f"rgb/{t:.6f}.png"), f.image)
        quanta = np.round(f.depth * DEPTH_SCALE).astype(np.uint16)
        cv2.imwrite(str(root / f"depth/{t + 0.005:.6f}.png"), quanta)
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth.append(f"{t + 0.005:.6f} depth/{t + 0.005:.6f}.png")
        gt.append(_tum_line(t, f.gt_pose))
        poses.append(f.gt_pose)
    for name, lines in (("rgb.txt", rgb), ("depth.txt", depth), ("groundtruth.txt", gt)):
        (root / name).write_text("\n".join(lines) + "\n")
    c = seq.camera
    (root / "calibration.txt").write_text(f"{c.fx} {c.fy} {c.cx} {c.cy}\n")
    return root, poses


@pytest.mark.parametrize("source", ["rgbd", "rgbd-dense"])
def test_rgbd_odometry_drifts_little_over_four_metres(tum_hallway, source):
    from geometry.se3 import invert
    from slam.io import open_sequence

    root, truth = tum_hallway
    seq = open_sequence(str(root), odometry=source)
    assert seq.metadata["has_depth"] and seq.source.endswith(f"?odometry={source}")
    frames = list(seq)
    assert len(frames) == FRAMES and all(f.depth is not None for f in frames)
    odo = np.array([f.odometry_pose for f in frames])
    np.testing.assert_allclose(odo[0], truth[0], atol=1e-9)  # chained from the first true pose
    travelled = np.sum(np.linalg.norm(np.diff([T[:3, 3] for T in truth], axis=0), axis=1))
    assert travelled > 3.5
    end_error = np.linalg.norm(odo[-1, :3, 3] - truth[-1][:3, 3])
    # measured: rgbd-dense 0.042 m after 3.9 m (1.1 %; Open3D's default 4 m depth range gives
    # 2.1 m, a wrong frame convention metres), rgbd 0.030 m
    assert end_error < 0.12, end_error
    steps = [np.linalg.norm((invert(odo[k - 1]) @ odo[k])[:3, 3]) for k in range(1, FRAMES)]
    np.testing.assert_allclose(steps, 0.1, atol=0.03)  # the robot drives at 1 m/s, 10 Hz
    rel = invert(odo[-1]) @ truth[-1]
    angle = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 3.0, angle


def test_rgbd_odometry_needs_depth(tum_hallway, tmp_path):
    import shutil

    from slam.io import SequenceError, open_sequence

    root, _ = tum_hallway
    no_depth = tmp_path / "no_depth"
    shutil.copytree(root, no_depth, ignore=shutil.ignore_patterns("depth*"))
    with pytest.raises(SequenceError, match="needs depth images") as err:
        open_sequence(str(no_depth), odometry="rgbd")
    assert "gt-noisy:SEED" in str(err.value)
    with pytest.raises(SequenceError, match="needs depth images"):
        open_sequence(str(no_depth), odometry="rgbd-dense")
    for source in ("rgbd?depth=3", "rgbd-dense?depth=3"):
        with pytest.raises(SequenceError, match="unknown RGB-D odometry parameter 'depth'"):
            open_sequence(str(root), odometry=source)
    # the old rgbd?key=value: depth_min/depth_max are settings of both; Open3D's own name rgbd-dense
    assert open_sequence(str(root), odometry="rgbd?depth_max=5").metadata["odometry"] == "rgbd?depth_max=5"
    assert open_sequence(str(root), odometry="rgbd-dense?depth_diff_max=0.05").metadata["has_odometry"]
    with pytest.raises(SequenceError, match="depth_diff_max is a setting of rgbd-dense"):
        open_sequence(str(root), odometry="rgbd?depth_diff_max=0.05")
