"""Robustness of the Table-1 comparison: 22 variants of seed 001's protocol on one corridor.

One evaluation on 56 queries is fragile: recall at 100 % precision falls to the rank of the first
confident false answer.  This script repeats ``slam loops``'s two-traversal protocol
(:func:`slam.evaluation.loops.evaluate_two_traversals`) for every location size ``B`` of 4, 6, 8, 10,
every ``T <= B`` of 2, 3, 5, and both directions (the query traversal as the map and the
reference traversal as queries, the truth transposed): 22 evaluations per method.  It prints

- one row per variant: each method's recall at 100 % precision, AP, correct and not recognized;
- how often the first method beats the second on each figure, and their means;
- per variant the paired bootstrap of the first method against the second
  (:func:`slam.evaluation.loops.paired_bootstrap`, 1000 resamples of the queries in blocks of
  consecutive ones): the difference in recall at 100 % precision and in AP with its 95 %
  interval, and how many variants resolve a difference (an interval that excludes 0) for either
  method;
- how a score threshold for 100 % precision carries over between variants: each variant's
  ``threshold_at_100_precision`` applied to every other variant of the same method (precision
  and recall there), and the median of the variants' thresholds applied to all of them;
- for ``KeyframeRecognizer`` methods, the trade of a stricter decision margin (``min_margin``)
  at ``T = 5``, pooled over the variants, recomputed from the answers' recorded support and
  margin (a query is recognized at ``min_margin = m`` when its support is >= ``min_support``
  and its margin >= ``m``; PR figures do not depend on it).

``--out FILE.json`` keeps every answer (place, score, support, recognized, correct) for offline
analysis; ``--from FILE.json`` prints the same analysis from such a file without evaluating
again.  Needs ``../shared/data/corridor-dev`` (or ``--data DIR`` in the same layout).

    OPENBLAS_NUM_THREADS=1 python benchmarks/studies/bench_loops_variants.py [--jobs 2] [--out v.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per worker (docs/benchmarks.md)

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import numpy as np
from _common import SHARED_DATA, environment, paired_difference, table

from landmarks.recognition.keyframe import KeyframeRecognizer, KeyframeRecognizerConfig
from landmarks.recognition.place import PlaceAnswer
from slam.evaluation.loops import (
    METHODS,
    MethodResult,
    evaluate_two_traversals,
    list_images,
    load_image,
    method_factory,
    paired_bootstrap,
    read_ground_truth,
)

DEFAULT_DATA = SHARED_DATA / "corridor-dev"
LOCATION_SIZES = (4, 6, 8, 10)
IMAGES_PER_LOCATION = (2, 3, 5)
# min_margin in steps of the default (0.25 since the ratio weight; 1 in runs recorded before it)
MARGIN_STEPS = (1, 2, 3, 4, 5)


def variants() -> list[tuple[str, int, int]]:
    return [
        (direction, b, t)
        for direction in ("ref->query", "query->ref")
        for b in LOCATION_SIZES
        for t in IMAGES_PER_LOCATION
        if t <= b
    ]


def load_corridor(data: Path, direction: str):
    """Map images, query images and truth (query index -> set of map indices) for a direction."""
    ref = [load_image(p) for p in list_images(data / "ref")]
    query = [load_image(p) for p in list_images(data / "query")]
    truth = read_ground_truth(data / "ground_truth.csv", len(query), len(ref))
    if direction == "ref->query":
        return ref, query, truth
    transposed: dict[int, set[int]] = {r: set() for r in range(len(ref))}
    for q, refs in truth.items():
        for r in refs:
            transposed[r].add(q)
    return query, ref, transposed


_CORRIDOR: dict[str, tuple] = {}  # per worker process: direction -> (map, queries, truth)


def _load_worker(data: str) -> None:
    for direction in ("ref->query", "query->ref"):
        _CORRIDOR[direction] = load_corridor(Path(data), direction)


def run_one(method: str, direction: str, b: int, t: int) -> dict:
    """One method on one variant: its figures and every answer (JSON-ready)."""
    mapped, queries, truth = _CORRIDOR[direction]
    result = evaluate_two_traversals(method_factory(method), mapped, queries, truth, b, t)
    answers = [
        {
            "place": a.place,
            "score": float(a.score),
            "support": float(a.evidence.get("best", 0.0)),
            "recognized": bool(a.recognized),
            "correct": bool(c),
        }
        for a, c in zip(result.answers, result.correct_flags, strict=True)
    ]
    return {"method": method, "direction": direction, "B": b, "T": t,
            "figures": result.figures(), "answers": answers, "has_truth": result.has_truth}  # fmt: skip


def as_result(run: dict) -> MethodResult:
    """A recorded run back as a :class:`MethodResult` (what the bootstrap resamples)."""
    answers = [PlaceAnswer(a["place"], a["score"]) for a in run["answers"]]
    return MethodResult(run["method"], answers, [a["correct"] for a in run["answers"]],
                        sum(run["has_truth"]), 0.0, 0.0, has_truth=run["has_truth"])  # fmt: skip


def margin_trade(runs: list[dict], min_support: float, step: float) -> list[list[object]]:
    """Correct and not-recognized rates at each ``min_margin`` (``MARGIN_STEPS`` times ``step``),
    pooled over ``runs``."""
    rows = []
    for m in (k * step for k in MARGIN_STEPS):
        rec = correct = total = 0
        for run in runs:
            for a in run["answers"]:
                total += 1
                if a["place"] is not None and a["support"] >= min_support and a["score"] >= m:
                    rec += 1
                    correct += a["correct"]
        rows.append([m, correct / rec if rec else 0.0, (total - rec) / total, rec, total])
    return rows


def _kept(run: dict, threshold: float) -> list[bool]:
    """Correct flags of the run's answers scoring at least ``threshold``."""
    return [a["correct"] for a in run["answers"] if a["place"] is not None and a["score"] >= threshold]


