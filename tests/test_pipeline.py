"""slam.pipeline: the stages in order, each written to the map as it finishes, and the loop factors
that name the hypothesis they come from.

Interrupted runs use the first 30 frames of the small hallway (rendered once); the pairing of
factors and hypotheses is checked on the small hallway's map of conftest (``small_hallway_map``).
"""

from __future__ import annotations

import dataclasses
import itertools
import random
import shutil
import sqlite3

import numpy as np
import pytest

import slam.pipeline as pipeline
from slam.config import RunConfig
from slam.errors import SequenceError
from slam.frontend import Frontend, FrontendResult
from slam.io.sequence import Sequence
from slam.map.report import written_stage
from slam.map.store import load_map
from slam.pipeline import graph_factors, loops_in_graph, map_keyframes, run_sequence
from slam.sim.hallway import HallwayConfig, make_hallway
from slam.types import Factor, Keyframe, LoopHypothesis

SHORT = 30  # frames: about 9 keyframes and a few landmarks at 320x240


@pytest.fixture(scope="module")
def short_hallway():
    """The first frames of the small hallway as a sequence, frames rendered once."""
    seq = make_hallway(HallwayConfig(seed=0, laps=2, size="small"))
    frames = list(itertools.islice(iter(seq), SHORT))
    return dataclasses.replace(seq, num_frames=len(frames), frames=lambda: iter(frames))


def _failing_after(seq: Sequence, n: int) -> Sequence:
    """``seq`` whose reader fails on frame ``n`` (as a real reader does on a corrupt file)."""

    def frames():
        yield from itertools.islice(iter(seq), n)
        raise SequenceError(f"frame {n}: cannot decode image")

    return dataclasses.replace(seq, frames=frames)


def _meta(path, key):
    with sqlite3.connect(path) as conn:
        row = conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
    return None if row is None else row[0]


def _rows(path, table):
    with sqlite3.connect(path) as conn:
        return conn.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]


# -- stages written in order ---------------------------------------------------------------------


def test_a_sequence_that_fails_mid_way_leaves_the_run_info(short_hallway, tmp_path):
    out = tmp_path / "map.db"
    with pytest.raises(SequenceError, match="frame 12: cannot decode image"):
        run_sequence(_failing_after(short_hallway, 12), out)
    data = load_map(out)  # readable, as far as it was written
    assert written_stage(data) == "run info"
    assert data.source == short_hallway.source
    assert data.camera.to_dict() == short_hallway.camera.to_dict()
    # the defaults, with the odometry noise model the sequence's wheel odometry resolves "auto" to
    expected = RunConfig()
    expected.graph.odometry_model = "ground"
    assert data.config == expected.to_dict()
    assert data.walls is not None and len(data.walls.walls) == len(short_hallway.wall_model.walls)
    # and nothing of the later stages
    assert data.keyframes == [] and data.landmarks == [] and data.hypotheses == []
    assert data.factors == [] and data.optimized_poses is None and data.summary == {}
    assert _meta(out, "complete") == "false"


@pytest.mark.parametrize(("stage", "written"), [("optimize", "front end"), ("summarize", "back end")])
def test_a_failed_stage_leaves_the_stages_before_it(short_hallway, tmp_path, monkeypatch, stage, written):
    def broken(*args, **kwargs):
        raise RuntimeError(f"{stage} exploded")

    monkeypatch.setattr(pipeline, stage, broken)
    out = tmp_path / "map.db"
    with pytest.raises(RuntimeError, match=f"{stage} exploded"):
        run_sequence(short_hallway, out)
    data = load_map(out)
    assert written_stage(data) == written
    assert len(data.keyframes) >= 5 and data.landmarks
    assert [k.id for k in data.keyframes] == list(range(len(data.keyframes)))
    assert data.summary == {} and _meta(out, "complete") == "false"
    if stage == "optimize":
        assert data.factors == [] and data.optimized_poses is None and _rows(out, "factors") == 0
    else:
        assert len(data.optimized_poses) == len(data.keyframes)
        assert [f.kind for f in data.factors][:2] == ["prior", "odometry"]


