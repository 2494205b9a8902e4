"""The loop-closing evaluation (``slam loops``): scoring, data validation, and figures on real data."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_dataset

from geometry.se3 import make_pose
from landmarks.recognition.place import PlaceAnswer
from slam.cli import main
from slam.evaluation.loops import (
    METHODS,
    LoopDataError,
    MethodResult,
    bootstrap_intervals,
    evaluate_sequence,
    list_images,
    load_image,
    paired_bootstrap,
    place_blocks,
    precision_recall,
    read_ground_truth,
    training_frames,
    truth_from_poses,
    write_ground_truth,
)


def test_every_method_reports_the_name_it_is_asked_by():
    # `slam loops --json` keys its methods by the recognizers' names; benchmarks ask by the CLI's
    for name, factory in METHODS.items():
        assert factory().name == name


def test_precision_recall_on_a_hand_example():
    # scores 0.9 (right), 0.8 (wrong), 0.7 (right), none; 4 queries have a true match
    pr = precision_recall([0.9, 0.8, 0.7, None], [True, False, True, False], positives=4)
    assert pr["precision"] == [1.0, 0.5, pytest.approx(2 / 3)]
    assert pr["recall"] == [0.25, 0.25, 0.5]
    assert pr["recall_at_100_precision"] == 0.25
    assert pr["auc_pr"] == pytest.approx((1.0 + 2 / 3) / 4)
    assert pr["thresholds"] == [0.9, 0.8, 0.7]
    assert pr["threshold_at_100_precision"] == 0.9  # score >= 0.9: one right answer, none false


def test_threshold_at_100_precision_is_the_lowest_that_keeps_every_answer_right():
    scores = [5.0, 4.0, 4.0, 3.0, 2.0, 1.0]
    right = [True, True, True, True, False, True]
    pr = precision_recall(scores, right, positives=6)
    assert pr["thresholds"] == [5.0, 4.0, 3.0, 2.0, 1.0]  # one point per distinct score
    assert pr["threshold_at_100_precision"] == 3.0 and pr["recall_at_100_precision"] == pytest.approx(4 / 6)
    kept = [c for s, c in zip(scores, right, strict=True) if s >= pr["threshold_at_100_precision"]]
    assert all(kept) and len(kept) / 6 == pr["recall_at_100_precision"]
    # a false best answer: no threshold gives 100 % precision
    assert precision_recall([2.0, 1.0], [False, True], positives=2)["threshold_at_100_precision"] is None
    assert precision_recall([None, None], [False, False], positives=2)["threshold_at_100_precision"] is None


def test_ties_count_against_the_method():
    # a score that cannot tell a right answer from a wrong one earns no recall at 100 % precision
    pr = precision_recall([1.0, 1.0], [True, False], positives=2)
    assert pr["recall_at_100_precision"] == 0.0
    assert pr["precision"] == [0.5]


def test_table_rates_follow_seed_001():
    answers = [PlaceAnswer(0, 3.0), PlaceAnswer(1, 2.0), PlaceAnswer(None, 0.0), PlaceAnswer(2, 1.0)]
    r = MethodResult("m", answers, [True, False, False, True], positives=4, seconds=0.0, setup_seconds=0.0)
    f = r.figures()
    assert f["not_recognized"] == 0.25  # over all queries
    assert f["correct"] == pytest.approx(2 / 3) and f["false"] == pytest.approx(1 / 3)  # over recognized
    assert f["recall_at_100_precision"] == 0.25


def _result(name: str, scores: list[float], correct: list[bool]) -> MethodResult:
    answers = [PlaceAnswer(0, s) for s in scores]
    return MethodResult(name, answers, correct, len(scores), 0.0, 0.0, has_truth=[True] * len(scores))


def test_bootstrap_intervals_bracket_the_figures_and_repeat_with_the_seed():
    rng = np.random.default_rng(3)
    scores = list(rng.random(40))
    correct = [bool(s > 0.3 or rng.random() < 0.3) for s in scores]  # false answers rank low
    r = _result("m", scores, correct)
    pr = r.precision_recall()
    ci = bootstrap_intervals(r, 500, seed=1)
    for key in ("recall_at_100_precision", "auc_pr"):
        lo, hi = ci[f"{key}_ci"]
        assert 0 <= lo < pr[key] < hi <= 1
    assert ci == bootstrap_intervals(r, 500, seed=1) and ci != bootstrap_intervals(r, 500, seed=2)
    perfect = bootstrap_intervals(_result("p", scores, [True] * 40), 200)
    assert perfect["recall_at_100_precision_ci"] == [1.0, 1.0]
    assert perfect["auc_pr_ci"] == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match="no per-query truth flags"):
        bootstrap_intervals(MethodResult("x", [PlaceAnswer(0, 1.0)], [True], 1, 0.0, 0.0))


def test_bootstrap_draws_blocks_of_consecutive_queries():
    from slam.evaluation.loops import _draws, default_block

    assert [default_block(n) for n in (1, 8, 56, 216)] == [1, 2, 4, 6]
    draws = _draws(10, 50, seed=0, block=4)
    assert draws.shape == (50, 10) and draws.min() >= 0 and draws.max() <= 9
    for row in draws:  # runs of 4 consecutive indices (circular), the last one cut at 10
        for start in range(0, 10, 4):
            run = row[start : start + 4]
            assert np.all(np.diff(run) % 10 == 1)
    with pytest.raises(ValueError, match="block length must be >= 1"):
        _draws(10, 5, seed=0, block=0)
    # false answers that come in runs (a stretch of look-alike views) vary more between blocked
    # resamples than between resamples of single queries
    rng = np.random.default_rng(4)
    correct = [i % 20 >= 5 for i in range(80)]  # 5 false answers every 20 queries
    r = _result("runs", list(rng.random(80)), correct)
    single = bootstrap_intervals(r, 1000, block=1)["auc_pr_ci"]
    blocked = bootstrap_intervals(r, 1000, block=5)["auc_pr_ci"]
    assert blocked[1] - blocked[0] > single[1] - single[0]


def test_paired_bootstrap_sees_a_difference_that_the_queries_share():
    scores = [1.0 - i / 20 for i in range(20)]
    right = _result("right", scores, [True] * 20)
    # the same ranking, but the five most confident answers are false
    wrong_top = _result("wrong-top", scores, [False] * 5 + [True] * 15)
    c = paired_bootstrap(right, wrong_top, 1000, block=1)
    assert c["method"] == "right" and c["baseline"] == "wrong-top"
    assert c["recall_at_100_precision_difference"] == 1.0
    assert c["recall_at_100_precision_difference_ci"][0] > 0.5
    assert c["recall_at_100_precision_higher_fraction"] > 0.99
    assert c["auc_pr_difference"] == pytest.approx(1.0 - wrong_top.precision_recall()["auc_pr"])
    assert c["auc_pr_difference_ci"][0] > 0
    same = paired_bootstrap(right, right, 200)  # default blocks
    assert same["auc_pr_difference_ci"] == [0.0, 0.0] and same["auc_pr_higher_fraction"] == 0.0
    with pytest.raises(ValueError, match="did not answer the same queries"):
        paired_bootstrap(right, _result("short", scores[:10], [True] * 10))


def test_places_are_blocks_and_training_frames_their_middle():
    blocks = place_blocks(10, 4)
    assert blocks == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert training_frames(blocks[0], 2) == [1, 2]
    assert training_frames(blocks[2], 5) == [8, 9]


def test_truth_from_poses_takes_earlier_nearby_views_only():
    poses = [make_pose(np.eye(3), [x, 0, 0]) for x in (0.0, 0.3, 5.0, 0.1)]
    turned = make_pose(np.array([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]]), [0.0, 0, 0])
    truth = truth_from_poses([*poses, turned])
    assert truth[0] == set() and truth[1] == {0} and truth[2] == set() and truth[3] == {0, 1}
    assert truth[4] == set()  # same place, facing the other way


class _Oracle:
    """Answers the true place of the image (its pixel value encodes it): checks the walk protocol."""

    name = "oracle"

    def fit(self, images):
        pass

    def add(self, image, place):
        self.seen = [*getattr(self, "seen", []), place]

    def query(self, image, allowed=None):
        target = int(image[0, 0, 0])
        if allowed is not None and not allowed(target):
            return PlaceAnswer(None, 0.0)
        return PlaceAnswer(target, 1.0)


def test_walk_excludes_the_recent_past():
    # frame i shows the place of frame i // 2 * 2 - 6 when >= 0; exclude = 3
    images = [np.full((2, 2, 3), max(0, i - 6), np.uint8) for i in range(12)]
    truth = {i: ({i - 6} if i >= 6 else set()) for i in range(12)}
    r = evaluate_sequence(_Oracle, images, truth, exclude=3)
    assert r.positives == 6 and sum(r.correct_flags) == 6
    r = evaluate_sequence(_Oracle, images, truth, exclude=7)  # the true frames are all too recent
    assert r.positives == 0 and sum(r.correct_flags) == 0


# -- bad input: clear errors, status 2 ------------------------------------------------------------
@pytest.fixture()
def tiny_traversals(tmp_path):
    import cv2

    for folder in ("ref", "query"):
        (tmp_path / folder).mkdir()
        for i in range(4):
            cv2.imwrite(str(tmp_path / folder / f"{i:03d}.png"), np.full((120, 160, 3), 40 * i, np.uint8))
    (tmp_path / "gt.csv").write_text("query,matching_refs\n0,0 1\n1,1\n2,\n3,3\n")
    return tmp_path


def _loops(capsys, *args):
    code = main(["loops", *map(str, args)])
    return code, capsys.readouterr()


def test_missing_folder_is_a_clear_error(tiny_traversals, capsys):
    code, out = _loops(capsys, "--ref", tiny_traversals / "nope", "--query", tiny_traversals / "query",
                       "--gt", tiny_traversals / "gt.csv")  # fmt: skip
    assert code == 2 and "nope: no such folder" in out.err


def test_csv_with_unknown_frame_or_wrong_columns(tiny_traversals, capsys):
    bad = tiny_traversals / "bad.csv"
    bad.write_text("query,matching_refs\n0,0 9\n")
    code, out = _loops(
        capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query", "--gt", bad
    )
    assert code == 2 and "bad.csv, line 2: reference frame(s) [9] unknown (0..3)" in out.err
    bad.write_text("frame,refs\n0,0\n")
    code, out = _loops(
        capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query", "--gt", bad
    )
    assert code == 2 and "expected the columns 'query,matching_refs'" in out.err
    bad.write_text("query,matching_refs\n7,0\n")
    with pytest.raises(ValueError, match="query 7 is not a frame index"):
        read_ground_truth(bad, 4, 4)


def test_csv_rows_are_read_strictly_and_name_their_physical_line(tmp_path):
    gt = tmp_path / "gt.csv"
    # a byte-order mark, spaces after the commas, a blank line, a missing trailing field
    gt.write_text("\ufeffquery, matching_refs\n0, 0 1\n\n\n2\n3,3\n", encoding="utf-8")
    assert read_ground_truth(gt, 4, 4) == {0: {0, 1}, 1: set(), 2: set(), 3: {3}}
    for body, message in (
        ("0,0,1,2\n", r"line 2: 4 fields, the header has 2 \(reference indices are separated by spaces"),
        ("\n\n1,+1\n", r"line 4: indices must be non-negative integers"),  # the file's own line number
        ("1,0_1\n", r"line 2: indices must be non-negative integers"),
        ("-1,0\n", r"line 2: indices must be non-negative integers"),
        ("1,\u0661\n", r"line 2: indices must be non-negative integers"),  # an Arabic-Indic digit
    ):
        gt.write_text("query,matching_refs\n" + body, encoding="utf-8")
        with pytest.raises(LoopDataError, match=message):
            read_ground_truth(gt, 4, 4)
    gt.write_text("query,matching_refs,query\n0,0,1\n")
    with pytest.raises(LoopDataError, match=r"column\(s\) \['query'\] given twice"):
        read_ground_truth(gt, 4, 4)
    gt.write_text("matching_refs,query\n3\n")  # the query field missing
    with pytest.raises(LoopDataError, match="line 2: indices must be non-negative integers"):
        read_ground_truth(gt, 4, 4)
    gt.write_text("query,matching_refs\n0," + "1 " * 70_000 + "\n")  # beyond the csv module's field limit
    with pytest.raises(LoopDataError, match="not a readable CSV file"):
        read_ground_truth(gt, 4, 4)


def test_images_are_listed_in_natural_order(tmp_path):
    import cv2

    for name in ("10.png", "2.png", "1.png"):
        cv2.imwrite(str(tmp_path / name), np.zeros((4, 4), np.uint8))
    assert [p.name for p in list_images(tmp_path)] == ["1.png", "2.png", "10.png"]


def test_walk_truth_must_point_backwards(tiny_traversals, capsys):
    gt = tiny_traversals / "walk.csv"
    gt.write_text("query,matching_refs\n1,5\n")
    code, out = _loops(capsys, "--sequence", tiny_traversals / "ref", tiny_traversals / "query", "--gt", gt)
    assert code == 2 and "frame 1 is matched to frame 5, which is not earlier" in out.err


def test_a_walk_with_nothing_to_find_is_scored_and_says_so(tmp_path, capsys):
    import cv2

    rng = np.random.default_rng(0)
    texture = rng.integers(0, 255, (120, 160), dtype=np.uint8)
    (tmp_path / "walk").mkdir()
    for i in range(6):  # one view again and again: every answer names an earlier frame
        cv2.imwrite(str(tmp_path / "walk" / f"{i}.png"), np.roll(texture, i, axis=1))
    gt = tmp_path / "walk.csv"
    gt.write_text("query,matching_refs\n")  # no revisit: the way to count false loop closures
    code, out = _loops(capsys, "--sequence", tmp_path / "walk", "--gt", gt, "--method", "orb-bow", "--json",
                       "--exclude", "0")  # fmt: skip
    figures = json.loads(out.out)["methods"]["orb-bow"]
    assert code == 0 and figures["positives"] == 0 and figures["queries"] == 6
    assert figures["recognized"] >= 3 and figures["false"] == 1.0 and figures["recall_at_100_precision"] == 0
    assert "no frame has a true match more than --exclude 0 frames before it" in out.err
    assert f"orb-bow {figures['recognized']} of 6" in out.err
    # matches all inside the excluded window: the same (positives count reachable matches only)
    gt.write_text("query,matching_refs\n4,2\n5,3 4\n")
    code, out = _loops(capsys, "--sequence", tmp_path / "walk", "--gt", gt, "--method", "orb-bow", "--json",
                       "--exclude", "2")  # fmt: skip
    assert code == 0 and json.loads(out.out)["methods"]["orb-bow"]["positives"] == 0
    assert "more than --exclude 2 frames before it" in out.err
    gt.write_text("query,matching_refs\n4,1\n")  # 3 back: reachable at --exclude 2, no note
    code, out = _loops(capsys, "--sequence", tmp_path / "walk", "--gt", gt, "--method", "orb-bow", "--json",
                       "--exclude", "2")  # fmt: skip
    assert json.loads(out.out)["methods"]["orb-bow"]["positives"] == 1 and "0 of 0" not in out.err


def test_unreadable_image_names_the_file(tiny_traversals):
    (tiny_traversals / "ref" / "004.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"004\.png: cannot read the image"):
        [load_image(p) for p in list_images(tiny_traversals / "ref")]


def test_a_jpeg_cut_short_is_refused_not_read_half_grey(tmp_path):
    import cv2

    from slam.io.common import read_image

    rng = np.random.default_rng(0)
    _, data = cv2.imencode(".jpg", rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
    whole, cut = tmp_path / "whole.jpg", tmp_path / "cut.jpg"
    whole.write_bytes(data.tobytes() + b"trailing bytes some cameras append" * 100)  # 3.4 kB
    cut.write_bytes(data.tobytes()[: len(data) // 2])
    assert cv2.imread(str(cut)) is not None  # OpenCV decodes it, the lower half grey
    assert load_image(whole).shape == (240, 320, 3)
    with pytest.raises(LoopDataError, match=r"cut\.jpg: JPEG file cut short"):
        load_image(cut)
    assert read_image(cut) is None and read_image(whole) is not None  # a sequence skips the frame


@pytest.mark.parametrize("keep", [0.5, 0.9, -12])  # inside the image data; only the end chunk lost
def test_a_png_cut_short_is_refused(tmp_path, keep):
    import cv2

    from slam.io.common import read_image

    rng = np.random.default_rng(0)
    _, data = cv2.imencode(".png", rng.integers(0, 255, (120, 160), dtype=np.uint8))
    data = data.tobytes()
    cut = tmp_path / "cut.png"
    cut.write_bytes(data[: int(len(data) * keep)] if keep > 0 else data[:keep])
    with pytest.raises(LoopDataError, match=r"cut\.png: cannot read the image"):
        load_image(cut)  # libpng refuses a stream without its end; nothing is half decoded
    assert read_image(cut) is None


def test_negative_bootstrap_is_refused_before_any_work(tiny_traversals, capsys):
    code, out = _loops(capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query",
                       "--gt", tiny_traversals / "gt.csv", "--bootstrap", "-1")  # fmt: skip
    assert code == 2 and "--bootstrap must be >= 0, got -1" in out.err and not out.out
    code, out = _loops(capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query",
                       "--gt", tiny_traversals / "gt.csv", "--bootstrap-block", "0")  # fmt: skip
    assert code == 2 and "--bootstrap-block must be >= 1, got 0" in out.err and not out.out


def test_unwritable_answers_file_is_refused_before_any_work(tiny_traversals, capsys):
    missing = tiny_traversals / "no" / "a.csv"
    code, out = _loops(capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query",
                       "--gt", tiny_traversals / "gt.csv", "--answers", missing)  # fmt: skip
    assert code == 2 and "a.csv: cannot write: directory" in out.err and "does not exist" in out.err


def test_conflicting_or_impossible_options_are_refused_before_any_work(tiny_traversals, capsys, monkeypatch):
    import slam.evaluation.loops

    def no_images(path):
        raise AssertionError(f"{path} read: the options should have been refused first")

    # the command imports them from slam.evaluation.loops when it runs
    monkeypatch.setattr(slam.evaluation.loops, "load_image", no_images)
    monkeypatch.setattr(slam.evaluation.loops, "list_images", no_images)
    ref, query, gt = tiny_traversals / "ref", tiny_traversals / "query", tiny_traversals / "gt.csv"
    two = ("--ref", ref, "--query", query, "--gt", gt)
    for args, message in (
        ((*two, "--plot", tiny_traversals / "pr.txt"), "pr.txt: --plot writes an image named by its"),
        ((*two, "--plot", tiny_traversals / "pr"), "--plot writes an image named by its extension; one of"),
        ((*two, "--answers", gt), "gt.csv: --answers would overwrite the ground truth --gt"),
        ((*two, "--answers", tiny_traversals / "x.png", "--plot", tiny_traversals / "x.png"),
         "given to both --answers and --plot"),
        ((*two, "--location-size", "4", "--images-per-location", "2", "6"),
         "--images-per-location 6: T must be between 1 and the location size B = 4"),
        ((*two, "--location-size", "0"), "--location-size must be >= 1, got 0"),
        ((*two, "--sequence", ref), "give one of --ref/--query, --sequence DIR or SEQUENCE, not --ref"),
        (("--sequence", ref, "--gt", gt, "--location-size", "4"),
         "--location-size: only for two traversals (--ref/--query)"),
        (("--sequence", ref, "--gt", gt, "--exclude", "-5"), "--exclude must be >= 0, got -5"),
        (("synthetic:hallway", "--gt", tiny_traversals / "nope.csv"), "nope.csv: no such ground-truth file"),
    ):  # fmt: skip
        code, out = _loops(capsys, *args)
        assert code == 2 and message in out.err and not out.out, (args, out.err)


def test_figures_are_printed_before_the_files_and_a_failed_write_keeps_the_old_file(
    tiny_traversals, capsys, monkeypatch
):
    import slam.cli.loops

    answers = tiny_traversals / "answers.csv"
    answers.write_text("the previous answers\n")

    def full_disk(results, path):
        Path(path).write_text("half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(slam.cli.loops, "write_answers", full_disk)
    code, out = _loops(capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query",
                       "--gt", tiny_traversals / "gt.csv", "--method", "kadir-brady/sift",
                       "--images-per-location", "1", "--location-size", "2", "--bootstrap", "0",
                       "--answers", answers)  # fmt: skip
    assert code == 2 and "answers.csv: cannot write the answers: No space left on device" in out.err
    assert "kadir-brady/sift" in out.out  # the table came first
    assert answers.read_text() == "the previous answers\n"  # the old file is untouched ...
    assert sorted(p.name for p in tiny_traversals.iterdir()) == ["answers.csv", "gt.csv", "query", "ref"]


def test_a_method_that_cannot_learn_from_the_images_is_a_clear_error(tiny_traversals, capsys):
    # blank images: no salient regions, so seed 000's Gabor distance scales cannot be fitted
    code, out = _loops(capsys, "--ref", tiny_traversals / "ref", "--query", tiny_traversals / "query",
                       "--gt", tiny_traversals / "gt.csv", "--method", "kadir-brady/gabor",
                       "--images-per-location", "1", "--location-size", "2")  # fmt: skip
    assert code == 2 and "kadir-brady/gabor: cannot learn from the 2 training images: no regions" in out.err


def test_no_input_mode_is_a_usage_error(capsys):
    code, out = _loops(capsys)
    assert code == 2 and "give --ref and --query" in out.err


# -- real data ------------------------------------------------------------------------------------
def test_recognizer_finds_a_training_image_again():
    from landmarks.recognition import PatchRecognizer, PatchRecognizerConfig

    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")[:12]]
    rec = PatchRecognizer(
        PatchRecognizerConfig(detector="kadir-brady", descriptor="sift", min_similarity=0.0)
    )
    for i, image in enumerate(ref):
        rec.add(image, i // 4)
    assert len(rec.database) > 10
    for i in (1, 5, 9):
        a = rec.query(ref[i])
        assert a.place == i // 4 and a.evidence["recognized"], a.evidence


def test_corridor_two_traversals_json(tmp_path, capsys):
    root = shared_dataset("corridor-dev")
    ours = "kadir-brady+mst-laf/sift-affine"
    code, out = _loops(capsys, "--ref", root / "ref", "--query", root / "query",
                       "--gt", root / "ground_truth.csv", "--method", ours,
                       "--method", "orb-bow", "--images-per-location", "5", "--json",
                       "--answers", tmp_path / "answers.csv")  # fmt: skip
    assert code == 0, out.err
    result = json.loads(out.out)
    assert result["location_size"] == 8 and result["places"] == 7
    for name in (ours, "orb-bow"):
        m = result["methods"][name]
        for key in (
            "correct",
            "false",
            "not_recognized",
            "recall_at_100_precision",
            "auc_pr",
            "seconds",
            "queries",
        ):
            assert key in m
        assert m["queries"] == 56
        assert m["correct"] + m["false"] == pytest.approx(1.0)
    # measured (docs/results/loops.md, 2026-12-22), T = 5: ours 0.963 correct (0.037 false), 3.6 % not
    # recognized, R@100%P 0.93, AP 0.93; orb-bow 0.96, 12.5 %, 0.14, 0.80.  The aim is
    # >= 0.95 correct, <= 0.05 false: 52 of 54.  The answers have been the same on every x86 CPU
    # tried since dc3aed6; one answer of slack (51 of 54, 0.944) for a CPU not tried.
    mine, orb = result["methods"][ours], result["methods"]["orb-bow"]
    assert mine["correct_count"] >= 51 and mine["correct"] >= 0.94 and mine["not_recognized"] <= 0.05
    assert mine["auc_pr"] >= 0.9 and mine["auc_pr"] > orb["auc_pr"] and orb["correct"] >= 0.9
    assert mine["recall_at_100_precision"] > orb["recall_at_100_precision"] + 0.5
    for m in (mine, orb):  # 95 % bootstrap intervals over the queries, blocks of 4 queries
        assert m["bootstrap_block"] == 4
        for key in ("recall_at_100_precision", "auc_pr"):
            lo, hi = m[f"{key}_ci"]
            assert lo <= m[key] <= hi
    # the paired comparison, measured (docs/results/loops.md): AP +0.125 [+0.02, +0.24], higher in 98 % of
    # the resamples; R@100%P +0.79 [+0.02, +0.89], higher in 98 %
    (c,) = result["comparisons"]
    assert c["method"] == ours and c["baseline"] == "orb-bow" and c["images_per_location"] == 5
    assert c["auc_pr_difference"] == pytest.approx(mine["auc_pr"] - orb["auc_pr"], abs=1e-3)
    assert c["auc_pr_higher_fraction"] > 0.95 and c["recall_at_100_precision_higher_fraction"] > 0.9
    lo, hi = c["recall_at_100_precision_difference_ci"]
    assert lo < c["recall_at_100_precision_difference"] < hi
    # every answer in the CSV, consistent with the figures
    with open(tmp_path / "answers.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 56 and {r["images_per_location"] for r in rows} == {"5"}
    for name, m in ((ours, mine), ("orb-bow", orb)):
        mine_rows = [r for r in rows if r["method"] == name]
        assert [int(r["query"]) for r in mine_rows] == list(range(56))
        assert sum(r["recognized"] == "1" for r in mine_rows) == m["recognized"]
        assert sum(r["recognized"] == r["correct"] == "1" for r in mine_rows) == m["correct_count"]
        # the threshold printed for 100 % precision keeps only right answers, as many as its recall
        at = m["threshold_at_100_precision"]
        kept = [r for r in mine_rows if r["place"] != "" and float(r["score"]) >= at]
        assert all(r["correct"] == "1" for r in kept)
        assert len(kept) == round(m["recall_at_100_precision"] * m["positives"])
        curve = m["pr_curve"]
        assert len(curve["threshold"]) == len(curve["precision"]) == len(curve["recall"])
        assert curve["threshold"] == sorted(curve["threshold"], reverse=True)


def test_corridor_as_one_walk(tmp_path, capsys):
    root = shared_dataset("corridor-dev")
    n_ref = len(list_images(root / "ref"))
    truth = read_ground_truth(root / "ground_truth.csv", len(list_images(root / "query")), n_ref)
    walk_truth = {i: set() for i in range(n_ref)} | {n_ref + q: refs for q, refs in truth.items()}
    write_ground_truth(tmp_path / "walk.csv", walk_truth)
    code, out = _loops(capsys, "--sequence", root / "ref", root / "query", "--gt", tmp_path / "walk.csv",
                       "--method", "kadir-brady/sift", "--json", "--plot", tmp_path / "pr.png")  # fmt: skip
    assert code == 0, out.err
    m = json.loads(out.out)["methods"]["kadir-brady/sift"]
    assert m["queries"] == 2 * n_ref and m["positives"] == n_ref
    # measured (docs/results/loops.md): AP 0.034 -- frame-level answers across the two walks are rare
    assert 0.01 < m["auc_pr"] < 1.0
    assert (tmp_path / "pr.png").stat().st_size > 1000


def test_posed_real_sequence_needs_no_odometry_and_takes_gt(tmp_path, capsys):
    # EuRoC has ground truth but no odometry; `slam loops` needs neither odometry nor, with --gt, poses
    root = shared_dataset("euroc-v1-01-start")
    args = (root, "--method", "kadir-brady/gabor", "--stride", "10", "--exclude", "3", "--bootstrap", "0",
            "--json")  # fmt: skip
    code, out = _loops(capsys, *args)
    assert code == 0, out.err
    result = json.loads(out.out)
    assert result["mode"] == "one walk, truth from poses (0.5 m, 30 deg)" and result["frames"] == 10
    gt = tmp_path / "walk.csv"
    gt.write_text("query,matching_refs\n8,0 1\n9,2\n")  # indices of the frames used (every 10th)
    code, out = _loops(capsys, *args, "--gt", gt)
    assert code == 0, out.err
    result = json.loads(out.out)
    assert result["mode"] == "one walk, truth from --gt" and result["gt"] == str(gt)
    assert result["methods"]["kadir-brady/gabor"]["positives"] == 2
    gt.write_text("query,matching_refs\n3,7\n")
    code, out = _loops(capsys, *args, "--gt", gt)
    assert code == 2 and f"{gt}: frame 3 is matched to frame 7, which is not earlier" in out.err


def test_hallway_laps_are_written_in_the_two_traversal_layout(tmp_path):
    """benchmarks/studies/bench_loops_hallway.py's data: lap 0 as ref/, lap 1 as query/, truth from poses."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "studies"))
    from bench_loops_hallway import write_two_laps

    counts = write_two_laps("synthetic:hallway?size=small&laps=2&seed=0", 10, tmp_path, downsample=2)
    refs, queries = list_images(tmp_path / "ref"), list_images(tmp_path / "query")
    assert (len(refs), len(queries)) == (counts["refs"], counts["queries"]) and len(refs) >= 20
    assert load_image(refs[0]).shape == (240, 320, 3)  # written at 160x120, read back upsampled
    truth = read_ground_truth(tmp_path / "ground_truth.csv", len(queries), len(refs))
    assert sum(bool(v) for v in truth.values()) == counts["with_match"] >= 0.9 * len(queries)
    # a lap later the robot is back where it was: query q is near reference q (every 10th frame, 1 m)
    aligned = sum(bool({q - 1, q, q + 1} & refs_q) for q, refs_q in truth.items())
    assert aligned >= 0.9 * len(queries)