def threshold_transfer(runs: list[dict]) -> dict:
    """Each run's threshold for 100 % precision applied to every other run (of one method).

    Returns the runs' thresholds (None: the best-scored answer was false), the share of ordered
    pairs that keep 100 % precision, the mean and worst precision and the mean recall over the
    pairs, and the same three for the median threshold applied to every run.
    """
    thresholds = [as_result(r).precision_recall()["threshold_at_100_precision"] for r in runs]

    def apply(run: dict, threshold: float) -> tuple[float, float]:
        kept = _kept(run, threshold)
        return (sum(kept) / len(kept) if kept else 1.0), sum(kept) / sum(run["has_truth"])

    pairs = [apply(runs[j], ti) for i, ti in enumerate(thresholds) if ti is not None
             for j in range(len(runs)) if j != i]  # fmt: skip
    given = sorted(t for t in thresholds if t is not None)
    median = float(np.median(given)) if given else None
    pooled = [apply(r, median) for r in runs] if median is not None else []
    return {
        "thresholds": thresholds,
        "pairs": len(pairs),
        "perfect_share": sum(p == 1.0 for p, _ in pairs) / len(pairs) if pairs else float("nan"),
        "mean_precision": float(np.mean([p for p, _ in pairs])) if pairs else float("nan"),
        "worst_precision": min((p for p, _ in pairs), default=float("nan")),
        "mean_recall": float(np.mean([r for _, r in pairs])) if pairs else float("nan"),
        "median_threshold": median,
        "median_mean_precision": float(np.mean([p for p, _ in pooled])) if pooled else float("nan"),
        "median_worst_precision": min((p for p, _ in pooled), default=float("nan")),
        "median_mean_recall": float(np.mean([r for _, r in pooled])) if pooled else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--data", type=Path, default=DEFAULT_DATA, help="folder with ref/, query/ and ground_truth.csv"
    )
    ap.add_argument(
        "--method",
        nargs=2,
        default=["kadir-brady+mst-laf/sift-affine", "orb-bow"],
        choices=list(METHODS),
        metavar=("OURS", "BASELINE"),
        help="the two methods compared (default: kadir-brady+mst-laf/sift-affine orb-bow)",
    )
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", type=Path, help="write every answer of every run to this JSON file")
    ap.add_argument("--from", dest="recorded", type=Path, metavar="FILE",
                    help="analyse the runs of an earlier --out file instead of evaluating")  # fmt: skip
    args = ap.parse_args(argv)
    print(environment())
    default = KeyframeRecognizerConfig()
    decision = {"min_support": default.min_support, "min_margin": default.min_margin}
    if args.recorded:
        try:
            recorded = json.loads(args.recorded.read_text())
            runs = recorded["runs"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"{args.recorded}: not a file written by --out ({exc})", file=sys.stderr)
            return 2
        print(f"runs recorded in {args.recorded}; methods: {args.method[0]} against {args.method[1]}\n")
        if "decision" in recorded:
            decision = recorded["decision"]
        else:  # written before the file kept it: its scores may be in other units than today's
            print(f"(no decision thresholds recorded: the min_margin table uses today's, {decision})\n")
    else:
        if not (args.data / "ground_truth.csv").is_file():
            print(f"{args.data}: no ground_truth.csv (the layout of docs/formats.md)", file=sys.stderr)
            return 2
        print(f"data: {args.data}; methods: {args.method[0]} against {args.method[1]}; {args.jobs} workers")
        tasks = [(m, d, b, t) for d, b, t in variants() for m in args.method]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(max(1, args.jobs), initializer=_load_worker,
                                 initargs=(str(args.data),)) as pool:  # fmt: skip
            runs = list(pool.map(run_one, *zip(*tasks, strict=True)))
        print(f"{len(runs)} evaluations in {time.perf_counter() - t0:.0f} s\n")
        if args.out:
            args.out.write_text(json.dumps({"data": str(args.data), "decision": decision, "runs": runs}))

    run_of = {(r["method"], r["direction"], r["B"], r["T"]): r for r in runs}
    by = {key: r["figures"] for key, r in run_of.items()}
    ours, base = args.method
    pairs = [(by[(ours, d, b, t)], by[(base, d, b, t)]) for d, b, t in variants()]
    paired = [paired_bootstrap(as_result(run_of[(ours, d, b, t)]), as_result(run_of[(base, d, b, t)]))
              for d, b, t in variants()]  # fmt: skip
    r100, ap = "recall_at_100_precision", "auc_pr"
    rows = [[d, b, t, round(fo[r100], 3), round(fo[ap], 3), round(fo["correct"], 3),
             round(fo["not_recognized"], 3), round(fb[r100], 3), round(fb[ap], 3), paired_difference(c, r100),
             paired_difference(c, ap)]
            for (d, b, t), (fo, fb), c in zip(variants(), pairs, paired, strict=True)]  # fmt: skip
    n = len(pairs)
    print(table(["direction", "B", "T", "ours R@100%P", "ours AP", "ours correct", "ours not rec.",
                 "base R@100%P", "base AP", "R@100%P ours - base [95 %]", "AP ours - base [95 %]"],
                rows))  # fmt: skip
    print(f"\nours = {ours}, base = {base}")
    wins_r = sum(fo[r100] > fb[r100] for fo, fb in pairs)
    ties_r = sum(fo[r100] == fb[r100] for fo, fb in pairs)
    wins_ap = sum(fo[ap] > fb[ap] for fo, fb in pairs)
    print(f"ours higher R@100%P in {wins_r} of {n} (ties {ties_r}), higher AP in {wins_ap} of {n}")
    for key, label in ((r100, "R@100%P"), (ap, "AP")):
        lows = [c[f"{key}_difference_ci"][0] for c in paired]
        highs = [c[f"{key}_difference_ci"][1] for c in paired]
        print(f"{label} difference resolved (95 % paired bootstrap interval excludes 0): for ours in "
              f"{sum(lo > 0 for lo in lows)} of {n}, for base in {sum(hi < 0 for hi in highs)}")  # fmt: skip

    def mean(key: str, side: int) -> float:
        return sum(pair[side][key] for pair in pairs) / n

    print(f"means: ours R@100%P {mean(r100, 0):.4f}, AP {mean(ap, 0):.4f}, correct {mean('correct', 0):.4f}, "
          f"not recognized {mean('not_recognized', 0):.4f}; base R@100%P {mean(r100, 1):.4f}, "
          f"AP {mean(ap, 1):.4f}")  # fmt: skip

    print("\nthreshold for 100 % precision taken from one variant and applied to the others:")
    rows = []
    for name in (ours, base):
        tr = threshold_transfer([run_of[(name, d, b, t)] for d, b, t in variants()])
        given = [x for x in tr["thresholds"] if x is not None]
        rows.append([name, f"{min(given):.3g}-{max(given):.3g}" if given else "-", tr["pairs"],
                     round(tr["perfect_share"], 3), round(tr["mean_precision"], 3),
                     round(tr["worst_precision"], 3), round(tr["mean_recall"], 3),
                     "-" if tr["median_threshold"] is None else f"{tr['median_threshold']:.3g}",
                     round(tr["median_mean_precision"], 3), round(tr["median_worst_precision"], 3),
                     round(tr["median_mean_recall"], 3)])  # fmt: skip
    print(table(["method", "thresholds", "pairs", "100 % kept", "precision", "worst", "recall",
                 "median thr.", "precision", "worst", "recall"], rows))  # fmt: skip

    if isinstance(method_factory(ours)(), KeyframeRecognizer):
        min_support = decision["min_support"]
        for label, pick in (("B = 8, ref->query", lambda r: r["B"] == 8 and r["direction"] == "ref->query"),
                            ("all", lambda r: True)):  # fmt: skip
            sel = [r for r in runs if r["method"] == ours and r["T"] == 5 and pick(r)]
            print(f"\nmin_margin at T = 5, {label} ({len(sel)} evaluations pooled, "
                  f"min_support {min_support}):")  # fmt: skip
            print(table(["min_margin", "correct", "not recognized", "recognized", "queries"],
                        margin_trade(sel, min_support, decision["min_margin"])))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
