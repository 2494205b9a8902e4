"""``slam loops``: the loop-closing evaluation on the command line (see :mod:`slam.evaluation.loops`).

Three ways in:

- ``slam loops --ref DIR --query DIR --gt CSV``: two traversals, the Table-1 protocol of seed 001
  (Fraundorfer, Bischof and Ober's natural salient patches);
- ``slam loops --sequence DIR [DIR ...] --gt CSV``: one walk (the folders' images in order, one
  after the other), every frame a query against the earlier part;
- ``slam loops SEQUENCE``: one walk from a sequence with ground-truth poses (the rendered hallway),
  the CSV derived from the poses (an earlier frame within 0.5 m and 30 deg is a true match).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from geometry.compat import renamed_attributes
from slam.cli._common import add_logging_options
from slam.errors import LoopDataError, UsageError

if TYPE_CHECKING:
    import numpy as np

    from slam.evaluation.loops import MethodResult


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "loops",
        help="evaluate place recognition / loop closing against ground truth (seed 001's Table 1, PR)",
        description="Place recognition against ground truth: seed 001's Table-1 rates and precision-recall.",
    )
    p.add_argument("sequence", nargs="?",
                   help="a sequence in any format of 'slam run', e.g. synthetic:hallway; the truth from its "
                   "ground-truth poses, or from --gt")  # fmt: skip
    p.add_argument("--ref", help="folder of the reference traversal's images")
    p.add_argument("--query", help="folder of the query traversal's images")
    p.add_argument(
        "--sequence", dest="walk", nargs="+", metavar="DIR", help="folder(s) of one walk, in order"
    )
    p.add_argument(
        "--gt",
        help="ground truth CSV with the columns query,matching_refs (0-based frame indices; with "
        "SEQUENCE, of the frames used)",
    )
    p.add_argument(
        "--method",
        action="append",
        choices=METHOD_NAMES,
        help="method to evaluate (repeat for several; default: all)",
    )
    p.add_argument(
        "--location-size", type=int, help="two traversals: B, reference frames per place (default 8)"
    )
    p.add_argument(
        "--images-per-location",
        type=int,
        nargs="+",
        help="two traversals: T, training frames per place, one evaluation each (default: 2 3 5, as "
        "seed 001)",
    )
    p.add_argument(
        "--exclude",
        type=int,
        default=10,
        help="one walk: the last N frames before a query are not candidates",
    )
    p.add_argument("--stride", type=int, default=5, help="SEQUENCE: every n-th frame is used (default 5)")
    p.add_argument(
        "--bootstrap",
        type=int,
        default=1000,
        metavar="N",
        help="resamples of the queries for 95 %% intervals and the comparison with orb-bow (default "
        "1000; 0: none)",
    )
    p.add_argument(
        "--bootstrap-block",
        type=int,
        metavar="L",
        help="the bootstrap draws blocks of L consecutive queries (default: the number of queries "
        "to the power 1/3; 1: single queries)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    p.add_argument(
        "--answers",
        help="write every answer to this CSV: method, T, query, place, score, recognized, correct, "
        "has_truth (one row per method, T and query)",
    )
    p.add_argument("--plot", help="write the precision-recall curves to this image (PNG, SVG, PDF, ...)")
    add_logging_options(p)
    p.set_defaults(func=cmd_loops)


BASELINE = "orb-bow"
# The registry's names (landmarks.recognition.registry.METHODS, checked by a test), here so that
# `slam --help` need not import the recognizers.
METHOD_NAMES = [
    "mst-laf/patch",
    "kadir-brady/gabor",
    "kadir-brady/sift",
    "kadir-brady+mst-laf/sift-affine",
    "kadir-brady+mst-laf/sift-affine+distinct",
    "orb-bow",
]


def _rounded(d: dict) -> dict:
    def r(v):
        return round(v, 4) if isinstance(v, float) else [r(x) for x in v] if isinstance(v, list) else v

    return {k: r(v) for k, v in d.items()}


def _figures(result: MethodResult, resamples: int, block: int | None) -> dict:
    from slam.evaluation.loops import bootstrap_intervals, default_block

    f = result.figures()
    if resamples:
        f.update(bootstrap_intervals(result, resamples, block=block))
        f["bootstrap_block"] = default_block(len(result.answers)) if block is None else block
    # the threshold table unrounded: a rounded-up threshold, given back to the method, would drop
    # the answer that sets it, and a precision of 0.99996 is not 1
    exact = ("threshold_at_100_precision", "pr_curve")
    return {**_rounded({k: v for k, v in f.items() if k not in exact}), **{k: f[k] for k in exact}}


def _base(result: MethodResult) -> str:
    """The recognizer's name (``<method> +walk`` is the same recognizer after the walk's checks)."""
    return result.extra.get("base_method", result.method)


def _comparisons(results: list[MethodResult], resamples: int, block: int | None) -> list[dict]:
    """Each method against orb-bow on the same protocol (same ``T``; a walk's answers after the
    walk checks against orb-bow's after the same checks), paired bootstrap."""
    from slam.evaluation.loops import paired_bootstrap

    if not resamples:
        return []

    def protocol(r: MethodResult) -> tuple:
        return r.extra.get("images_per_location"), bool(r.extra.get("walk_checks"))

    out = []
    for base in (r for r in results if _base(r) == BASELINE):
        for r in results:
            if _base(r) != BASELINE and protocol(r) == protocol(base):
                c = paired_bootstrap(r, base, resamples, block=block)
                t, checked = protocol(r)
                if t is not None:
                    c["images_per_location"] = t
                if checked:
                    c["walk_checks"] = True
                out.append(_rounded(c))
    return out


def write_answers(results: list[MethodResult], path: str | Path) -> None:
    """Every answer of every method as a CSV row, for a look at what each method got wrong."""
    import csv

    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        # "recognised": the column's name before the spellings were unified, kept for old scripts
        w.writerow(["method", "images_per_location", "query", "place", "score", "recognized", "correct",
                    "has_truth", "recognised"])  # fmt: skip
        for r in results:
            t = r.extra.get("images_per_location", "")
            for q, (a, c) in enumerate(zip(r.answers, r.correct_flags, strict=True)):
                has = "" if r.has_truth is None else int(r.has_truth[q])
                w.writerow([r.method, t, q, "" if a.place is None else a.place, repr(float(a.score)),
                            int(a.recognized), int(c), has, int(a.recognized)])  # fmt: skip


def _rounded_down(x: float) -> str:
    """``x`` at four decimals, rounded down: as a threshold it still admits the answer scoring ``x``."""
    if 0 < abs(x) < 1e-3:
        return repr(x)
    return f"{math.floor(x * 1e4) / 1e4:.4f}".rstrip("0").rstrip(".")


def _ci(f: dict, key: str) -> str:
    lo, hi = f.get(f"{key}_ci", (None, None))
    return f"{f[key]:.3f}" if lo is None else f"{f[key]:.3f} [{lo:.2f}, {hi:.2f}]"


def _print_table(rows: list[tuple[str, dict]], comparisons: list[dict], mode: str) -> None:
    width = max([32, *(len(name) for name, _ in rows)])
    print(
        f"{'method':<{width}} {'T':>3} {'correct':>8} {'false':>6} {'not rec.':>9} {'R@100%P':>20} "
        f"{'at score':>9} {'AP':>20} {'s/query':>8}"
    )
    for name, f in rows:
        t = f.get("images_per_location", "-")
        at = f.get("threshold_at_100_precision")
        at = "-" if at is None else f">= {_rounded_down(at)}"
        print(
            f"{name:<{width}} {t!s:>3} {f['correct']:>8.3f} {f['false']:>6.3f} {f['not_recognized']:>9.3f} "
            f"{_ci(f, 'recall_at_100_precision'):>20} {at:>9} {_ci(f, 'auc_pr'):>20} {f['seconds']:>8.3f}"
        )
    blocks = sorted({f["bootstrap_block"] for _, f in rows if "bootstrap_block" in f})
    note = f"; [95 % bootstrap interval, blocks of {'/'.join(map(str, blocks))} queries]" if blocks else ""
    print(f"({mode}; correct/false over recognized queries, not recognized over all, as seed 001's Table 1"
          f"{note}; 'at score': the lowest score threshold with 100 % precision here)")  # fmt: skip
    if comparisons:
        print(f"\nagainst {BASELINE} (paired bootstrap: difference [95 % interval], resamples where higher)")
        for c in comparisons:
            t = c.get("images_per_location", "-")
            parts = []
            for key, label in (("recall_at_100_precision", "R@100%P"), ("auc_pr", "AP")):
                lo, hi = c[f"{key}_difference_ci"]
                parts.append(f"{label} {c[f'{key}_difference']:+.3f} [{lo:+.2f}, {hi:+.2f}] "
                             f"{100 * c[f'{key}_higher_fraction']:.0f} %")  # fmt: skip
            print(f"{c['method']:<{width}} {t!s:>3}  " + "   ".join(parts))


DEFAULT_LOCATION_SIZE = 8
DEFAULT_IMAGES_PER_LOCATION = (2, 3, 5)


def _check_options(args: argparse.Namespace) -> None:
    """Every option checked before the evaluation, which takes minutes: a mistake costs nothing."""
    from slam.cli._common import writable_file

    modes = [m for m, given in (("--ref/--query", args.ref or args.query), ("--sequence DIR", args.walk),
                                ("SEQUENCE", args.sequence)) if given]  # fmt: skip
    if len(modes) > 1:
        raise UsageError(f"give one of --ref/--query, --sequence DIR or SEQUENCE, not {' and '.join(modes)}")
    if modes and modes[0] != "--ref/--query":
        options = {"--location-size": args.location_size, "--images-per-location": args.images_per_location}
        given = [o for o, v in options.items() if v is not None]
        if given:
            raise UsageError(f"{' and '.join(given)}: only for two traversals (--ref/--query); a walk has "
                             "no places")  # fmt: skip
    b = DEFAULT_LOCATION_SIZE if args.location_size is None else args.location_size
    ts = list(DEFAULT_IMAGES_PER_LOCATION if args.images_per_location is None else args.images_per_location)
    if b < 1:
        raise UsageError(f"--location-size must be >= 1, got {b}")
    for t in ts:
        if not 1 <= t <= b:
            raise UsageError(f"--images-per-location {t}: T must be between 1 and the location size B = {b}")
    args.location_size, args.images_per_location = b, ts
    if args.exclude < 0:
        raise UsageError(f"--exclude must be >= 0, got {args.exclude}")
    if args.stride < 1:
        raise UsageError(f"--stride must be >= 1, got {args.stride}")
    if args.bootstrap < 0:
        raise UsageError(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.bootstrap_block is not None and args.bootstrap_block < 1:
        raise UsageError(f"--bootstrap-block must be >= 1, got {args.bootstrap_block}")
    if args.gt and not Path(args.gt).is_file():
        raise UsageError(f"{args.gt}: no such ground-truth file")
    outputs = {}
    for option, out in (("--answers", args.answers), ("--plot", args.plot)):
        if out:
            path = writable_file(Path(out)).resolve()
            if args.gt and path == Path(args.gt).resolve():
                raise UsageError(f"{out}: {option} would overwrite the ground truth --gt")
            if path in outputs.values():
                raise UsageError(f"{out}: given to both --answers and --plot")
            outputs[option] = path
    if args.plot:
        formats = _plot_formats()
        suffix = Path(args.plot).suffix.lower().lstrip(".")
        if suffix not in formats:
            raise UsageError(f"{args.plot}: --plot writes an image named by its extension; one of "
                             f"{', '.join('.' + f for f in sorted(formats))}")  # fmt: skip


def _plot_formats() -> set[str]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    return set(FigureCanvasAgg(Figure()).get_supported_filetypes())


def _replace_atomically(path: str | Path, write: Callable[[Path], None]) -> None:
    """``write`` a temporary file beside ``path``, then rename it: a failed write leaves the old file."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def cmd_loops(args: argparse.Namespace) -> int:
    from slam.evaluation.loops import method_factory, plot_precision_recall

    names = args.method or list(METHOD_NAMES)
    _check_options(args)
    try:
        factories = {n: method_factory(n) for n in names}
        if args.ref or args.query:
            results, meta = _two_traversals(args, factories)
        elif args.walk:
            results, meta = _walk(args, factories)
        elif args.sequence:
            results, meta = _posed_sequence(args, factories)
        else:
            raise LoopDataError(
                "give --ref and --query, --sequence DIR, or a SEQUENCE with ground-truth poses"
            )
    except LoopDataError as exc:
        raise UsageError(str(exc)) from exc
    _note_if_nothing_to_find(results, args, meta["mode"])
    rows = [(r.method, _figures(r, args.bootstrap, args.bootstrap_block)) for r in results]
    comparisons = _comparisons(results, args.bootstrap, args.bootstrap_block)
    if args.json:
        methods: dict[str, dict] = {}
        for r, (name, f) in zip(results, rows, strict=True):
            if r.extra.get("walk_checks"):  # after the walk's checks: beside the method's own figures
                methods.setdefault(_base(r), {})["after_walk_checks"] = f
                continue
            entry = methods.setdefault(name, {})
            if "images_per_location" in f:
                entry.setdefault("by_images_per_location", {})[str(f["images_per_location"])] = f
                entry.update(f)  # the last T given (default 5) at the top level
            else:
                entry.update(f)
        print(json.dumps({**meta, "methods": methods, "comparisons": comparisons}, indent=2))
    else:
        _print_table(rows, comparisons, meta["mode"])
    sys.stdout.flush()
    # the figures are out before any file is written: a full disk loses a file, not the evaluation
    writes = []
    if args.plot:
        writes.append((args.plot, "the plot", lambda tmp: plot_precision_recall(results, tmp, meta["mode"])))
    if args.answers:
        writes.append((args.answers, "the answers", lambda tmp: write_answers(results, tmp)))
    for path, what, write in writes:
        try:
            _replace_atomically(path, write)
        except OSError as exc:
            raise UsageError(f"{path}: cannot write {what}: {exc.strerror or exc}") from exc
        if path == args.plot and not args.json:
            print(f"precision-recall plot: {path}")
    return 0


def _note_if_nothing_to_find(results: list[MethodResult], args: argparse.Namespace, mode: str) -> None:
    """Say so when no query has a true match it could find: recall and AP are then 0 of 0.

    Not an error: a walk without a revisit is how one measures false loop closures.
    """
    if not results or any(r.positives for r in results):
        return
    where = (f"no frame has a true match more than --exclude {args.exclude} frames before it"
             if mode.startswith("one walk") else "no query has a true match")  # fmt: skip
    answered = ", ".join(f"{r.method} {r.figures()['recognized']} of {len(r.answers)}" for r in results)
    _progress(f"{where}, so recall at 100 % precision and AP are 0 of 0 (printed as 0); every answer "
              f"given is a false one (answered: {answered})")  # fmt: skip


def _need_gt(args: argparse.Namespace) -> Path:
    if not args.gt:
        raise LoopDataError("--gt CSV is required with --ref/--query and --sequence DIR")
    return Path(args.gt)


def _two_traversals(args, factories):
    from slam.evaluation.loops import (
        evaluate_two_traversals,
        list_images,
        load_image,
        place_blocks,
        read_ground_truth,
    )

    if not (args.ref and args.query):
        raise LoopDataError("two traversals need both --ref DIR and --query DIR")
    ref_files, query_files = list_images(args.ref), list_images(args.query)
    truth = read_ground_truth(_need_gt(args), len(query_files), len(ref_files))
    ref = [load_image(p) for p in ref_files]
    query = [load_image(p) for p in query_files]
    results = []
    for name, make in factories.items():
        for t in args.images_per_location:
            _progress(f"{name}, T = {t}")
            results.append(evaluate_two_traversals(make, ref, query, truth, args.location_size, t))
    meta = {
        "mode": "two traversals",
        "ref": str(args.ref),
        "query": str(args.query),
        "gt": str(args.gt),
        "location_size": args.location_size,
        "places": len(place_blocks(len(ref), args.location_size)),
    }
    return results, meta


def _walk_truth(gt: str, frames: int) -> dict[int, set[int]]:
    """The walk's ground truth from ``gt``: every match must be an earlier frame of the walk."""
    from slam.evaluation.loops import read_ground_truth

    truth = read_ground_truth(gt, frames, frames)
    later = sorted((q, r) for q, refs in truth.items() for r in refs if r >= q)
    if later:
        q, r = later[0]
        raise LoopDataError(f"{gt}: frame {q} is matched to frame {r}, which is not earlier in the walk")
    return truth


def _walk(args, factories):
    from slam.evaluation.loops import list_images, load_image

    files = [f for d in args.walk for f in list_images(d)]
    truth = _walk_truth(_need_gt(args), len(files))
    images = [load_image(p) for p in files]
    return _run_walk(factories, images, truth, args.exclude), {
        "mode": "one walk", "folders": [str(d) for d in args.walk], "gt": str(args.gt), "frames": len(images),
        "exclude": args.exclude}  # fmt: skip


def _posed_sequence(args, factories):
    from slam.evaluation.loops import truth_from_poses
    from slam.io import SequenceError, open_sequence

    try:
        seq = open_sequence(args.sequence, need_odometry=False)
    except SequenceError as exc:
        raise LoopDataError(str(exc)) from exc
    expected = list(range(0, seq.num_frames, args.stride))  # the frames used, if every one reads
    truth = _walk_truth(args.gt, len(expected)) if args.gt else None  # checked before any is decoded
    images, poses, used = [], [], []
    for frame in seq:
        if frame.index % args.stride:
            continue
        if frame.gt_pose is None and not args.gt:
            raise LoopDataError(
                f"{args.sequence}: frame {frame.index} has no ground-truth pose; give --gt CSV (indices of "
                f"the frames used, every {args.stride}-th, from 0)"
            )
        images.append(frame.image)
        poses.append(frame.gt_pose)
        used.append(frame.index)
    if truth is not None:  # the user's truth over the poses': its indices count the frames used
        if used != expected:
            missing = sorted(set(expected) - set(used))[:5]
            raise LoopDataError(
                f"{args.sequence}: frame(s) {missing} could not be read, so the indices of {args.gt} "
                "would point at later frames; repair or remove them and number the CSV again"
            )
        mode = "one walk, truth from --gt"
    else:
        truth, mode = truth_from_poses(poses), "one walk, truth from poses (0.5 m, 30 deg)"
    meta = {"mode": mode, "sequence": args.sequence, "stride": args.stride, "frames": len(images),
            "exclude": args.exclude}  # fmt: skip
    if args.gt:
        meta["gt"] = str(args.gt)
    return _run_walk(factories, images, truth, args.exclude), meta


def _run_walk(factories, images: list[np.ndarray], truth, exclude: int) -> list[MethodResult]:
    """Every method's own answers, and (for a method that can score a query against each earlier
    frame) its answers after the one-walk decision (:mod:`landmarks.recognition.walk`)."""
    from slam.evaluation.loops import evaluate_walk

    results = []
    for name, make in factories.items():
        _progress(name)
        results.extend(evaluate_walk(make, images, truth, exclude))
    return results


def _progress(text: str) -> None:
    sys.stderr.write(f"slam loops: {text}\n")
    sys.stderr.flush()


__getattr__ = renamed_attributes(__name__, {"add_loops_parser": "add_parser"})
