"""The rendered hallway: determinism, appearance, odometry drift, source strings, trajectory."""

from __future__ import annotations

import itertools
import json

import cv2
import numpy as np
import pytest

from geometry.se3 import invert
from slam.sim.hallway import (
    HallwayConfig,
    build_hallway_scene,
    hallway_layout,
    hallway_trajectory,
    make_hallway,
    parse_synthetic_source,
)

SMALL = HallwayConfig(size="small", resolution=(160, 120))


def first_frames(config: HallwayConfig, n: int = 3) -> list:
    return list(itertools.islice(iter(make_hallway(config)), n))


@pytest.fixture(scope="module")
def small_scene():
    return build_hallway_scene(SMALL)


def test_same_seed_same_sequence_other_seed_differs() -> None:
    a, b = first_frames(SMALL), first_frames(SMALL)
    c = first_frames(HallwayConfig(size="small", resolution=(160, 120), seed=1))
    for fa, fb in zip(a, b, strict=True):
        assert np.array_equal(fa.image, fb.image)
        assert np.array_equal(fa.depth, fb.depth)
        assert np.array_equal(fa.odometry_pose, fb.odometry_pose)
    assert any(not np.array_equal(fa.image, fc.image) for fa, fc in zip(a, c, strict=True))
    ta, tc = hallway_trajectory(SMALL), hallway_trajectory(HallwayConfig(size="small", seed=1))
    assert np.array_equal(ta.odometry_body, hallway_trajectory(SMALL).odometry_body)
    assert not np.allclose(ta.odometry_body[-1], tc.odometry_body[-1])


def test_resolution_does_not_change_trajectory_or_odometry() -> None:
    lo = hallway_trajectory(HallwayConfig(size="small", resolution=(320, 240)))
    hi = hallway_trajectory(HallwayConfig(size="small", resolution=(640, 480)))
    assert np.array_equal(lo.gt_poses, hi.gt_poses)
    assert np.array_equal(lo.odometry_poses, hi.odometry_poses)


def test_frames_carry_images_depth_and_poses() -> None:
    seq = make_hallway(SMALL)
    assert seq.name == "hallway" and len(seq) == seq.num_frames
    assert seq.source == "synthetic:hallway?seed=0&laps=2&size=small&resolution=160x120"
    frames = first_frames(SMALL, 2)
    traj = hallway_trajectory(SMALL)
    for i, f in enumerate(frames):
        assert f.index == i and f.timestamp == pytest.approx(0.1 * i)
        assert f.image.dtype == np.uint8 and f.image.shape == (120, 160)
        assert f.depth.dtype == np.float32 and np.isfinite(f.depth).all()
        assert f.camera == seq.camera
        assert np.allclose(f.gt_pose, traj.gt_poses[i])
        assert np.allclose(f.odometry_pose, traj.odometry_poses[i])
    assert np.allclose(frames[0].odometry_pose, frames[0].gt_pose)
    assert frames[0].image.std() > 10
    json.dumps(seq.metadata)  # plain JSON types only
    assert len(seq.metadata["lap"]) == seq.num_frames
    assert seq.wall_model is not None and len(seq.wall_model.walls) == 8


def test_frame_counts_and_timestamps() -> None:
    for config, per_lap in ((HallwayConfig(), (500, 600)), (HallwayConfig(size="small"), (240, 320))):
        traj = hallway_trajectory(config)
        n = len(traj.timestamps)
        assert np.allclose(traj.timestamps, np.arange(n) / 10.0)
        counts = np.bincount(traj.lap)
        assert len(counts) == config.laps and all(per_lap[0] <= c <= per_lap[1] for c in counts)
        assert np.all(np.diff(traj.lap) >= 0)
    assert len(hallway_trajectory(HallwayConfig(laps=3, size="small")).timestamps) > 1.4 * n


