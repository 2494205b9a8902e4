"""``slam run`` on real EuRoC frames end to end, and ``slam eval``: evo's figures, evo's semantics."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_dataset

# The sequence is a 4.7 s hover (2 cm of travel): keyframes every few millimetres give a graph.
KEYFRAMES = "[keyframes]\nmin_distance_m = 0.004\nmin_rotation_deg = 0.2\n"


def slam(*args):
    return subprocess.run([sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def euroc_run(tmp_path_factory):
    root = shared_dataset("euroc-v1-01-start")
    out = tmp_path_factory.mktemp("euroc")
    (out / "kf.toml").write_text(KEYFRAMES)
    res = slam(
        "run", str(root), "--odometry", "gt-noisy:0", "--config", str(out / "kf.toml"),
        "--out", str(out / "map.db"), "--json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return root, out, json.loads(res.stdout)


def test_slam_run_on_euroc_end_to_end(euroc_run):
    from slam.map.store import load_map

    _, out, s = euroc_run
    assert s["frames"] == 95 and s["keyframes"] >= 5
    data = load_map(out / "map.db")
    assert data.source.startswith("euroc:") and "odometry=gt-noisy:0" in data.source
    assert data.optimized_poses is not None and all(k.gt_pose is not None for k in data.keyframes)
    assert 0 < s["ate_odometry_m"] < 0.05


def _evo_ape(gt: Path, est: Path, tmp: Path, *flags) -> dict:
    from evo.tools import file_interface

    zipped = tmp / f"ape{'_'.join(flags)}.zip"
    evo_ape = Path(sys.executable).with_name("evo_ape")
    res = subprocess.run(
        [str(evo_ape), "tum", str(gt), str(est), *flags, "--save_results", str(zipped), "--no_warnings"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return file_interface.load_res_file(str(zipped)).stats


def test_eval_ate_equals_evo_ape_on_the_exported_trajectory(euroc_run, tmp_path):
    from evo.core.trajectory import PoseTrajectory3D
    from evo.tools import file_interface

    from slam.map.store import load_map

    root, out, _ = euroc_run
    est = tmp_path / "est.tum"
    assert slam("export", str(out / "map.db"), "--tum", str(est)).returncode == 0
    # evo gets the camera-frame ground truth: the body poses composed with T_BS (the map keeps it)
    body = file_interface.read_tum_trajectory_file(str(root / "groundtruth.txt"))
    T_BS = np.asarray(load_map(out / "map.db").metadata["body_T_camera"])
    cam = tmp_path / "gt_cam.tum"
    file_interface.write_tum_trajectory_file(
        str(cam), PoseTrajectory3D(poses_se3=[T @ T_BS for T in body.poses_se3], timestamps=body.timestamps)
    )
    se3 = None
    for align, flags in (("se3", ["-a"]), ("sim3", ["-as"]), ("none", [])):
        res = slam(
            "eval", str(out / "map.db"), "--gt", str(root / "groundtruth.txt"), "--align", align, "--json"
        )
        assert res.returncode == 0, res.stderr
        ours = json.loads(res.stdout)
        theirs = _evo_ape(cam, est, tmp_path, *flags)
        se3 = theirs if align == "se3" else se3
        assert ours["gt_frame"] == "body" and ours["alignment"] == align
        assert ours["ate_rmse_m"] == pytest.approx(theirs["rmse"], abs=1e-6)
        assert ours["ate_max_m"] == pytest.approx(theirs["max"], abs=1e-6)
        for key in ("ate_mean_m", "ate_median_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg"):
            assert np.isfinite(ours[key])
    # the camera-frame file, said to be one, gives the same figure
    same = json.loads(
        slam("eval", str(out / "map.db"), "--gt", str(cam), "--gt-frame", "camera", "--json").stdout
    )
    assert same["ate_rmse_m"] == pytest.approx(se3["rmse"], abs=1e-6)


def test_eval_rpe_equals_evo_rpe(euroc_run, tmp_path):
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D
    from evo.main_rpe import rpe

    from slam.map.store import load_map

    _, out, _ = euroc_run
    data = load_map(out / "map.db")
    stamps = [k.timestamp for k in data.keyframes]
    gt_file = tmp_path / "gt.tum"
    slam("export", str(out / "map.db"), "--tum-gt", str(gt_file))
    res = json.loads(
        slam("eval", str(out / "map.db"), "--gt", str(gt_file), "--gt-frame", "camera", "--json").stdout
    )
    ref = PoseTrajectory3D(poses_se3=[k.gt_pose for k in data.keyframes], timestamps=np.array(stamps))
    est = PoseTrajectory3D(poses_se3=data.optimized_poses, timestamps=np.array(stamps))
    est.align(ref)
    rot = rpe(ref, est, metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames)
    assert res["rpe_rot_rmse_deg"] == pytest.approx(rot.stats["rmse"], abs=1e-9)
    assert res["matched_poses"] == len(stamps)


def test_eval_bad_input_is_named(euroc_run, tmp_path):
    _, out, _ = euroc_run
    res = slam("eval", str(out / "map.db"), "--gt", str(tmp_path / "none.txt"))
    assert res.returncode == 2 and "none.txt: no such ground-truth file" in res.stderr
    bad = tmp_path / "bad.txt"
    bad.write_text("# t x y z qx qy qz qw\n1.0 0 0 0 0 0 0 1\n2.0 0 0 zero 0 0 0 1\n")
    res = slam("eval", str(out / "map.db"), "--gt", str(bad))
    assert res.returncode == 2 and f"{bad}:3: expected numbers" in res.stderr
    far = tmp_path / "far.txt"
    far.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n")
    res = slam("eval", str(out / "map.db"), "--gt", str(far), "--gt-frame", "camera")
    assert res.returncode == 2 and "match by timestamp" in res.stderr