def test_a_whole_run_writes_every_stage_and_reports_progress(short_hallway, tmp_path):
    out = tmp_path / "map.db"
    calls = []
    result = run_sequence(short_hallway, out, progress=lambda n, total: calls.append((n, total)))
    assert calls == [(n, SHORT) for n in range(1, SHORT + 1)]
    data = load_map(out)
    assert written_stage(data) == "summary" and _meta(out, "complete") == "true"
    s = data.summary
    assert s["frames"] == SHORT and s["keyframes"] == len(data.keyframes) == len(result.frontend.keyframes)
    assert s["landmarks"] == len(data.landmarks) > 0
    assert s["loop_hypotheses"] == 0  # 30 frames: nothing is far enough back to close a loop
    assert s["ate_optimized_m"] is not None and s["ate_odometry_m"] is not None
    np.testing.assert_allclose(np.stack(data.optimized_poses), np.stack(result.backend.poses))


def test_map_keyframes_uses_the_frontend_given_and_hands_every_keyframe_on(short_hallway):
    config = RunConfig()
    frontend = Frontend(short_hallway.camera, config)
    seen = []

    def each_keyframe(obs):
        # called once the keyframe is in the front end's list (after loop closing and learning)
        seen.append((obs.keyframe, len(frontend.keyframes)))

    fe = map_keyframes(short_hallway, config, frontend=frontend, each_keyframe=each_keyframe)
    assert fe.keyframes is frontend.keyframes and fe.landmarks is frontend.database.landmarks
    assert [id(k) for k, _ in seen] == [id(k) for k in fe.keyframes]
    assert all(n == k.id + 1 for k, n in seen)
    assert fe.num_frames == SHORT and fe.hypotheses == []


# -- loop factors name their hypotheses ----------------------------------------------------------


@pytest.fixture(scope="module")
def small_map(small_hallway_map):
    data = load_map(small_hallway_map)
    assert sum(h.accepted for h in data.hypotheses) >= 3, "the small hallway closes loops"
    return data


def _frontend_result(data) -> FrontendResult:
    return FrontendResult(data.keyframes, data.landmarks, data.hypotheses, data.summary["frames"], 0.0)


def _check_pairing(hypotheses: list[LoopHypothesis], factors: list[Factor]) -> None:
    """Every loop factor names an accepted hypothesis with its keys and pose, each once."""
    loops = [f for f in factors if f.kind == "loop"]
    named = [f.hypothesis for f in loops]
    assert None not in named
    assert sorted(named) == [i for i, h in enumerate(hypotheses) if h.accepted]
    for f in loops:
        h = hypotheses[f.hypothesis]
        assert h.accepted
        assert f.keys == (h.match, h.query)
        np.testing.assert_array_equal(f.measurement, h.relative_pose)
    assert all(f.hypothesis is None for f in factors if f.kind != "loop")


def test_graph_factors_name_each_loop_factors_hypothesis(small_map):
    config = RunConfig.from_dict(small_map.config)
    factors = graph_factors(_frontend_result(small_map), config)
    n = len(small_map.keyframes)
    assert factors[0].kind == "prior" and factors[0].keys == (0,)
    assert [f.keys for f in factors if f.kind == "odometry"] == [(i, i + 1) for i in range(n - 1)]
    _check_pairing(small_map.hypotheses, factors)
    # the rejected hypotheses make no factor, even those with a pose
    assert any(not h.accepted for h in small_map.hypotheses)
    # the map holds the same graph, after the gate
    assert [(f.kind, f.keys, f.hypothesis) for f in factors] == [
        (f.kind, f.keys, f.hypothesis) for f in small_map.factors
    ]
    _check_pairing(small_map.hypotheses, small_map.factors)


def test_graph_factors_pair_by_hypothesis_when_rejected_ones_come_between():
    # hand-made: hypotheses 0 and 2 accepted, 1 rejected with a pose (degenerate geometry)
    poses = [np.eye(4) for _ in range(4)]
    for i, T in enumerate(poses):
        T[0, 3] = float(i)
    fe = FrontendResult(
        keyframes=[],
        landmarks=[],
        hypotheses=[
            LoopHypothesis(3, 0, 5, accepted=True, relative_pose=poses[3], covariance=np.eye(6) * 1e-4),
            LoopHypothesis(3, 1, 5, accepted=False, relative_pose=poses[2], covariance=np.eye(6)),
            LoopHypothesis(2, 0, 5, accepted=True, relative_pose=poses[2], covariance=np.eye(6) * 1e-4),
        ],
        num_frames=4,
        seconds=0.0,
    )
    fe.keyframes = [Keyframe(i, i, 0.1 * i, T, None, float(i)) for i, T in enumerate(poses)]
    factors = graph_factors(fe, RunConfig())
    loops = [f for f in factors if f.kind == "loop"]
    assert [(f.keys, f.hypothesis) for f in loops] == [((0, 3), 0), ((0, 2), 2)]
    _check_pairing(fe.hypotheses, factors)


