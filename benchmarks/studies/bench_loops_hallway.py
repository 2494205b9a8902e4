"""Seed 001's Table 1 on data no setting was chosen on: two laps of rendered hallways.

Every setting of the salient-patch recognizers was chosen on the real corridor (corridor-dev, the
only place-recognition data here), whose held-out part is not available.  This script makes
two-traversal data sets of the layout ``slam loops --ref/--query/--gt`` reads (docs/formats.md)
from the rendered hallway -- 18 identical doors, 10 distinct posters, the repetitive building of
the seeds -- one per building (``seed``: other poster designs, path offsets and lighting):

- ``ref/``: every ``stride``-th frame of lap 0, ``query/``: the same of lap 1 (the robot's second
  pass, on another path offset);
- ``ground_truth.csv``: for each query frame the reference frames whose ground-truth poses are
  within 0.5 m and 30 deg (the loop closures' rule in ``slam run``),

and runs ``slam loops`` on each (its JSON, the paired block bootstrap against orb-bow included),
printing per building and ``T`` both methods' Table-1 rates, recall at 100 % precision and AP,
and the paired differences; then how many (building, T) rows each method leads and how many
differences the bootstrap resolves.

    OPENBLAS_NUM_THREADS=1 python benchmarks/studies/bench_loops_hallway.py [--seeds 0 1 2] [--keep DIR]
        [--ours NAME]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread (docs/benchmarks.md)

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import cv2
import numpy as np
from _common import environment, paired_difference, table

from slam.evaluation.loops import METHODS, write_ground_truth
from slam.evaluation.trajectory import LoopTruth
from slam.io import open_sequence

OURS = "kadir-brady+mst-laf/sift-affine"
BASE = "orb-bow"


def write_two_laps(spec: str, stride: int, out: Path, downsample: int = 1) -> dict:
    """``ref/`` (lap 0), ``query/`` (lap 1) and ``ground_truth.csv`` of a rendered hallway; the
    images shrunk ``downsample`` times (area averaging), e.g. 2 for corridor-dev's 160x120."""
    for folder in ("ref", "query"):  # a kept folder of an earlier run would add its images
        shutil.rmtree(out / folder, ignore_errors=True)
    seq = open_sequence(spec)
    laps = seq.metadata["lap"]
    poses: dict[int, list[np.ndarray]] = {0: [], 1: []}
    for frame in seq:
        lap = laps[frame.index]
        if lap > 1 or frame.index % stride:
            continue
        folder = out / ("ref" if lap == 0 else "query")
        folder.mkdir(parents=True, exist_ok=True)
        image = frame.image
        if downsample > 1:
            size = (image.shape[1] // downsample, image.shape[0] // downsample)
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(folder / f"{len(poses[lap]):05d}.png"), image)
        poses[lap].append(frame.gt_pose)
    near = LoopTruth().is_true  # 0.5 m and 30 deg, the loop closures' rule
    truth = {q: {r for r, R in enumerate(poses[0]) if near(Q, R)} for q, Q in enumerate(poses[1])}
    write_ground_truth(out / "ground_truth.csv", truth)
    return {"refs": len(poses[0]), "queries": len(poses[1]),
            "with_match": sum(bool(v) for v in truth.values())}  # fmt: skip


def run_loops(data: Path, b: int, ts: list[int], ours: str = OURS) -> dict:
    cmd = [sys.executable, "-m", "slam.cli", "loops", "--ref", str(data / "ref"), "--query",
           str(data / "query"), "--gt", str(data / "ground_truth.csv"), "--method", ours, "--method", BASE,
           "--location-size", str(b), "--images-per-location", *map(str, ts), "--json"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode:
        raise SystemExit(f"slam loops failed on {data}:\n{res.stderr}")
    return json.loads(res.stdout)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="buildings (hallway seeds)")
    ap.add_argument("--size", default="default", help="hallway size (default: the demo's)")
    ap.add_argument("--stride", type=int, default=5, help="every n-th frame of a lap (default 5: 0.5 m)")
    ap.add_argument("--location-size", type=int, default=8)
    ap.add_argument("--images-per-location", type=int, nargs="+", default=[2, 3, 5])
    ap.add_argument("--downsample", type=int, default=1,
                    help="shrink the images this many times (2: 160x120, corridor-dev's size; slam loops "
                    "upsamples images narrower than 320 px)")  # fmt: skip
    ap.add_argument("--keep", type=Path, help="write the data sets here (default: a temporary folder)")
    ap.add_argument("--out", type=Path, help="write every run's JSON to this file")
    ap.add_argument("--ours", default=OURS, choices=[m for m in METHODS if m != BASE],
                    help=f"the salient-patch method compared (default {OURS})")  # fmt: skip
    args = ap.parse_args(argv)
    print(environment())
    root = args.keep or Path(tempfile.mkdtemp(prefix="hallway-laps-"))
    rows, runs = [], []
    t0 = time.perf_counter()
    for seed in args.seeds:
        spec = f"synthetic:hallway?seed={seed}&laps=2&size={args.size}"
        data = root / f"seed{seed}"
        counts = write_two_laps(spec, args.stride, data, args.downsample)
        result = run_loops(data, args.location_size, args.images_per_location, args.ours)
        runs.append({"spec": spec, **counts, "result": result})
        print(f"{spec}: {counts['refs']} reference and {counts['queries']} query frames "
              f"({counts['with_match']} with a true match), {result['places']} places",
              flush=True)  # fmt: skip
        comparisons = {c["images_per_location"]: c for c in result["comparisons"]}
        for t in args.images_per_location:
            mine = result["methods"][args.ours]["by_images_per_location"][str(t)]
            base = result["methods"][BASE]["by_images_per_location"][str(t)]
            c = comparisons[t]
            rows.append([seed, t,
                         f"{mine['correct']:.3f} / {mine['not_recognized']:.3f}",
                         f"{base['correct']:.3f} / {base['not_recognized']:.3f}",
                         f"{mine['recall_at_100_precision']:.3f}", f"{base['recall_at_100_precision']:.3f}",
                         paired_difference(c, "recall_at_100_precision"),
                         f"{mine['auc_pr']:.3f}", f"{base['auc_pr']:.3f}",
                         paired_difference(c, "auc_pr")])  # fmt: skip
    print(f"\n{len(args.seeds)} buildings in {time.perf_counter() - t0:.0f} s; data in {root}\n")
    print(table(["seed", "T", "ours correct / not rec.", "orb-bow correct / not rec.", "ours R@100%P",
                 "orb R@100%P", "R@100%P ours - orb [95 %]", "ours AP", "orb AP", "AP ours - orb [95 %]"],
                rows))  # fmt: skip
    comps = [c for r in runs for c in r["result"]["comparisons"]]
    for key, label in (("recall_at_100_precision", "R@100%P"), ("auc_pr", "AP")):
        higher = sum(c[f"{key}_difference"] > 0 for c in comps)
        lower = sum(c[f"{key}_difference"] < 0 for c in comps)
        ours = sum(c[f"{key}_difference_ci"][0] > 0 for c in comps)
        theirs = sum(c[f"{key}_difference_ci"][1] < 0 for c in comps)
        print(f"{label}: ours higher in {higher} of {len(comps)} rows, lower in {lower}; resolved "
              f"(95 % paired block bootstrap) for ours in {ours}, for orb-bow in {theirs}")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
