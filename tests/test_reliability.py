"""Bad input: every case names the file (and line), skips the frame or stops with status 2, and
never loses what the map file has committed (docs/formats.md, "Reliability")."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from conftest import shared_dataset

N = 12
KEYFRAMES = "[keyframes]\nmin_distance_m = 0.002\nmin_rotation_deg = 0.1\n"


def slam(*args):
    return subprocess.run([sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True)


@pytest.fixture
def euroc_copy(tmp_path):
    """The first N frames of the shared EuRoC sequence in their EuRoC layout, to be damaged."""
    src = shared_dataset("euroc-v1-01-start")
    root = tmp_path / "euroc"
    cam = root / "mav0" / "cam0"
    (cam / "data").mkdir(parents=True)
    lines = (src / "mav0/cam0/data.csv").read_text().splitlines()
    rows = lines[1 : N + 1]
    (cam / "data.csv").write_text("\n".join([lines[0], *rows]) + "\n")
    for row in rows:
        name = row.split(",")[1]
        (cam / "data" / name).write_bytes((src / "mav0/cam0/data" / name).read_bytes())
    (cam / "sensor.yaml").write_bytes((src / "mav0/cam0/sensor.yaml").read_bytes())
    (root / "groundtruth.txt").write_bytes((src / "groundtruth.txt").read_bytes())
    return root


def _csv(root):
    return root / "mav0" / "cam0" / "data.csv"


def _images(root):
    return sorted((root / "mav0" / "cam0" / "data").glob("*.png"))


def test_missing_and_corrupt_images_are_skipped_and_named(euroc_copy, tmp_path):
    images = _images(euroc_copy)
    images[3].unlink()
    images[7].write_bytes(b"\x89PNG\r\n\x1a\n not really")
    res = slam("run", str(euroc_copy), "--odometry", "gt-noisy:0", "--out", str(tmp_path / "m.db"), "--json")
    assert res.returncode == 0, res.stderr
    assert f"{images[3]}: image file missing; frame skipped" in res.stderr
    assert f"{images[7]}: image file unreadable" in res.stderr
    assert json.loads(res.stdout)["frames"] == N - 2
    quiet = slam("run", str(euroc_copy), "--odometry", "gt", "--out", str(tmp_path / "q.db"), "--quiet")
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_frames_without_ground_truth_are_skipped_for_gt_noisy(euroc_copy, tmp_path):
    gt = euroc_copy / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    gt.write_text("\n".join(lines[: 1 + N - 3]) + "\n")  # the last three frames have no pose
    res = slam("run", str(euroc_copy), "--odometry", "gt-noisy:0", "--out", str(tmp_path / "m.db"), "--json")
    assert res.returncode == 0, res.stderr
    assert res.stderr.count("no ground-truth pose to derive odometry from; frame skipped") == 3
    assert json.loads(res.stdout)["frames"] == N - 3


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("swap", "data.csv:4: timestamp 1403715273312143104 is not after the previous one"),
        ("garble", "data.csv:3: expected 'timestamp_ns,filename'"),
        ("empty", "data.csv: empty sequence (no frames listed)"),
        ("no-calibration", "sensor.yaml: missing calibration"),
        ("gt-out-of-order", "groundtruth.txt: timestamps out of order at data row 3"),
        ("all-corrupt", "data.csv: empty sequence (none of its 12 images could be read)"),
    ],
)
def test_bad_sequences_stop_with_status_2_naming_the_file(euroc_copy, tmp_path, damage, message):
    csv = _csv(euroc_copy)
    lines = csv.read_text().splitlines()
    if damage == "swap":
        lines[2], lines[3] = lines[3], lines[2]
    elif damage == "garble":
        lines[2] = "1403715273312143104;oops.png"
    elif damage == "empty":
        lines = lines[:1]
    elif damage == "no-calibration":
        (euroc_copy / "mav0/cam0/sensor.yaml").unlink()
    elif damage == "gt-out-of-order":
        gt = (euroc_copy / "groundtruth.txt").read_text().splitlines()
        gt[2], gt[3] = gt[3], gt[2]
        (euroc_copy / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    elif damage == "all-corrupt":
        for p in _images(euroc_copy):
            p.write_bytes(b"")
    csv.write_text("\n".join(lines) + "\n")
    res = slam("run", str(euroc_copy), "--odometry", "gt-noisy:0", "--out", str(tmp_path / "m.db"))
    assert res.returncode == 2, res.stderr
    assert message in res.stderr


def test_format_override_and_missing_calibration_elsewhere(euroc_copy, tmp_path):
    from slam.io import SequenceError, open_sequence

    with pytest.raises(SequenceError, match="not a EuRoC folder"):
        open_sequence(str(tmp_path), fmt="euroc")
    folder = tmp_path / "frames"
    folder.mkdir()
    for p in _images(euroc_copy)[:3]:
        (folder / p.name).write_bytes(p.read_bytes())
    with pytest.raises(SequenceError, match=r"frames: missing calibration: give .*\?calib=FILE"):
        open_sequence(str(folder))
    # forced as a folder, a EuRoC tree has no images at its top
    with pytest.raises(SequenceError, match="empty sequence"):
        open_sequence(str(euroc_copy), fmt="folder")


def _committed(db) -> dict:
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            return dict(conn.execute("SELECT key, value FROM meta"))
        finally:
            conn.close()
    except sqlite3.Error:
        return {}


def test_sigkill_leaves_a_map_that_opens_with_the_committed_stages(tmp_path):
    """Killed in the front end, after the run info was committed: the map opens, holds the run
    info and says it is incomplete; inspect reads it."""
    from slam.map.store import load_map

    root = shared_dataset("euroc-v1-01-start")
    (tmp_path / "kf.toml").write_text(KEYFRAMES)
    db = tmp_path / "m.db"
    proc = subprocess.Popen(
        [sys.executable, "-m", "slam.cli", "run", str(root), "--odometry", "gt-noisy:0",
         "--config", str(tmp_path / "kf.toml"), "--out", str(db)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while "camera" not in _committed(db):
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "the run info was never committed"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    data = load_map(db)
    assert data.source.endswith("?odometry=gt-noisy:0") and data.camera.width == 752
    assert _committed(db)["complete"] == "false"
    res = slam("inspect", str(db))
    assert res.returncode == 0, res.stderr
    assert "incomplete" in res.stdout
    # the report and the JSON of what there is (no keyframes yet: the report's top view crashed)
    res = slam("inspect", str(db), "--json", "--report", str(tmp_path / "report"))
    assert res.returncode == 0, res.stderr
    status = json.loads(res.stdout)
    assert status["complete"] is False and status["written"] in ("run info", "front end")
    assert (tmp_path / "report" / "index.html").is_file() and (tmp_path / "report" / "top_view.png").is_file()
