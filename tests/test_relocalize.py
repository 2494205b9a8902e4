"""Global relocalization against a saved map: third-lap frames of the small hallway, never seen by
the map, and the ``slam relocalize`` command's answers and errors."""

import argparse
import json
import sys

import cv2
import numpy as np
import pytest

from geometry.se3 import pose_distance
from slam.cli import UsageError
from slam.cli.relocalize import add_parser as add_relocalize_parser
from slam.map.store import load_map, save_map
from slam.relocalization.relocalizer import RelocalizeConfig, Relocalizer, camera_yaw_deg, relocalize
from slam.sim.hallway import HallwayConfig, make_hallway


@pytest.fixture(scope="module")
def small_map(small_hallway_map):
    """The small hallway's map (seed 0, two laps) and every 10th frame of its third lap."""
    path = small_hallway_map
    three = make_hallway(HallwayConfig(seed=0, laps=3, size="small"))
    laps = three.metadata["lap"]
    frames = [f for f in three if laps[f.index] == 2 and f.index % 10 == 0]
    return path, load_map(path), frames


def cli(*argv: str) -> int:
    """``slam relocalize`` through a parser of its own, with slam.cli.main's exit status for bad input."""
    parser = argparse.ArgumentParser(prog="slam")
    add_relocalize_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["relocalize", *argv])
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"slam relocalize: error: {exc}", file=sys.stderr)
        return 2


@pytest.mark.slow
def test_third_lap_frames_are_relocalized_at_the_right_place_and_never_wrongly(small_map):
    _, data, frames = small_map
    reloc = Relocalizer(data)
    gt_kf = [k.gt_pose for k in data.keyframes]
    right_place = right_pose = wrong = 0
    for f in frames:
        r = reloc.relocalize(f.image)
        assert r.candidates or not r.recognized
        if not r.recognized:
            assert r.pose is None and r.keyframe is None and r.reason.startswith(("not recognized", "no "))
            continue
        kf_dist, _ = pose_distance(gt_kf[r.keyframe], f.gt_pose)
        dist, angle = pose_distance(r.pose, f.gt_pose)
        right_place += kf_dist <= 1.0
        wrong += kf_dist > 1.0
        right_pose += dist <= 0.3 and angle <= 10.0
        assert r.num_inliers >= 12 and r.num_landmarks >= 2 and r.rmse_px <= 1.5 and r.score == r.num_inliers
    # Measured on these 28 frames: 18 at the right place, 14 within 0.3 m / 10 deg, none wrong.
    assert len(frames) == 28
    assert wrong == 0
    assert right_place >= 15
    assert right_pose >= 11


@pytest.mark.slow
def test_an_unknown_building_is_not_recognized(small_map):
    """Frames of another seed's hallway (other posters): the map has never seen them."""
    _, data, _ = small_map
    other = make_hallway(HallwayConfig(seed=5, laps=2, size="small"))
    images = [f.image for f in other if f.index % 20 == 0]
    reloc = Relocalizer(data)
    assert not any(reloc.relocalize(im).recognized for im in images)


@pytest.mark.slow
def test_blank_image_and_stricter_thresholds(small_map):
    _, data, frames = small_map
    blank = np.full((data.camera.height, data.camera.width), 128, np.uint8)
    r = relocalize(data, blank)
    assert not r.recognized and r.reason == "no salient regions in the image"
    # A recognized frame is refused once the inlier threshold exceeds its inliers.
    reloc = Relocalizer(data)
    hit = next(f for f in frames if reloc.relocalize(f.image).recognized)
    inliers = reloc.relocalize(hit.image).num_inliers
    strict = relocalize(data, hit.image, RelocalizeConfig(min_inliers=inliers + 1))
    assert not strict.recognized and "PnP inliers" in strict.reason
    with pytest.raises(ValueError, match="the map's camera is 320x240"):
        reloc.relocalize(blank[:100])


@pytest.mark.slow
def test_cli_prints_pose_or_not_recognized_and_json(small_map, tmp_path, capsys):
    path, data, frames = small_map
    reloc = Relocalizer(data)
    hit = next(f for f in frames if reloc.relocalize(f.image).recognized)
    known, blank = tmp_path / "known.png", tmp_path / "blank.jpg"
    cv2.imwrite(str(known), hit.image)
    cv2.imwrite(str(blank), np.full_like(hit.image, 90))
    assert cli(str(path), str(known), str(blank)) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"{known}: keyframe ") and "yaw" in out[0] and "score" in out[0]
    assert out[1] == f"{blank}: not recognized (no salient regions in the image)"
    assert cli(str(path), str(known), str(blank), "--json") == 0
    js = json.loads(capsys.readouterr().out)
    first, second = js["results"]
    assert first["image"] == str(known) and first["recognized"] and not second["recognized"]
    pose = np.array(first["pose"])
    dist, angle = pose_distance(pose, hit.gt_pose)
    assert dist <= 0.3 and angle <= 10.0  # PNG is lossless: the same answer as in memory
    assert first["position"] == pytest.approx(pose[:3, 3].tolist())
    assert first["yaw_deg"] == pytest.approx(camera_yaw_deg(hit.gt_pose), abs=10.0)
    assert np.linalg.norm(first["quaternion_xyzw"]) == pytest.approx(1.0)
    assert first["candidates"] and first["candidates"][0]["num_tentative"] >= 1


@pytest.mark.slow
def test_cli_bad_input_exits_2_and_names_the_file(small_map, tmp_path, capsys):
    path, _, frames = small_map
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), frames[0].image)
    notmap = tmp_path / "notes.db"
    notmap.write_text("hello")
    notimage = tmp_path / "broken.png"
    notimage.write_text("not a png")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), frames[0].image[:120, :160])
    empty = tmp_path / "empty.db"
    data_empty = load_map(path)
    data_empty.landmarks = []
    save_map(empty, data_empty)
    cases = [
        ((str(tmp_path / "missing.db"), str(good)), "missing.db: no such map file"),
        ((str(notmap), str(good)), "notes.db: not a"),
        ((str(path), str(tmp_path / "nothere.png")), "nothere.png: no such image file"),
        ((str(path), str(notimage)), "broken.png: cannot read image"),
        ((str(path), str(small)), "small.png: image is 160x120, the map's camera is 320x240"),
        ((str(empty), str(good)), "empty.db: the map has no landmarks"),
    ]
    for argv, message in cases:
        assert cli(*argv) == 2, argv
        assert message in capsys.readouterr().err
