"""Seconds a query: the default place recognizer against the ORB bag-of-words baseline, interleaved.

``slam loops`` times each method in its own pass over the queries, and on a shared VM the
machine's speed moves by 1.5-2x between passes a few minutes apart, which swamps a 20 % difference.
Here both recognizers learn the same map (corridor-dev, seed 001's Table-1 protocol at T images per
place), then answer every query one after the other, the order alternating from query to query, so
that each pair of timings shares the machine's spell.  Printed: the median seconds a query of each,
the ratio of the medians and the median of the per-query ratios (ours / orb-bow), the share of
ours spent describing the query (timed in a third call, ``describe`` alone), and whether the answers
were the same in every round (they must be: both recognizers are deterministic).

    python benchmarks/speed/bench_recognition.py [--images-per-location 5] [--rounds 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py

import numpy as np
from _common import SHARED_DATA, environment, table
from threadpoolctl import threadpool_limits

from landmarks.recognition.registry import METHODS
from slam.evaluation.loops import learn_places, list_images, load_image

OURS, BASELINE = "kadir-brady+mst-laf/sift-affine", "orb-bow"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=SHARED_DATA / "corridor-dev")
    ap.add_argument("--images-per-location", type=int, default=5)
    ap.add_argument("--location-size", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=2, help="passes over the queries (default 2)")
    args = ap.parse_args()
    if not (args.data / "ref").is_dir():
        print(f"skipped: {args.data} (the corridor's two traversals, ref/ and query/) is not here")
        return 0
    threadpool_limits(1, "blas")  # as `slam` runs (docs/benchmarks.md, section 9)
    print(environment())
    ref = [load_image(p) for p in list_images(args.data / "ref")]
    query = [load_image(p) for p in list_images(args.data / "query")]
    methods = {}
    for name in (OURS, BASELINE):
        t0 = time.perf_counter()
        methods[name] = learn_places(METHODS[name], ref, args.location_size, args.images_per_location)
        setup = time.perf_counter() - t0
        t = args.images_per_location
        print(f"{name}: map of {len(ref)} reference frames, T = {t}, built in {setup:.1f} s")
    methods[OURS].query(query[0])  # compiled kernels loaded, caches warm
    times: dict[str, list[float]] = {OURS: [], BASELINE: [], "describe": []}
    answers: dict[str, list[list]] = {OURS: [], BASELINE: []}
    for r in range(args.rounds):
        got: dict[str, list] = {OURS: [], BASELINE: []}
        for q, image in enumerate(query):
            order = (OURS, BASELINE) if (q + r) % 2 == 0 else (BASELINE, OURS)
            for name in order:
                t = time.perf_counter()
                a = methods[name].query(image)
                times[name].append(time.perf_counter() - t)
                got[name].append((a.place, round(a.score, 9)))
            t = time.perf_counter()
            methods[OURS].describe(image)
            times["describe"].append(time.perf_counter() - t)
        for name in got:
            answers[name].append(got[name])
    ours, base = np.array(times[OURS]), np.array(times[BASELINE])
    rows = [[name, f"{np.median(t):.4f}", f"{np.percentile(t, 90):.4f}"] for name, t in times.items()]
    print(f"\n{len(query)} queries x {args.rounds} rounds, the two methods alternating query by query:")
    print(table(["", "median s a query", "90th percentile"], rows))
    print(f"ratio of the medians (ours / {BASELINE}): {np.median(ours) / np.median(base):.2f}; "
          f"median of the per-query ratios: {np.median(ours / base):.2f}; "
          f"ours slower on {np.mean(ours > base):.0%} of the queries")  # fmt: skip
    print(f"describing the query: {np.median(times['describe']) / np.median(ours):.0%} of ours' median query")
    same = all(a == answers[name][0] for name in answers for a in answers[name])
    print(f"answers the same in every round: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