def test_loops_in_graph_follows_the_hypothesis_ids_not_the_order(small_map):
    kept = loops_in_graph(small_map.hypotheses, small_map.factors)
    assert kept == small_map.loops_in_graph
    assert any(kept)
    # reversed and shuffled: the same verdicts
    shuffled = list(small_map.factors)
    random.Random(3).shuffle(shuffled)
    assert loops_in_graph(small_map.hypotheses, shuffled) == kept
    assert loops_in_graph(small_map.hypotheses, shuffled[::-1]) == kept
    # one closure dropped by the gate: exactly its hypothesis leaves the graph, wherever it is listed
    loop = next(k for k, f in enumerate(shuffled) if f.kind == "loop" and f.active)
    gated = [dataclasses.replace(f, active=False) if k == loop else f for k, f in enumerate(shuffled)]
    expected = [v and i != shuffled[loop].hypothesis for i, v in enumerate(kept)]
    assert loops_in_graph(small_map.hypotheses, gated) == expected


def test_loops_in_graph_by_hand():
    hyps = [
        LoopHypothesis(5, 0, 3, accepted=True),
        LoopHypothesis(6, 1, 3),
        LoopHypothesis(7, 2, 3, accepted=True),
    ]
    T, C = np.eye(4), np.eye(6)
    # listed against the hypotheses' order, the later one gated: pairing by order would say the opposite
    factors = [
        Factor("prior", (0,), T, C),
        Factor("loop", (2, 7), T, C, active=True, hypothesis=2),
        Factor("loop", (0, 5), T, C, active=False, hypothesis=0),
    ]
    assert loops_in_graph(hyps, factors) == [False, False, True]
    # another session's hypotheses come first in the joint numbering: `first` offsets them
    offset = [dataclasses.replace(f, hypothesis=None if f.hypothesis is None else f.hypothesis + 10)
              for f in factors]  # fmt: skip
    assert loops_in_graph(hyps, offset, first=10) == [False, False, True]
    assert loops_in_graph(hyps, offset) == [False, False, False]
    # relocalization factors and factors without a hypothesis are not loop closures of this list
    other = [Factor("relocalization", (0, 7), T, C, hypothesis=2), Factor("loop", (0, 5), T, C)]
    assert loops_in_graph(hyps, other) == [False, False, False]


@pytest.mark.parametrize("drop_column", [False, True])
def test_a_version_2_map_reads_back_with_the_same_pairing(
    small_hallway_map, small_map, tmp_path, drop_column
):
    old = tmp_path / "v2.db"
    shutil.copy(small_hallway_map, old)
    with sqlite3.connect(old) as conn:
        if drop_column:  # as version 2 wrote it: no column at all
            conn.execute("ALTER TABLE factors DROP COLUMN hypothesis")
        else:
            conn.execute("UPDATE factors SET hypothesis = NULL")
        conn.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")
    data = load_map(old)
    assert [f.hypothesis for f in data.factors] == [f.hypothesis for f in small_map.factors]
    _check_pairing(data.hypotheses, data.factors)
    assert loops_in_graph(data.hypotheses, data.factors) == small_map.loops_in_graph == data.loops_in_graph


def test_the_summary_counts_what_the_map_holds(small_map):
    s = small_map.summary
    assert s["keyframes"] == len(small_map.keyframes) and s["landmarks"] == len(small_map.landmarks)
    assert s["loop_hypotheses"] == len(small_map.hypotheses)
    assert s["loop_closures_verified"] == sum(h.accepted for h in small_map.hypotheses)
    assert s["loop_closures_accepted"] == sum(small_map.loops_in_graph)
    assert s["loop_closures_rejected_by_gate"] == s["loop_closures_verified"] - s["loop_closures_accepted"]
    assert s["distinctive_landmarks"] == sum(lm.distinctive for lm in small_map.landmarks)
    assert s["loop_precision"] == 1.0  # ground truth is known: every closure kept is true
