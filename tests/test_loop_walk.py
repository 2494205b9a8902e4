"""The one-walk decision (landmarks.recognition.walk): "have I been here before?" along one walk."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_dataset

from landmarks.recognition.walk import (
    CALIBRATED_MIN_SCORE,
    WalkDecision,
    WalkDecisionConfig,
    contrast,
    decision_for,
    island_profile,
)
from slam.cli import main
from slam.evaluation.loops import list_images, read_ground_truth, write_ground_truth


def _walk(n: int, revisit_of: dict[int, int], rng: np.random.Generator, noise: float = 0.02,
          likeness: float = 0.15) -> list[np.ndarray]:  # fmt: skip
    """Profiles of a walk through a look-alike building: every frame resembles the frames just
    walked (a likeness decaying with the offset, never to 0: the building looks alike everywhere),
    and frame t, a revisit of frame ``revisit_of[t]``, also resembles that frame and its neighbours
    by ``likeness`` (about the corridor's revisits, as a fraction of the likeness of consecutive
    frames)."""
    profiles = []
    for t in range(n):
        offsets = t - np.arange(t)
        p = 1.0 / (1.0 + 0.3 * offsets) + 0.08 + noise * rng.random(t)
        if t in revisit_of:
            j = revisit_of[t]
            p[max(0, j - 2) : j + 3] += likeness
        profiles.append(p)
    return profiles


def _decide(profiles, **settings):
    walk = WalkDecision(WalkDecisionConfig(**settings))
    return [walk.decide(p) for p in profiles]


def test_a_walk_through_a_new_part_of_a_look_alike_building_is_not_recognized():
    answers = _decide(_walk(80, {}, np.random.default_rng(0)), min_score=0.04)
    assert not any(a.recognized for a in answers)
    # the frames just beyond the exclusion score as much as a revisit would without the contrast
    assert max(a.score for a in answers) < 0.02


def test_a_revisit_is_found_with_its_offset_and_recognized():
    revisit = {t: t - 50 for t in range(60, 90)}  # frames 60-89 walk again where 10-39 were
    answers = _decide(_walk(90, revisit, np.random.default_rng(1)), min_score=0.04)
    for t in range(67, 90):  # a full sequence of 8 queries since the revisit began
        assert answers[t].recognized and abs(answers[t].place - revisit[t]) <= 1, t
    assert not any(a.recognized for a in answers[:60])
    # the first frames of a revisit score less: fewer queries of the sequence agree yet
    assert answers[60].score < answers[70].score


def test_temporal_consistency_rejects_a_single_chance_match():
    # one frame resembles an old one as much as a revisit would, its neighbours do not
    answers = _decide(_walk(80, {70: 20}, np.random.default_rng(2)), min_score=0.04)
    assert not answers[70].recognized
    one_query = _decide(_walk(80, {70: 20}, np.random.default_rng(2)), min_score=0.04, sequence=1)
    assert one_query[70].recognized and one_query[70].place == 20


def test_a_sudden_change_of_view_does_not_inflate_every_ratio():
    # the frame after a cut resembles the frame before it hardly at all: normalized by that
    # alone, every earlier frame would seem 50 times more alike than the present
    profiles = _walk(60, {}, np.random.default_rng(3))
    profiles[40] = profiles[40] * 0.0 + 0.02
    answers = _decide(profiles, min_score=0.04)
    assert answers[40].evidence["reference"] > 0.5
    assert not answers[40].recognized


def test_islands_and_contrast_on_hand_examples():
    assert island_profile(np.array([0.0, 3.0, 0.0, 0.0]), 1) == pytest.approx([1.5, 1.0, 1.0, 0.0])
    assert island_profile(np.array([1.0, 2.0]), 0) == pytest.approx([1.0, 2.0])
    # frame 0 stands above the median of the frames walked since (0.3); frame 2, on the way to
    # the present, does not (median 0.6)
    c = contrast(np.array([0.5, 0.1, 0.3, 0.1, 0.6, 0.9]), 0, 4)
    assert c == pytest.approx([0.2, 0.0, 0.0, 0.0])
    # the sorted-suffix medians are numpy's, exactly
    x = np.random.default_rng(4).random(61)
    brute = [max(0.0, x[j] - float(np.median(x[j + 3 :]))) for j in range(50)]
    assert np.array_equal(contrast(x, 2, 50), brute)


def test_bad_profiles_are_refused_with_the_frame():
    walk = WalkDecision()
    walk.decide([])
    with pytest.raises(ValueError, match="frame 1 needs its scores against the 1 frames"):
        walk.decide([1.0, 2.0])
    with pytest.raises(ValueError, match="frame 1: scores must be finite"):
        walk.decide([np.nan])
    with pytest.raises(ValueError, match="sequence must be >= 1"):
        WalkDecisionConfig(sequence=0)


def test_every_calibrated_method_is_registered():
    from landmarks.recognition.registry import METHODS

    assert set(CALIBRATED_MIN_SCORE) <= set(METHODS)
    assert decision_for("orb-bow").min_score == CALIBRATED_MIN_SCORE["orb-bow"]


def test_corridor_walk_after_the_walk_checks(tmp_path, capsys):
    """The issue's figures: corridor-dev's two traversals as one walk, the default recognizer
    against orb-bow, both with the same walk checks."""
    root = shared_dataset("corridor-dev")
    n_ref = len(list_images(root / "ref"))
    truth = read_ground_truth(root / "ground_truth.csv", len(list_images(root / "query")), n_ref)
    write_ground_truth(tmp_path / "walk.csv", {i: set() for i in range(n_ref)}
                       | {n_ref + q: refs for q, refs in truth.items()})  # fmt: skip
    ours = "kadir-brady+mst-laf/sift-affine"
    code = main(["loops", "--sequence", str(root / "ref"), str(root / "query"), "--gt",
                 str(tmp_path / "walk.csv"), "--method", ours, "--method", "orb-bow", "--bootstrap", "500",
                 "--json"])  # fmt: skip
    out = capsys.readouterr()
    assert code == 0, out.err
    result = json.loads(out.out)
    mine, orb = result["methods"][ours], result["methods"]["orb-bow"]
    before, after = mine, mine["after_walk_checks"]
    # measured (docs/results/loop-walk.md): before AP 0.140, R@100%P 0.018; after AP 0.886,
    # R@100%P 0.518; orb-bow after the same checks AP 0.674, R@100%P 0.000
    assert before["auc_pr"] < 0.3
    assert after["auc_pr"] >= 0.8 and after["recall_at_100_precision"] >= 0.5
    assert after["auc_pr"] > orb["after_walk_checks"]["auc_pr"] + 0.1
    # the first traversal (no revisit) is not recognized: every recognized answer is right
    assert after["false"] == 0.0 and after["recognized"] >= 15
    (c,) = [c for c in result["comparisons"] if c.get("walk_checks")]
    assert c["method"] == f"{ours} +walk" and c["baseline"] == "orb-bow +walk"
    # not resolved: one revisit of 56 frames is about 11 independent blocks, and orb-bow's most
    # confident answers miss the true window by a frame (measured: higher in 81 % of the resamples)
    assert c["auc_pr_difference"] > 0.1 and c["auc_pr_higher_fraction"] > 0.7


# -- in slam run: the place loop closing verifies -------------------------------------------------
def test_region_profile_sums_each_regions_best_likeness_above_t_a():
    from slam.loops.closing import region_profile

    e = np.eye(3)
    keyframes = [e[[0]], np.zeros((0, 3)), np.array([e[1], 0.9 * e[0] + np.sqrt(0.19) * e[2]])]
    # query region 0 is keyframe 0's region (1.0) and near keyframe 2's second (0.9); region 1 is
    # keyframe 2's first; keyframe 1 has no regions
    profile = region_profile(np.array([e[0], e[1]]), keyframes, 0.8)
    assert profile == pytest.approx([0.2, 0.0, 0.1 + 0.2])
    assert region_profile(np.zeros((0, 3)), keyframes, 0.8) == pytest.approx([0, 0, 0])


def test_walk_sequence_below_one_is_refused_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[loops]\nwalk_sequence = 0\n")
    code = main(["run", "synthetic:hallway?size=small&laps=2&resolution=80x60&seed=1", "--out",
                 str(tmp_path / "map.db"), "--config", str(bad)])  # fmt: skip
    assert code == 2 and f"{bad}: [loops] walk_sequence must be >= 1, got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_slam_run_closes_more_with_the_walk_decision(tmp_path, capsys):
    """The small hallway with the decision (the default) and without: both right, more closures
    with it (measured, docs/results/loop-walk.md: 46 against 42, precision 1.000, 3 of 3)."""
    spec = "synthetic:hallway?size=small&laps=2&seed=0"
    off = tmp_path / "off.toml"
    off.write_text("[loops]\nwalk_decision = false\n")
    figures = {}
    for name, extra in (("on", []), ("off", ["--config", str(off)])):
        code = main(["run", spec, "--out", str(tmp_path / f"{name}.db"), "--json", "--quiet", *extra])
        out = capsys.readouterr()
        assert code == 0, out.err
        figures[name] = json.loads(out.out)
    for f in figures.values():
        assert f["loop_precision"] == 1.0 and f["revisited_stretches_closed"] == f["revisited_stretches"] == 3
    assert figures["on"]["loop_closures_accepted"] >= figures["off"]["loop_closures_accepted"] + 3
    # the look-alike places are still found in the same order: the same landmarks marked repeating
    assert figures["on"]["distinctive_landmarks"] <= figures["off"]["distinctive_landmarks"] + 1
    assert figures["on"]["ate_optimized_m"] <= 0.1 * figures["on"]["ate_odometry_m"]


def test_a_walks_checked_figures_are_their_own_row_in_batch_tables():
    from slam.batch.table import rows

    figures = {"auc_pr": 0.1, "recall_at_100_precision": 0.0, "pr_curve": {"threshold": [1.0]},
               "seconds": 0.3}  # fmt: skip
    after = {**figures, "auc_pr": 0.9, "walk_checks": True}
    record = {"job": "walk", "kind": "loops", "status": "ok",
              "output": {"methods": {"orb-bow": {**figures, "after_walk_checks": after}}}}  # fmt: skip
    table = rows(record)
    assert [r["method"] for r in table] == ["orb-bow", "orb-bow +walk"]
    assert [r["auc_pr"] for r in table] == [0.1, 0.9]
    assert not any(k.startswith("after_walk_checks") or k.startswith("pr_curve") for r in table for k in r)