def test_path_stays_in_the_corridor_and_turns_smoothly() -> None:
    for config in (HallwayConfig(), HallwayConfig(size="small", seed=3)):
        traj = hallway_trajectory(config)
        model = make_hallway(config).wall_model
        xy = traj.gt_body[:, :2]
        dist = np.full(len(xy), np.inf)
        for w in model.walls:
            a, d = np.array(w.start), w.direction
            along = np.clip((xy - a) @ d, 0, w.length)
            dist = np.minimum(dist, np.linalg.norm(xy - (a + along[:, None] * d), axis=1))
        assert dist.min() > 0.8  # 2.2 m corridor, offsets below 0.2 m, corners cut by < 0.2 m
        outer = [w for w in model.walls if w.name.startswith("outer")]
        lo, hi = np.min([w.start for w in outer], axis=0), np.max([w.start for w in outer], axis=0)
        assert np.all((xy > lo) & (xy < hi))
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        assert steps.max() <= 0.1 + 1e-9 and steps.min() > 0.03
        assert np.degrees(np.abs(np.diff(traj.gt_body[:, 2]))).max() < 6.0
        lateral = np.abs(traj.lateral_offset)
        assert 0.08 < lateral.max() <= config.lateral_offset_max
        # The camera looks along the direction of travel.
        fwd = traj.gt_poses[:-1, :2, 2]
        move = np.diff(xy, axis=0) / steps[:, None]
        assert np.degrees(np.arccos(np.clip(np.sum(fwd * move, axis=1), -1, 1))).max() < 10.0
        heights = traj.gt_poses[:, 2, 3]
        assert np.allclose(heights, config.camera_height)


def test_odometry_drifts_at_least_a_metre_in_lap_two() -> None:
    traj = hallway_trajectory(HallwayConfig())
    lap1, lap2 = traj.drift_per_lap()
    assert lap2["final_error_m"] >= 1.0
    assert lap2["max_error_m"] > lap1["max_error_m"]
    assert lap1["final_error_m"] < 2.0 and lap2["final_error_m"] < 4.0


def test_noise_free_odometry_is_ground_truth() -> None:
    quiet = HallwayConfig(
        size="small",
        odo_scale_bias=0.0,
        odo_yaw_scale_bias=0.0,
        odo_sigma_d=0.0,
        odo_sigma_theta=0.0,
        odo_yaw_drift=0.0,
    )
    traj = hallway_trajectory(quiet)
    assert traj.position_error().max() < 1e-9
    assert np.allclose(traj.odometry_poses, traj.gt_poses, atol=1e-9)


def test_doors_identical_and_posters_distinct(small_scene) -> None:
    hs = small_scene
    assert len(hs.doors) >= 6 and len(hs.posters) >= 4
    tpm = SMALL.texels_per_metre
    door = hs.door_texture[:, ::-1]
    rows, cols = door.shape
    for d in hs.doors:
        tex = hs.scene.walls[d["wall_index"]].texture
        c0 = round(d["along"] * tpm - cols / 2)
        block = tex[tex.shape[0] - rows :, c0 : c0 + cols]
        if d["poster"] is None:
            assert np.array_equal(block, np.clip(door, 0, 1))
        else:
            # Below the poster (its bottom is at least 1.0 m up) the door is the same door.
            assert np.array_equal(block[-round(0.95 * tpm) :], np.clip(door, 0, 1)[-round(0.95 * tpm) :])
    small = [cv2.resize(p, (48, 48), interpolation=cv2.INTER_AREA).ravel() for p in hs.poster_textures]
    for p in small:
        assert p.std() > 0.2  # high contrast
    corr = np.corrcoef(np.array(small))
    assert np.abs(corr[~np.eye(len(small), dtype=bool)]).max() < 0.6
    # Doors and plain walls: textured versus smooth.
    assert hs.door_texture.std() > 0.05
    plain = hs.scene.walls[0].texture[50:200, 10:60]
    assert plain.std() < 0.02


def test_default_layout_has_enough_doors_and_posters() -> None:
    config = HallwayConfig()
    _, doors, posters = hallway_layout(config)
    assert len(doors) >= 12 and len(posters) >= 6
    assert {d["side"] for d in doors} == {"inner", "outer", "end"}
    s = np.sort([p["path_s"] for p in posters])
    lap = hallway_trajectory(config).lap_length
    assert np.diff(np.r_[s, s[0] + lap]).max() <= 9.0
    for p in posters:
        assert p["bottom"] >= 1.0 and p["bottom"] + p["height"] <= 1.95 and 0.6 <= p["width"] <= 0.75
    # Every corridor-end door, seen head-on while approaching a corner, carries a poster.
    assert all(d["poster"] is not None for d in doors if d["side"] == "end")


