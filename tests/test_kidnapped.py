"""The seeds' premise, shown: in front of a look-alike door the wall lines alone fit several places
equally well, and the salient patches pick the right one (benchmarks/studies/bench_kidnapped.py)."""

import sys
from pathlib import Path

import pytest

from geometry.se3 import pose_distance
from geometry.wall_lines import detect_segments, model_lines
from slam.map.store import load_map
from slam.relocalization.relocalizer import Relocalizer, equally_good, fit_lines, relocalize_lines
from slam.sim.hallway import HallwayConfig, make_hallway

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "studies"))
from bench_kidnapped import query_frames, right, yawed


@pytest.fixture(scope="module")
def kidnapped_frames(small_hallway_map):
    """The small hallway's map (seed 0, two laps); third-lap frames facing a look-alike door."""
    data = load_map(small_hallway_map)
    three = make_hallway(HallwayConfig(seed=0, laps=3, size="small"))
    return data, three, query_frames(three, 1)


@pytest.mark.slow
def test_lines_alone_fit_several_doors_and_patches_pick_the_right_one(kidnapped_frames):
    data, three, frames = kidnapped_frames
    reloc = Relocalizer(data)
    answers = {f.index: reloc.relocalize(f.image) for f in frames}
    gt_kf = [k.gt_pose for k in data.keyframes]
    recognized = [f for f in frames if answers[f.index].recognized]
    # Measured: 80 frames face a look-alike door; the patches recognize 36 of them, 35 at the
    # right place (frame 646, from one tentative match, 8.7 m off), 20 within 0.3 m / 10 deg.
    assert len(frames) >= 60 and len(recognized) >= 30
    wrong = [f for f in recognized if pose_distance(gt_kf[answers[f.index].keyframe], f.gt_pose)[0] > 1.0]
    assert len(wrong) <= 1
    located = [f for f in recognized if right(answers[f.index].pose, f.gt_pose)]
    assert len(located) >= 15

    lines = model_lines(three.wall_model, three.metadata["doors"])
    guesses = yawed(list(data.optimized_poses), [0.0])  # every map keyframe as a starting pose
    lines_fail = 0
    checked = located[:: max(1, len(located) // 12)][:12]
    for f in checked:
        good = equally_good(relocalize_lines(f.image, guesses, three.camera, three.wall_model, lines))
        errors = [pose_distance(a.pose, f.gt_pose)[0] for a in good]
        # The lines alone cannot tell: another pose metres away fits as well, or better.
        if not good or errors[0] > 1.0 or any(e > 1.0 for e in errors[1:]):
            lines_fail += 1
        # The patch pose, refined by the lines, is right.
        refined = fit_lines(
            detect_segments(f.image), answers[f.index].pose, three.camera, three.wall_model, lines
        )
        assert refined is not None and right(refined.pose, f.gt_pose), f.index
    # Measured: on 9 of 12 (maps of 2026-12-23 and -24: 21 and 32 frames located; a second pose 8 m
    # away within 1 association of the right one, or the best line poses 4-5 m off); the study
    # finds it on 27 of 40 door-facing frames (docs/results/kidnapped.md).
    assert lines_fail >= 8
