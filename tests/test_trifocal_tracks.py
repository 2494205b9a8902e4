"""The trifocal check in mode "tracks" inside the front end: tensors from the frames' point tracks."""

import cv2
import numpy as np
import pytest

from geometry.camera import PinholeCamera
from slam.config import RunConfig
from slam.frontend import Frontend
from slam.io import open_sequence
from slam.map.store import load_map
from slam.pipeline import run_sequence

SMALL = "synthetic:hallway?size=small&laps=2&seed=0"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("trifocal")
    result = {}
    for mode in ("poses", "tracks"):
        cfg = RunConfig()
        cfg.frontend.trifocal = mode
        # the tensor checks triangulated candidates: placed from the rendered depth, a candidate is
        # checked by depth instead (tests/test_depth_landmarks.py)
        cfg.frontend.landmark_depth = "triangulate"
        r = run_sequence(open_sequence(SMALL), out / f"{mode}.db", cfg)
        result[mode] = (out / f"{mode}.db", r.summary)
    return result


@pytest.mark.slow
def test_tracks_mode_learns_and_closes_loops_like_poses_mode(runs):
    _, poses = runs["poses"]
    _, tracks = runs["tracks"]
    assert tracks["trifocal"] == "tracks" and poses["trifocal"] == "poses"
    # Measured (seed 0): 100 / 101 landmarks, 38 / 39 closures, precision 1.0, ATE 0.0330 m both.
    assert tracks["landmarks"] == pytest.approx(poses["landmarks"], rel=0.1)
    assert tracks["loop_closures_accepted"] == pytest.approx(poses["loop_closures_accepted"], rel=0.15)
    assert tracks["loop_precision"] == 1.0
    assert tracks["revisited_stretches_closed"] == tracks["revisited_stretches"]
    assert tracks["ate_optimized_m"] <= 1.2 * poses["ate_optimized_m"]


@pytest.mark.slow
def test_tracks_mode_rejections_are_in_the_map_with_their_error(runs):
    path, s = runs["tracks"]
    rejections = load_map(path).trifocal_rejections
    # Measured: 7 rejected (21.5-121 px; mode "poses" rejects the same 7 and a borderline 7.3 px one).
    assert len(rejections) == s["frontend_stats"]["trifocal_rejected"] >= 4
    for r in rejections:
        assert r["mode"] == "tracks" and r["median_px"] > 3.0 and "rejected: median" in r["reason"]
        # the tensor came from the tracks (estimated here, or cached from an earlier candidate)
        assert "track triplets" in r["reason"] or "given tensor" in r["reason"]
    assert any("track triplets" in r["reason"] for r in rejections)
    poses_path, _ = runs["poses"]
    by_poses = {(r["keyframe"], tuple(r["views"])) for r in load_map(poses_path).trifocal_rejections}
    by_tracks = {(r["keyframe"], tuple(r["views"])) for r in rejections}
    assert len(by_tracks & by_poses) >= 0.7 * len(by_tracks)  # mostly the same wrong tracks


def test_unknown_trifocal_mode_is_named():
    cfg = RunConfig()
    cfg.frontend.trifocal = "on"
    with pytest.raises(ValueError, match=r"unknown trifocal check 'on'.*tracks"):
        Frontend(PinholeCamera(300.0, 300.0, 159.5, 119.5, 320, 240), cfg)


def test_frame_tracks_follow_a_translated_image():
    """Corners of a textured image shifted 1 px a frame come back as exact triplets per keyframe."""
    from slam.frontend.point_tracks import FrameTracks

    rng = np.random.default_rng(0)
    base = (rng.random((60, 80)) * 255).astype(np.uint8)
    base = cv2.resize(base, (320, 240), interpolation=cv2.INTER_CUBIC)
    flow = FrameTracks()
    for t in range(7):  # keyframes at frames 0, 3, 6
        image = np.roll(base, t, axis=1)
        flow.frame(image)
        if t % 3 == 0:
            flow.keyframe(t // 3, image)
    (key, (a, b, c)), *_ = flow.triplets.items()
    assert key == (0, 1, 2) and len(a) >= 100
    inside = (a[:, 0] > 10) & (a[:, 0] < 300)
    assert np.abs(b[inside] - a[inside] - [3, 0]).max() < 0.1
    assert np.abs(c[inside] - a[inside] - [6, 0]).max() < 0.1


@pytest.mark.slow
def test_tracks_mode_does_not_depend_on_the_odometry():
    """Odometry whose heading errs by 0.5 deg a frame: mode "poses" then rejects good candidates,
    mode "tracks" (tensors from the images alone) does not."""
    from dataclasses import replace

    frames = []
    for f in open_sequence(SMALL):
        frames.append(f)
        if f.index >= 199:
            break
    rejected = {}
    for mode in ("poses", "tracks"):
        cfg = RunConfig()
        cfg.frontend.trifocal, cfg.loops.enabled = mode, False
        fe = Frontend(frames[0].camera, cfg)
        for f in frames:
            a = np.radians(0.5) * f.index  # yaw about the camera's y axis, growing
            R = np.eye(4)
            R[[0, 0, 2, 2], [0, 2, 0, 2]] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
            fe.process(replace(f, odometry_pose=f.odometry_pose @ R))
        fe.finish()
        rejected[mode] = fe.stats["trifocal_rejected"]
    # Measured (frames 0-199): poses 46, tracks 2 (with the true odometry: 5 and 4).
    assert rejected["poses"] >= 20 and rejected["tracks"] <= 8
