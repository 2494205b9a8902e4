"""The seeds' premise on the hallway: a kidnapped robot in front of a look-alike door.

A map is made from the first two laps (``slam.pipeline.run_sequence``); the query frames come from
a third lap of the same hallway, never seen by the map, chosen where the camera faces a door
without a poster (a look-alike: every door is the same texture) at 1-6 m.  For each frame:

- **lines alone** (:func:`slam.relocalization.relocalizer.relocalize_lines`): a global search, every keyframe
  pose of the map (optimized) turned by each of ``--yaw`` offsets is a starting guess, refined
  against the wall model's lines seen in the image (pose-only LM, associations at 20, 10, 4 and
  4 px).  Distinct answers (> 0.25 m apart) whose associations are >= 80 % of the best's and
  whose RMS is within 1.5x the best's (floor 0.3 px) are "equally good".  In a corridor of
  identical doors there are several; each is listed with its cost and whether it is right
  (within 0.3 m and 10 deg of the truth).
- **+ salient patches** (:func:`slam.relocalization.relocalizer.relocalize`): the patch pose against the map's
  location database, then the equally good line answer nearest to it is the choice, and the
  patch pose refined by the lines (:func:`slam.relocalization.relocalizer.fit_lines`) is the final pose.

    python benchmarks/studies/bench_kidnapped.py [--seed 0] [--size small] [--every 3] [--yaw -10 0 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import numpy as np
from _common import environment

from geometry.camera import PinholeCamera
from geometry.se3 import invert, pose_distance
from geometry.wall_lines import detect_segments, model_lines
from slam.map.store import load_map
from slam.pipeline import run_sequence
from slam.relocalization.relocalizer import Relocalizer, equally_good, fit_lines, relocalize_lines
from slam.sim.hallway import HallwayConfig, make_hallway


def faces_lookalike_door(
    world_T_camera: np.ndarray, doors: list[dict], camera: PinholeCamera, near: float = 1.0, far: float = 6.0
) -> dict | None:
    """The nearest door without a poster whose centre (at 1 m height) is in view between near and far (m)."""
    cam_T_world = invert(world_T_camera)
    best = None
    for d in doors:
        if d["poster"] is not None:
            continue
        p = cam_T_world[:3, :3] @ np.array([*d["center"], 1.0]) + cam_T_world[:3, 3]
        uv, z = camera.project(p[None])
        if near <= z[0] <= far and camera.contains(uv, margin=0)[0] and (best is None or z[0] < best[0]):
            best = (z[0], d)
    return None if best is None else best[1]


def right(pose: np.ndarray, truth: np.ndarray) -> bool:
    d, a = pose_distance(pose, truth)
    return d <= 0.3 and a <= 10.0


def yawed(poses: list[np.ndarray], offsets_deg: list[float]) -> list[np.ndarray]:
    """Each pose turned about the world's vertical through its camera centre by each offset."""
    out = []
    for T in poses:
        for deg in offsets_deg:
            c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
            R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            G = T.copy()
            G[:3, :3] = R @ T[:3, :3]
            out.append(G)
    return out


def kidnapped(frame, relocalizer: Relocalizer, guesses, seq, lines) -> dict:
    """Lines alone, then patches, for one frame; everything a row of the table needs."""
    t0 = time.perf_counter()
    answers = relocalize_lines(frame.image, guesses, seq.camera, seq.wall_model, lines)
    good = equally_good(answers)
    t1 = time.perf_counter()
    patch = relocalizer.relocalize(frame.image)
    t2 = time.perf_counter()
    row = {
        "frame": frame.index,
        "line_poses": [
            {
                "matches": a.num_matches,
                "rms_px": a.rms_px,
                "error_m": pose_distance(a.pose, frame.gt_pose)[0],
                "error_deg": pose_distance(a.pose, frame.gt_pose)[1],
                "right": right(a.pose, frame.gt_pose),
            }
            for a in good
        ],
        "patch_recognized": patch.recognized,
        "patch_right": patch.recognized and right(patch.pose, frame.gt_pose),
        "chosen_right": None,
        "refined_right": None,
        "combined_right": None,
        "seconds_lines": t1 - t0,
        "seconds_patches": t2 - t1,
    }
    if patch.recognized:
        row["patch_error_m"] = pose_distance(patch.pose, frame.gt_pose)[0]
        if good:
            chosen = min(good, key=lambda a: np.linalg.norm(a.pose[:3, 3] - patch.pose[:3, 3]))
            row["chosen_right"] = right(chosen.pose, frame.gt_pose)
        segments = detect_segments(frame.image)
        refined = fit_lines(segments, patch.pose, seq.camera, seq.wall_model, lines)
        final = refined.pose if refined is not None else patch.pose
        row["refined_right"] = right(final, frame.gt_pose)
        row["refined_error_m"] = pose_distance(final, frame.gt_pose)[0]
        # Combined: the nearest equally good line pose when it is within a metre of the patch
        # pose (the patches chose among the lines' answers), else the patch pose refined.
        near = good and np.linalg.norm(chosen.pose[:3, 3] - patch.pose[:3, 3]) <= 1.0
        row["combined_right"] = row["chosen_right"] if near else row["refined_right"]
    return row


