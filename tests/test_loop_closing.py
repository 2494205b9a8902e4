"""Stage 2, loop closing (slam.loops.closing.LoopCloser) as the pipeline runs it: each keyframe
queried against the location database before its own landmarks are learned.

One live run over the small two-lap hallway at 160x120 (about 160 keyframes, ~10 s), shared by
the module's tests.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from geometry.se3 import invert, pose_distance
from slam.config import RunConfig
from slam.frontend import Frontend
from slam.loops import LoopCloser
from slam.sim.hallway import HallwayConfig, make_hallway
from slam.types import KeyframeObservation, LoopHypothesis

SMALL = HallwayConfig(seed=0, laps=2, size="small", resolution=(160, 120))


@dataclass
class LiveRun:
    config: RunConfig
    frontend: Frontend
    closer: LoopCloser
    disabled: LoopCloser  # the same config with enabled = False, asked the same queries
    answers: dict[int, LoopHypothesis | None] = field(default_factory=dict)  # keyframe -> query's answer
    disabled_answers: list = field(default_factory=list)
    # keyframe -> (anchor keyframe, keyframes seen) of every landmark in the database at its query
    database_at_query: dict[int, list[tuple[int, list[int]]]] = field(default_factory=dict)
    # the keyframes of the first min_separation_m of the path queried with min_separation_m = 0
    unseparated: dict[int, LoopHypothesis | None] = field(default_factory=dict)


@pytest.fixture(scope="module")
def live() -> LiveRun:
    seq = make_hallway(SMALL)
    config = RunConfig()
    fe = Frontend(seq.camera, config)
    run = LiveRun(
        config,
        fe,
        LoopCloser(seq.camera, config.loops),
        LoopCloser(seq.camera, replace(config.loops, enabled=False)),
    )
    unseparated = LoopCloser(seq.camera, replace(config.loops, min_separation_m=0.0))
    for frame in seq:
        obs = fe.observe(frame)
        if obs is None:
            continue
        k = obs.keyframe.id
        run.database_at_query[k] = [(lm.keyframe, sorted(lm.observations)) for lm in fe.database.landmarks]
        run.disabled_answers.append(run.disabled.query(obs, fe.database, fe.keyframes))
        hyp = run.closer.query(obs, fe.database, fe.keyframes)
        run.answers[k] = hyp
        if obs.keyframe.path_length < config.loops.min_separation_m:
            run.unseparated[k] = unseparated.query(obs, fe.database, fe.keyframes)
        if hyp is not None and hyp.look_alike:
            fe.mark_look_alike_place(hyp.landmark_ids)
        fe.learn(obs)
    fe.finish()
    return run


def test_a_disabled_stage_answers_nothing_and_keeps_nothing(live):
    assert len(live.disabled_answers) == len(live.frontend.keyframes)
    assert all(a is None for a in live.disabled_answers)
    assert live.disabled.hypotheses == []
    # the same keyframes against the same database do give the enabled stage closures
    assert any(h.accepted for h in live.closer.hypotheses)


def test_every_hypothesis_made_is_kept_once_in_query_order(live):
    made = [h for h in live.answers.values() if h is not None]
    assert [id(h) for h in live.closer.hypotheses] == [id(h) for h in made]  # the objects answered
    queries = [h.query for h in live.closer.hypotheses]
    assert queries == sorted(set(queries))  # at most one per keyframe, in keyframe order
    assert all(live.answers[h.query] is h for h in live.closer.hypotheses)


def test_accepted_hypotheses_carry_a_pose_and_a_covariance(live):
    kfs = live.frontend.keyframes
    accepted = [h for h in live.closer.hypotheses if h.accepted]
    assert len(accepted) >= 5
    for h in accepted:
        assert h.reason == "verified" and not h.look_alike
        T = h.relative_pose
        assert T.shape == (4, 4)
        np.testing.assert_allclose(T[3], [0, 0, 0, 1])
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
        C = h.covariance
        assert C.shape == (6, 6)
        np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-12 * np.abs(C).max())
        assert np.linalg.eigvalsh(C).min() > 0  # positive definite: usable as a noise model
        assert h.num_verified_landmarks >= live.config.loops.min_landmarks
        assert h.num_inliers >= live.config.loops.min_inliers and h.rmse_px <= live.config.loops.max_rmse_px
        # match_T_query, as the ground truth has it (the rendered hallway's closures are all true)
        truth = invert(kfs[h.match].gt_pose) @ kfs[h.query].gt_pose
        dist, angle = pose_distance(truth, T)
        assert dist < 0.5 and angle < 5.0, (h.query, h.match, dist, angle)


def test_rejected_hypotheses_are_kept_with_their_reason(live):
    rejected = [h for h in live.closer.hypotheses if not h.accepted]
    assert rejected
    for h in rejected:
        assert h.reason and h.reason != "verified", h
    reasons = {re.sub(r"\d+(\.\d+)?", "N", h.reason) for h in rejected}
    assert len(reasons) >= 2, reasons  # more than one test turns hypotheses down
    # a look-alike place is a rejection that names the odometry
    for h in rejected:
        if h.look_alike:
            assert h.reason.startswith("inconsistent with odometry")


def test_a_keyframe_never_matches_its_own_or_its_recent_landmarks(live):
    kfs = live.frontend.keyframes
    sep = live.config.loops.min_separation_m
    # queried before learning: no landmark seen in the keyframe itself is in the database yet
    for k, known in live.database_at_query.items():
        assert all(k not in views for _, views in known), k
        assert all(anchor < k for anchor, _ in known)
    # and what it matches lies at least min_separation_m back along the path, or the camera looked
    # away from it since (slam.loops.revisits: a turn of half the field of view, at the corners)
    landmarks = live.frontend.database.landmarks
    away = live.closer.look_away

    def far(query: int, keyframe: int) -> bool:
        return kfs[query].path_length - kfs[keyframe].path_length >= sep or away.out_of_view(keyframe, query)

    for h in live.closer.hypotheses:
        assert far(h.query, h.match), h
        for i in h.landmark_ids:
            assert far(h.query, landmarks[i].keyframe), (h.query, i)
    assert any(kfs[h.query].path_length - kfs[h.match].path_length < sep for h in live.closer.hypotheses)
    # so the first min_separation_m of the path, until the camera first looked away, has no
    # hypothesis at all
    first = [
        k for k in live.answers
        if kfs[k].path_length < sep and not any(away.out_of_view(j, k) for j in range(k))
    ]  # fmt: skip
    assert len(first) >= 10 and all(live.answers[k] is None for k in first)


def test_without_the_separation_the_recent_past_would_match(live):
    # the control of the test above: the database of the first lap holds look-alikes of what the
    # keyframe sees, which only min_separation_m keeps out
    kfs = live.frontend.keyframes
    recent = [h for h in live.unseparated.values() if h is not None and h.num_verified_landmarks > 0]
    assert recent
    assert all(kfs[h.query].path_length - kfs[h.match].path_length < live.config.loops.min_separation_m
               for h in recent)  # fmt: skip


def test_query_without_landmarks_or_regions_answers_none(live):
    seq = make_hallway(SMALL)
    closer = LoopCloser(seq.camera, live.config.loops)
    # nothing learned yet: nothing to match
    fresh = Frontend(seq.camera, live.config)
    first = fresh.observe(next(iter(seq)))
    assert len(first.regions) > 0
    assert closer.query(first, fresh.database, fresh.keyframes) is None
    # the whole run's database, but a keyframe without regions
    fe = live.frontend
    blind = KeyframeObservation(fe.keyframes[-1], first.image, [], [], first.descriptors[:0])
    assert closer.query(blind, fe.database, fe.keyframes) is None
    assert closer.hypotheses == []
