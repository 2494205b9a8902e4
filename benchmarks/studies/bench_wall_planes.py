"""Walls from depth on the rendered hallway: odometry only vs + depth planes (vs + loop closures).

    .venv/bin/python benchmarks/studies/bench_wall_planes.py [--size small|default] [--seeds 0 1]
        [--noise 0.01]

Prints one JSON line per run: ATE (evo-style SE(3) alignment, ``slam.evaluation.trajectory.ate_rmse``), walls,
plane factors, closures, run time.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from geometry.wall_planes import wall_planes
from slam.config import RunConfig
from slam.io import open_sequence
from slam.io.sequence import with_depth_noise
from slam.pipeline import run_sequence
from slam.walls.planes import rigid_alignment, true_wall_errors

VARIANTS = {
    "odometry": {"walls": False, "loops": False},
    "planes": {"walls": True, "loops": False},
    "loops": {"walls": False, "loops": True},
    "planes+loops": {"walls": True, "loops": True},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="small")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--depth-sigma", type=float, help="[walls] plane_depth_sigma (default: the config's)")
    ap.add_argument("--ransac-m", type=float, help="[walls] plane_distance_m (default: the config's)")
    args = ap.parse_args()
    for seed in args.seeds:
        spec = f"synthetic:hallway?size={args.size}&laps=2&seed={seed}"
        for name in args.variants:
            v = VARIANTS[name]
            cfg = RunConfig()
            cfg.walls.enabled, cfg.walls.source, cfg.loops.enabled = v["walls"], "depth", v["loops"]
            if args.depth_sigma is not None:
                cfg.walls.plane_depth_sigma = args.depth_sigma
            if args.ransac_m is not None:
                cfg.walls.plane_distance_m = args.ransac_m
            seq = with_depth_noise(open_sequence(spec), args.noise, seed)
            with tempfile.TemporaryDirectory() as tmp:
                run = run_sequence(seq, Path(tmp) / "m.db", cfg)
            s = run.summary
            row = {
                "seed": seed, "size": args.size, "variant": name, "noise": args.noise,
                "ate_odometry_m": round(s["ate_odometry_m"], 4), "ate_m": round(s["ate_optimized_m"], 4),
                "closures": s["loop_closures_accepted"], "seconds": round(s["seconds"], 1),
            }  # fmt: skip
            if v["walls"]:
                err = true_wall_errors(
                    [np.array(p) for p in s["wall_planes_estimated"]],
                    wall_planes(seq.wall_model),
                    rigid_alignment(run.backend.poses, [k.gt_pose for k in run.frontend.keyframes]),
                )
                seen = [e for e, n in zip(err, s["wall_plane_observations"], strict=True) if n >= 5]
                row |= {
                    "walls": s["wall_planes"], "true_walls_found": len({e[0] for e in err}),
                    "factors": s["wall_plane_factors"], "keyframes_with_planes": s["wall_plane_keyframes"],
                    "keyframes": s["keyframes"],
                    "observations": s["wall_plane_observations"],
                    # walls seen from >= 5 keyframes against the true ones
                    "wall_angle_deg": [round(e[1], 2) for e in seen],
                    "wall_offset_m": [round(e[2], 3) for e in seen],
                }  # fmt: skip
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
