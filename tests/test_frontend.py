"""Stage 1, the front end (slam.frontend.tracker): keyframe selection, what a keyframe's
observation holds, and when landmark candidates become landmarks.

The rendered frames are the first 50 of the small hallway (11 keyframes), rendered once.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from geometry.camera import PinholeCamera
from geometry.se3 import planar_pose
from landmarks.verify import corner_strength, patch_corners
from slam.config import KeyframeConfig, RunConfig
from slam.frontend import Frontend, KeyframeObservation, select_keyframe
from slam.io.sequence import Frame
from slam.sim.hallway import HallwayConfig, make_hallway

NUM_FRAMES = 40


@pytest.fixture(scope="module")
def hallway():
    """The camera and the first frames of the small hallway (seed 0)."""
    seq = make_hallway(HallwayConfig(seed=0, laps=2, size="small"))
    return seq.camera, list(itertools.islice(iter(seq), NUM_FRAMES))


def _config(min_views: int = 3) -> RunConfig:
    config = RunConfig()
    config.frontend.min_views = min_views
    return config


def _observe_and_learn(camera, frames, config):
    """The pipeline's order without loop closing, then finish(); per keyframe: (observation,
    landmarks before observe, after observe, after learn), and the landmarks before finish()."""
    fe = Frontend(camera, config)
    steps = []
    for frame in frames:
        before = len(fe.database)
        obs = fe.observe(frame)
        if obs is None:
            continue
        observed = len(fe.database)
        fe.learn(obs)
        steps.append((obs, before, observed, len(fe.database)))
    before_finish = len(fe.database)
    fe.finish()
    return fe, steps, before_finish


@pytest.fixture(scope="module")
def learned(hallway):
    """Observe-then-learn runs with min_views 3 and 4."""
    camera, frames = hallway
    return {m: _observe_and_learn(camera, frames, _config(m)) for m in (3, 4)}


# -- keyframe selection --------------------------------------------------------------------------


def test_select_keyframe_by_distance_or_rotation():
    cfg = KeyframeConfig(min_distance_m=0.3, min_rotation_deg=12.0)
    start = planar_pose(1.0, 2.0, 0.3)
    assert select_keyframe(None, start, cfg)  # the first frame is always a keyframe
    assert not select_keyframe(start, start, cfg)
    # translation: in any direction, from the last keyframe's pose
    assert not select_keyframe(start, start @ planar_pose(0.29, 0.0, 0.0), cfg)
    assert select_keyframe(start, start @ planar_pose(0.31, 0.0, 0.0), cfg)
    assert select_keyframe(start, start @ planar_pose(0.0, -0.31, 0.0), cfg)
    # rotation alone
    assert not select_keyframe(start, start @ planar_pose(0.0, 0.0, np.radians(11.5)), cfg)
    assert select_keyframe(start, start @ planar_pose(0.0, 0.0, np.radians(-12.5)), cfg)
    # both below their thresholds: not a keyframe
    assert not select_keyframe(start, start @ planar_pose(0.2, 0.1, np.radians(8.0)), cfg)
    # the thresholds come from the config
    assert select_keyframe(start, start @ planar_pose(0.29, 0.0, 0.0), KeyframeConfig(min_distance_m=0.25))


def _flat_frames(poses):
    """Frames of a textureless image (no regions: fast) at the given odometry poses."""
    camera = PinholeCamera.from_fov(160, 120, 70.0)
    image = np.full((120, 160), 128, np.uint8)
    return camera, [
        Frame(i, 0.1 * i, image, camera, odometry_pose=T, gt_pose=T.copy()) for i, T in enumerate(poses)
    ]


def test_observe_answers_none_between_keyframes_and_counts_the_path():
    # 0.125 m a frame (exact in binary): a keyframe every third frame (0.375 m >= 0.3, 0.25 m < 0.3),
    # then a turn on the spot of 13 degrees is a keyframe by rotation alone
    poses = [planar_pose(0.125 * i, 0.0, 0.0) for i in range(7)]
    poses.append(planar_pose(0.75, 0.0, np.radians(13.0)))
    camera, frames = _flat_frames(poses)
    fe = Frontend(camera, RunConfig())
    answers = [fe.observe(f) for f in frames]
    assert [a is not None for a in answers] == [True, False, False, True, False, False, True, True]
    kept = [a for a in answers if a is not None]
    assert all(isinstance(a, KeyframeObservation) for a in kept)
    assert [a.keyframe.id for a in kept] == [0, 1, 2, 3]
    assert [a.keyframe.frame_index for a in kept] == [0, 3, 6, 7]
    assert [a.keyframe.timestamp for a in kept] == pytest.approx([0.0, 0.3, 0.6, 0.7])
    # the path counts every frame's odometry step, not only the keyframes'
    assert [a.keyframe.path_length for a in kept] == pytest.approx([0.0, 0.375, 0.75, 0.75])
    assert [id(k) for k in fe.keyframes] == [id(a.keyframe) for a in kept]
    np.testing.assert_array_equal(kept[-1].keyframe.gt_pose, poses[-1])
    # nothing to see in a flat image: empty, but consistent, observations
    assert kept[0].regions == [] and kept[0].patches == [] and kept[0].descriptors.shape[0] == 0


def test_a_frame_without_odometry_is_refused_naming_it():
    camera, frames = _flat_frames([np.eye(4)])
    fe = Frontend(camera, RunConfig())
    with pytest.raises(ValueError, match="frame 7 has no odometry pose"):
        fe.observe(replace(frames[0], index=7, odometry_pose=None))
    assert fe.keyframes == []
    with pytest.raises(ValueError, match="frame 7 has no odometry pose"):
        fe.process(replace(frames[0], index=7, odometry_pose=None))


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("frontend", "detector", "harris", "unknown detector 'harris'"),
        ("frontend", "descriptor", "surf", "unknown descriptor 'surf'"),
        ("frontend", "trifocal", "maybe", "unknown trifocal check 'maybe'"),
        ("walls", "source", "laser", r"unknown \[walls\] source 'laser'"),
    ],
)
def test_unknown_methods_are_refused_by_name(section, key, value, message):
    config = RunConfig()
    setattr(getattr(config, section), key, value)
    with pytest.raises(ValueError, match=message):
        Frontend(PinholeCamera.from_fov(160, 120, 70.0), config)


# -- observations of rendered keyframes ----------------------------------------------------------


def test_keyframe_observations_are_consistent(learned, hallway):
    _, frames = hallway
    fe, steps, _ = learned[3]
    assert len(steps) >= 10
    assert sum(len(obs.regions) for obs, *_ in steps) > 3 * len(steps)  # posters and doors are salient
    for obs, *_ in steps:
        kf = obs.keyframe
        n = len(obs.regions)
        assert len(obs.patches) == n and obs.descriptors.shape[0] == n
        assert kf.num_regions == n
        assert obs.image is frames[kf.frame_index].image
        assert fe.keyframes[kf.id] is kf
        assert obs.descriptors.ndim == 2 and np.isfinite(obs.descriptors).all()
        assert len({p.pixels.shape for p in obs.patches}) <= 1  # normalized: one size


def test_observe_alone_learns_nothing(learned):
    _, steps, _ = learned[3]
    assert all(before == observed for _, before, observed, _ in steps)


@pytest.mark.parametrize("min_views", [3, 4])
def test_landmarks_are_learned_only_after_min_views_consecutive_keyframes(learned, min_views):
    fe, steps, _ = learned[min_views]
    # nothing can be learned before min_views keyframes have been seen
    assert all(after == 0 for obs, _, _, after in steps if obs.keyframe.id < min_views - 1)
    assert len(fe.database) > 0
    learned_at = {}
    for obs, _, _, after in steps:
        for lm in fe.database.landmarks[len(learned_at) : after]:
            learned_at[lm.id] = obs.keyframe.id
    for lm in fe.database.landmarks[len(learned_at) :]:  # by finish()
        learned_at[lm.id] = fe.keyframes[-1].id
    for lm in fe.database.landmarks:
        views = sorted(lm.observations)
        assert len(views) >= min_views, (lm.id, views)
        assert views == list(range(views[0], views[0] + len(views)))  # consecutive keyframes
        assert lm.keyframe == views[0]  # anchored at the first view
        assert views[-1] <= learned_at[lm.id]  # learned once its views were in, not before
        assert len(lm.points_3d) == len(lm.points_patch) >= fe.cfg.frontend.min_landmark_points


def test_min_views_decides_which_candidates_become_landmarks(learned):
    def tracks(m):
        return {(lm.keyframe, tuple(sorted(lm.observations))) for lm in learned[m][0].database.landmarks}

    three, four = tracks(3), tracks(4)
    # tracking does not depend on min_views: the same candidates, fewer of them learned
    assert four <= three
    assert {t for t in three if len(t[1]) < 4}, "no three-view landmark to tell the settings apart"
    assert four == {t for t in three if len(t[1]) >= 4}


@pytest.mark.parametrize("min_views", [3, 4])
def test_finish_learns_the_candidates_still_tracked(learned, min_views):
    fe, _, before = learned[min_views]
    last = fe.keyframes[-1].id
    added = fe.database.landmarks[before:]
    assert added, "no candidate was still being tracked at the end"
    for lm in added:
        assert max(lm.observations) == last and len(lm.observations) >= min_views
    fe.finish()  # nothing left to learn
    assert len(fe.database) == before + len(added)


def test_process_is_observe_then_learn(learned, hallway):
    camera, frames = hallway
    fe = Frontend(camera, _config(3))
    returned = [fe.process(f) for f in frames]
    fe.finish()
    ref, steps, _ = learned[3]
    assert [id(r) for r in returned if r is not None] == [id(k) for k in fe.keyframes]
    assert [r is not None for r in returned] == [f.index in {o.keyframe.frame_index for o, *_ in steps}
                                                 for f in frames]  # fmt: skip
    assert [(k.id, k.frame_index, k.path_length, k.num_regions) for k in fe.keyframes] == [
        (k.id, k.frame_index, k.path_length, k.num_regions) for k in ref.keyframes
    ]
    assert len(fe.database) == len(ref.database)
    for a, b in zip(fe.database.landmarks, ref.database.landmarks, strict=True):
        assert (a.id, a.keyframe, sorted(a.observations), a.distinctive) == (
            b.id, b.keyframe, sorted(b.observations), b.distinctive
        )  # fmt: skip
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        np.testing.assert_array_equal(a.points_3d, b.points_3d)
    assert fe.stats == ref.stats


def test_mark_look_alike_place_flips_distinctive_and_counts(learned, hallway):
    camera, _ = hallway
    source = learned[3][0].database.landmarks
    assert len(source) >= 2
    fe = Frontend(camera, _config(3))
    for lm in source:
        fe.database.add(replace(lm))
    assert all(lm.distinctive for lm in fe.database.landmarks)
    marked = [source[0].id, source[-1].id]
    fe.mark_look_alike_place(marked)
    assert [lm.distinctive for lm in fe.database.landmarks] == [lm.id not in marked for lm in source]
    assert fe.stats["look_alike_places"] == 1
    fe.mark_look_alike_place([source[0].id])  # a place seen again counts again; the flag stays
    assert fe.stats["look_alike_places"] == 2
    assert not fe.database.landmarks[source[0].id].distinctive
    result = fe.result(0, 0.0, [])
    assert sum(lm.distinctive for lm in result.landmarks) == len(source) - 2
    assert result.stats["look_alike_places"] == 2


def test_every_candidate_has_corners_the_verification_can_place(learned, hallway):
    """A region whose Harris corners are too weak to be placed within a pixel (blurred, or small
    and upsampled into the patch) is not followed; with the bound at 0 every region is."""
    fe = learned[3][0]
    bound = fe.cfg.frontend.min_corner_strength
    assert fe.stats["weak_corners_dropped"] > 0
    for lm in fe.database.landmarks:
        strength = corner_strength(lm.patch.pixels, patch_corners(lm.patch.pixels))
        assert (strength >= bound).sum() >= fe.cfg.frontend.min_landmark_points
    camera, frames = hallway
    config = _config(3)
    config.frontend.min_corner_strength = 0.0
    every, _, _ = _observe_and_learn(camera, frames, config)
    assert every.stats["weak_corners_dropped"] == 0
    assert every.stats["candidates"] > fe.stats["candidates"]