def query_frames(seq, every: int) -> list:
    """Every ``every``-th third-lap frame facing a look-alike door."""
    laps, doors = seq.metadata["lap"], seq.metadata["doors"]
    picked = [
        f
        for f in seq
        if laps[f.index] == 2 and faces_lookalike_door(f.gt_pose, doors, seq.camera) is not None
    ]
    return picked[::every]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="small", choices=["small", "default"])
    parser.add_argument("--every", type=int, default=3, help="every n-th third-lap frame facing a door")
    parser.add_argument("--yaw", type=float, nargs="+", default=[-10.0, 0.0, 10.0], help="guess yaw offsets")
    parser.add_argument("--map", help="an existing map of the same hallway's first two laps")
    args = parser.parse_args()
    print(environment())
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.map or Path(tmp) / "map.db")
        if not args.map:
            run_sequence(make_hallway(HallwayConfig(seed=args.seed, laps=2, size=args.size)), out)
        data = load_map(out)
    three = make_hallway(HallwayConfig(seed=args.seed, laps=3, size=args.size))
    lines = model_lines(three.wall_model, three.metadata["doors"])
    relocalizer = Relocalizer(data)
    guesses = yawed(list(data.optimized_poses), args.yaw)
    frames = query_frames(three, args.every)
    print(f"{len(frames)} query frames facing a look-alike door; {len(guesses)} line guesses each\n")
    rows = []
    for f in frames:
        r = kidnapped(f, relocalizer, guesses, three, lines)
        rows.append(r)
        print(format_row(r), flush=True)
    print(
        f"\n{len(rows)} frames (seed {args.seed}, {args.size} hallway, third lap, facing a look-alike door)"
    )
    print(totals(rows))


def format_row(r: dict) -> str:
    """One frame: its equally good line poses (associations / RMS, right or how far off), patches."""
    poses = ", ".join(
        f"{p['matches']}/{p['rms_px']:.2f}px " + ("RIGHT" if p["right"] else f"{p['error_m']:.1f}m")
        for p in r["line_poses"]
    )
    patches = "right" if r["patch_right"] else "pose off" if r["patch_recognized"] else "not recognized"
    return (
        f"frame {r['frame']}: {len(r['line_poses'])} equally good line poses [{poses}]; patches {patches}; "
        f"choice right {r['chosen_right']}; refined right {r['refined_right']}; "
        f"combined right {r['combined_right']}; "
        f"{r['seconds_lines']:.1f} s + {r['seconds_patches']:.2f} s"
    )


def totals(rows: list[dict]) -> str:
    counts = [len(r["line_poses"]) for r in rows]
    several = [r for r in rows if len(r["line_poses"]) >= 2]
    found = [r for r in rows if r["patch_recognized"]]
    found_several = [r for r in found if len(r["line_poses"]) >= 2]
    lines = [
        f"lines alone: >= 2 equally good poses in {len(several)} of {len(rows)} (mean {np.mean(counts):.1f}, "
        f"max {max(counts)}); the right pose among them in "
        f"{sum(any(p['right'] for p in r['line_poses']) for r in rows)}; the best-scoring one right in "
        f"{sum(bool(r['line_poses']) and r['line_poses'][0]['right'] for r in rows)}",
        f"+ patches: recognized in {len(found)} "
        f"({sum(r['patch_right'] for r in found)} within 0.3 m / 10 deg); "
        f"nearest equally good line pose right in {sum(bool(r['chosen_right']) for r in found)}; "
        f"patch pose refined by the lines right in {sum(bool(r['refined_right']) for r in found)}; "
        f"combined (nearest line pose within 1 m of the patch pose, else refined) right in "
        f"{sum(bool(r['combined_right']) for r in found)}",
        f"  of the frames with >= 2 equally good line poses: patches recognized {len(found_several)}, "
        f"choice right {sum(bool(r['chosen_right']) for r in found_several)}, refined right "
        f"{sum(bool(r['refined_right']) for r in found_several)}",
        f"time per frame (median): lines {np.median([r['seconds_lines'] for r in rows]):.1f} s, "
        f"patches {np.median([r['seconds_patches'] for r in rows]):.2f} s",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