def test_posters_render_where_the_metadata_puts_them() -> None:
    seq = make_hallway(SMALL)
    posters = seq.metadata["posters"]
    seen = 0
    for f in itertools.islice(iter(seq), 0, 200, 10):
        for p in posters:
            pc = (invert(f.gt_pose) @ np.append(p["center"], 1.0))[:3]
            if pc[2] < 0.5:
                continue
            uv, z = f.camera.project(pc[None])
            if not f.camera.contains(uv, margin=2)[0]:
                continue
            u, v = np.round(uv[0]).astype(int)
            assert f.depth[v, u] < 1.05 * z[0]  # nothing is seen through a poster's wall
            if f.depth[v, u] > 0.95 * z[0]:  # not hidden behind another wall: the poster is there
                seen += 1
                corners = (invert(f.gt_pose) @ np.c_[p["corners"], np.ones(4)].T)[:3].T
                cuv, _ = f.camera.project(corners)
                (u0, v0), (u1, v1) = np.clip(cuv.min(0), 0, None).astype(int), cuv.max(0).astype(int)
                if (u1 - u0) * (v1 - v0) >= 100:
                    assert f.image[v0 : v1 + 1, u0 : u1 + 1].std() > 20  # a poster is high-contrast
    assert seen >= 5


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("synthetic:hallway", HallwayConfig()),
        ("synthetic:hallway?", HallwayConfig()),
        (
            "synthetic:hallway?seed=3&laps=3&size=small&resolution=640x480",
            HallwayConfig(seed=3, laps=3, size="small", resolution=(640, 480)),
        ),
        ("synthetic:hallway?hfov_deg=90&odo_yaw_drift=0", HallwayConfig(hfov_deg=90.0, odo_yaw_drift=0.0)),
    ],
)
def test_parse_source(text: str, expected: HallwayConfig) -> None:
    config = parse_synthetic_source(text)
    assert config == expected
    assert parse_synthetic_source(config.source) == config


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("synthetic:hallway?color=red", "unknown key 'color'"),
        ("synthetic:hallway?seed=abc", "bad value 'abc' for 'seed'"),
        ("synthetic:hallway?laps=1", "laps must be an integer >= 2"),
        ("synthetic:hallway?laps=2.5", "bad value '2.5' for 'laps'"),
        ("synthetic:hallway?laps=2&first_lap=2", "first_lap must be an integer in"),
        ("synthetic:hallway?size=huge", "size must be one of"),
        ("synthetic:hallway?resolution=640", "bad value '640' for 'resolution'"),
        ("synthetic:hallway?resolution=0x480", "resolution must be"),
        ("synthetic:hallway?seed", "expected key=value"),
        ("synthetic:hallway?seed=1&seed=2", "given twice"),
        ("synthetic:corridor", "unknown synthetic sequence 'corridor'"),
        ("hallway", "not a synthetic source"),
    ],
)
def test_parse_source_errors(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("?", r"\?").replace(".", r"\.")):
        parse_synthetic_source(text)


def test_a_later_lap_alone_is_the_same_building_in_a_frame_of_its_own() -> None:
    whole = make_hallway(HallwayConfig(seed=1, laps=3, size="small", resolution=(160, 120)))
    third = make_hallway(parse_synthetic_source(
        "synthetic:hallway?seed=1&laps=3&first_lap=2&size=small&resolution=160x120"
    ))  # fmt: skip
    assert set(third.metadata["lap"]) == {2}
    offset = whole.num_frames - third.num_frames
    assert whole.metadata["lap"][offset - 1] == 1 and whole.metadata["lap"][offset] == 2
    a = list(itertools.islice(whole.frames(), offset, offset + 3))
    b = list(itertools.islice(third.frames(), 3))
    for fa, fb in zip(a, b, strict=True):
        assert np.array_equal(fa.image, fb.image) and np.allclose(fa.gt_pose, fb.gt_pose)
    # odometry: the same steps, from the identity (the robot does not know where it starts)
    assert np.allclose(b[0].odometry_pose, np.eye(4))
    step_a = invert(a[0].odometry_pose) @ a[2].odometry_pose
    step_b = invert(b[0].odometry_pose) @ b[2].odometry_pose
    assert np.allclose(step_a, step_b, atol=1e-9) and b[0].index == 0
