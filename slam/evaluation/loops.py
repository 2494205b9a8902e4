"""Loop-closing evaluation: place recognition scored as a paper's Table 1 and by precision-recall.

The paper is seed 001 (Fraundorfer, Bischof and Ober's natural salient patches).  Two layouts of
data, both read by ``slam loops`` (:mod:`slam.cli.loops`):

**Two traversals** (``slam loops --ref DIR --query DIR --gt CSV``): ``ref/`` and ``query/`` hold
the images of two walks through the same building, read in file-name order; ``ground_truth.csv``
has the columns ``query,matching_refs``: a query frame's 0-based index and the space-separated
indices of the reference frames showing the same place (empty: a place the reference walk never
saw).  The protocol of seed 001 (Sec. 4, Table 1): places are blocks of ``B`` consecutive
reference frames; a method is trained on ``T`` consecutive frames of each place (taken from the
block's middle, so that landmarks can be found in consecutive views); every query frame is then
localized.  A query is *correct* when the predicted place's block holds one of its ground-truth
frames, *false* otherwise, *not recognized* when the method abstains.  As in the paper, the
not-recognized rate is over all queries, the correct and false rates over the recognized ones.

**One walk** (``slam loops --sequence DIR --gt CSV``): the images of DIR are one walk; every frame
is a query against the frames before it, except the last ``exclude`` ones, and is then added to
the map as its own place.  The CSV has the same columns, with frame indices of that walk.

Precision-recall: the methods' answers sorted by their score; precision is correct over answered,
recall correct over the queries that have a true match; reported are the recall at 100 %
precision (the largest recall of a threshold that admits no false answer) and the area under the
curve (average precision, the sum of precision at each correct answer over the positives).
"""

from __future__ import annotations

import csv
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from geometry.compat import renamed_attributes
from landmarks.recognition.place import PlaceAnswer
from landmarks.recognition.registry import METHODS, Factory, Recognizer
from landmarks.recognition.walk import WalkDecision, WalkDecisionConfig, decision_for, supports_walk_decision
from slam.errors import LoopDataError, SequenceError
from slam.io.common import CUT_SHORT, IMAGE_SUFFIXES, decode_image

_INDEX = re.compile(r"[0-9]+", re.ASCII)  # int() would also take "+1", "0_1" and other scripts' digits
MIN_WIDTH = 320  # smaller images are upsampled: the detectors' scales assume at least this
WALK_SUFFIX = "+walk"  # a method's answers after the one-walk decision are named "<method> +walk"


# -- data --------------------------------------------------------------------------------------
def list_images(folder: str | Path) -> list[Path]:
    """The images of a folder in natural file-name order ("img2" before "img10"): the order of
    ``slam run``'s folder reader, whose listing this is."""
    from slam.io import folder as folder_reader

    folder = Path(folder)
    if not folder.exists():
        raise LoopDataError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise LoopDataError(f"{folder}: not a folder of images")
    files = folder_reader.list_images(folder)
    if not files:
        raise LoopDataError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def read_ground_truth(path: str | Path, num_queries: int, num_refs: int) -> dict[int, set[int]]:
    """``query -> matching reference indices`` from a ``query,matching_refs`` CSV, validated.

    Every query index must be in ``[0, num_queries)`` and every reference index in
    ``[0, num_refs)``; queries the file does not list have no true match.
    """
    path = Path(path)
    if not path.is_file():
        raise LoopDataError(f"{path}: no such ground-truth file")
    try:
        # utf-8-sig: spreadsheets write a byte-order mark before the header
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            if not {"query", "matching_refs"} <= set(header):
                found = header or "none"
                raise LoopDataError(f"{path}: expected the columns 'query,matching_refs', found {found}")
            repeated = sorted({h for h in header if header.count(h) > 1})
            if repeated:
                raise LoopDataError(f"{path}: column(s) {repeated} given twice")
            col_q, col_refs = header.index("query"), header.index("matching_refs")
            truth: dict[int, set[int]] = {}
            for fields in reader:
                line = reader.line_num
                if not fields or not any(v.strip() for v in fields):
                    continue  # a blank line
                if len(fields) > len(header):
                    raise LoopDataError(
                        f"{path}, line {line}: {len(fields)} fields, the header has {len(header)} (reference "
                        "indices are separated by spaces, not commas)"
                    )
                fields += [""] * (len(header) - len(fields))  # missing trailing fields are empty
                tokens = [fields[col_q].strip(), *fields[col_refs].split()]
                if not all(_INDEX.fullmatch(t) for t in tokens):
                    raise LoopDataError(f"{path}, line {line}: indices must be non-negative integers")
                q, refs = int(tokens[0]), {int(v) for v in tokens[1:]}
                if not 0 <= q < num_queries:
                    raise LoopDataError(
                        f"{path}, line {line}: query {q} is not a frame index (0..{num_queries - 1})"
                    )
                bad = sorted(r for r in refs if not 0 <= r < num_refs)
                if bad:
                    raise LoopDataError(
                        f"{path}, line {line}: reference frame(s) {bad} unknown (0..{num_refs - 1})"
                    )
                if q in truth:
                    raise LoopDataError(f"{path}, line {line}: query {q} listed twice")
                truth[q] = refs
    except UnicodeDecodeError:
        raise LoopDataError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise LoopDataError(f"{path}: not a readable CSV file ({exc})") from None
    for q in range(num_queries):
        truth.setdefault(q, set())
    return truth


def load_image(path: Path) -> np.ndarray:
    """A colour image, upsampled by an integer factor when narrower than ``MIN_WIDTH``."""
    try:
        image, cut_short = decode_image(path, cv2.IMREAD_COLOR)
    except SequenceError as exc:  # an absurd declared size
        raise LoopDataError(str(exc)) from None
    if cut_short:
        raise LoopDataError(f"{path}: {CUT_SHORT}")
    if image is None:
        raise LoopDataError(f"{path}: cannot read the image")
    factor = int(np.ceil(MIN_WIDTH / image.shape[1]))
    if factor > 1:
        image = cv2.resize(image, None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC)
    return image


# -- scoring -----------------------------------------------------------------------------------
@dataclass
class MethodResult:
    """One method's answers on one protocol, and their figures."""

    method: str
    answers: list[PlaceAnswer]
    correct_flags: list[bool]  # per query: answered and right
    positives: int  # queries with a true match
    seconds: float  # per query, median
    setup_seconds: float
    extra: dict = field(default_factory=dict)
    has_truth: list[bool] | None = None  # per query: it has a true match (the bootstrap's positives)

    def precision_recall(self) -> dict:
        """:func:`precision_recall` of the answers' scores (unanswered queries never count)."""
        scores = [a.score if a.place is not None else None for a in self.answers]
        return precision_recall(scores, self.correct_flags, self.positives)

    def figures(self) -> dict:
        n = len(self.answers)
        rec = [a.recognized for a in self.answers]
        n_rec = sum(rec)
        n_correct = sum(c and r for c, r in zip(self.correct_flags, rec, strict=True))
        pr = self.precision_recall()
        return {
            "correct": n_correct / n_rec if n_rec else 0.0,
            "false": (n_rec - n_correct) / n_rec if n_rec else 0.0,
            "not_recognized": (n - n_rec) / n if n else 0.0,
            "recall_at_100_precision": pr["recall_at_100_precision"],
            "threshold_at_100_precision": pr["threshold_at_100_precision"],
            "auc_pr": pr["auc_pr"],
            "pr_curve": {"threshold": pr["thresholds"], "precision": pr["precision"], "recall": pr["recall"]},
            "seconds": self.seconds,
            "queries": n,
            "recognized": n_rec,
            "correct_count": n_correct,
            "positives": self.positives,
            "setup_seconds": self.setup_seconds,
            **self.extra,
        }


def precision_recall(scores: Sequence[float | None], correct: Sequence[bool], positives: int) -> dict:
    """Precision-recall over a threshold on ``scores`` (None: no answer at any threshold).

    Ties are broken against the method (false answers first), so that a score that cannot tell
    right from wrong earns no recall at 100 % precision.

    Returns
    -------
    dict
        ``thresholds``, ``precision``, ``recall``: one point per distinct score, highest first
        (the answers scoring at least the threshold); ``recall_at_100_precision`` and
        ``threshold_at_100_precision``, the lowest threshold that still gives it (None when the
        best-scored answer is already false: no threshold gives 100 % precision with any
        recall); ``auc_pr``, the average precision.
    """
    order = sorted((i for i, s in enumerate(scores) if s is not None), key=lambda i: (-scores[i], correct[i]))
    tp = fp = 0
    thresholds, precision, recall = [], [], []
    r100, t100 = 0.0, None
    ap = 0.0
    for k, i in enumerate(order):
        if correct[i]:
            tp += 1
            if positives:
                ap += tp / (tp + fp) / positives
        else:
            fp += 1
        last_of_tie = k + 1 == len(order) or scores[order[k + 1]] != scores[i]
        if last_of_tie:
            thresholds.append(float(scores[i]))
            precision.append(tp / (tp + fp))
            recall.append(tp / positives if positives else 0.0)
            if fp == 0:
                r100, t100 = recall[-1], thresholds[-1]
    return {"thresholds": thresholds, "precision": precision, "recall": recall,
            "recall_at_100_precision": r100, "threshold_at_100_precision": t100, "auc_pr": ap}  # fmt: skip


# -- uncertainty -------------------------------------------------------------------------------
BOOTSTRAP_LEVEL = 0.95


def _resampled_figures(result: MethodResult, draws: np.ndarray) -> np.ndarray:
    """(draws, 2): recall at 100 % precision and AP of ``result`` on each resample of its queries."""
    if result.has_truth is None:
        raise ValueError(f"{result.method}: no per-query truth flags to resample")
    scores = [a.score if a.place is not None else None for a in result.answers]
    out = np.empty((len(draws), 2))
    for d, idx in enumerate(draws):
        pr = precision_recall([scores[i] for i in idx], [result.correct_flags[i] for i in idx],
                              sum(result.has_truth[i] for i in idx))  # fmt: skip
        out[d] = pr["recall_at_100_precision"], pr["auc_pr"]
    return out


def default_block(n: int) -> int:
    """Block length of the bootstrap for ``n`` queries: ``n ** (1/3)`` rounded (Hall, Horowitz &
    Jing, Biometrika 1995, for variances and intervals)."""
    return max(1, round(n ** (1 / 3)))


def _draws(n: int, resamples: int, seed: int, block: int | None = None) -> np.ndarray:
    """(resamples, n) query indices: circular blocks of ``block`` consecutive queries (Politis &
    Romano 1992), drawn with replacement; ``block`` 1 resamples single queries."""
    block = default_block(n) if block is None else block
    if block < 1:
        raise ValueError(f"bootstrap block length must be >= 1, got {block}")
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, n, size=(resamples, -(-n // block)))
    idx = (starts[:, :, None] + np.arange(block)[None, None, :]) % n
    return idx.reshape(resamples, -1)[:, :n]


def _interval(values: np.ndarray) -> list[float]:
    tail = 100 * (1 - BOOTSTRAP_LEVEL) / 2
    return [float(v) for v in np.percentile(values, [tail, 100 - tail])]


def bootstrap_intervals(
    result: MethodResult, resamples: int = 1000, seed: int = 0, block: int | None = None
) -> dict:
    """95 % percentile-bootstrap intervals of recall at 100 % precision and of AP.

    The queries are resampled with replacement (Efron & Tibshirani, *An Introduction to the
    Bootstrap*, 1993, ch. 13): on a few dozen queries one confident false answer moves recall at
    100 % precision by tenths, and the interval says how far.  Consecutive frames of a walk see the
    same place and fail together, so they are drawn in circular blocks of ``block`` queries (default
    :func:`default_block`, the cube root of the query count; 1: single queries, which treats them as
    independent and gives narrower intervals).  Deterministic for a given ``seed``.
    """
    figures = _resampled_figures(result, _draws(len(result.answers), resamples, seed, block))
    return {"recall_at_100_precision_ci": _interval(figures[:, 0]), "auc_pr_ci": _interval(figures[:, 1])}


def paired_bootstrap(
    a: MethodResult, b: MethodResult, resamples: int = 1000, seed: int = 0, block: int | None = None
) -> dict:
    """``a`` minus ``b`` on the same resamples of their common queries.

    For each figure (recall at 100 % precision, AP): the difference on the data, its 95 %
    interval, and the fraction of resamples in which ``a`` is strictly higher.  Resampling both
    methods' answers to the same queries together keeps what the queries share (a hard query is
    hard for both), so the interval of the difference is narrower than the two intervals suggest.
    Blocks of consecutive queries as in :func:`bootstrap_intervals`.
    """
    if len(a.answers) != len(b.answers) or a.has_truth != b.has_truth:
        raise ValueError(f"{a.method} and {b.method} did not answer the same queries")
    draws = _draws(len(a.answers), resamples, seed, block)
    diff = _resampled_figures(a, draws) - _resampled_figures(b, draws)
    fa, fb = a.precision_recall(), b.precision_recall()
    out: dict = {"method": a.method, "baseline": b.method}
    for j, key in enumerate(("recall_at_100_precision", "auc_pr")):
        out[f"{key}_difference"] = fa[key] - fb[key]
        out[f"{key}_difference_ci"] = _interval(diff[:, j])
        out[f"{key}_higher_fraction"] = float(np.mean(diff[:, j] > 0))
    return out


# -- protocols ---------------------------------------------------------------------------------
def place_blocks(num_refs: int, location_size: int) -> list[list[int]]:
    """Places as blocks of ``location_size`` consecutive reference frames (the last may be short)."""
    if location_size < 1:
        raise LoopDataError(f"location size must be >= 1, got {location_size}")
    return [list(range(s, min(s + location_size, num_refs))) for s in range(0, num_refs, location_size)]


def training_frames(block: list[int], images_per_location: int) -> list[int]:
    """``T`` consecutive frames from the middle of a place's block."""
    t = min(images_per_location, len(block))
    start = (len(block) - t) // 2
    return block[start : start + t]


def _fit(method: Recognizer, images: list[np.ndarray]) -> None:
    """``method.fit``; a method that cannot learn from these images is bad input, not a crash."""
    try:
        method.fit(images)
    except ValueError as exc:
        n = len(images)
        raise LoopDataError(f"{method.name}: cannot learn from the {n} training images: {exc}") from exc


def learn_places(
    factory: Factory, ref: Sequence[np.ndarray], location_size: int, images_per_location: int
) -> Recognizer:
    """A new recognizer that learned the reference traversal's places as Table 1 has them: blocks
    of ``location_size`` frames, ``images_per_location`` from the middle of each, added in order
    (``end_segment`` between frames that do not follow each other)."""
    method = factory()
    blocks = place_blocks(len(ref), location_size)
    train = [(p, f) for p, block in enumerate(blocks) for f in training_frames(block, images_per_location)]
    _fit(method, [ref[f] for _, f in train])
    last = None
    for p, f in train:
        if last is not None and f != last + 1 and hasattr(method, "end_segment"):
            method.end_segment()
        method.add(ref[f], p)
        last = f
    return method


def evaluate_two_traversals(
    factory: Factory,
    ref: Sequence[np.ndarray],
    query: Sequence[np.ndarray],
    truth: dict[int, set[int]],
    location_size: int,
    images_per_location: int,
) -> MethodResult:
    """Seed 001's Table-1 protocol for one method and one ``T``."""
    if images_per_location < 1:
        raise LoopDataError(f"images per location must be >= 1, got {images_per_location}")
    blocks = place_blocks(len(ref), location_size)
    t0 = time.perf_counter()
    method = learn_places(factory, ref, location_size, images_per_location)
    setup = time.perf_counter() - t0
    answers, flags, times = [], [], []
    for q, image in enumerate(query):
        t = time.perf_counter()
        a = method.query(image)
        times.append(time.perf_counter() - t)
        answers.append(a)
        flags.append(a.place is not None and bool(set(blocks[a.place]) & truth[q]))
    has_truth = [bool(truth[q]) for q in range(len(query))]
    return MethodResult(method.name, answers, flags, sum(has_truth), float(np.median(times)), setup,
                        {"images_per_location": images_per_location, "location_size": location_size,
                         "places": len(blocks)}, has_truth)  # fmt: skip


def evaluate_sequence(
    factory: Factory, images: Sequence[np.ndarray], truth: dict[int, set[int]], exclude: int
) -> MethodResult:
    """One walk: each frame queried against the frames before it (less the last ``exclude``);
    the method's own answers (:func:`evaluate_walk` also gives them after the walk's checks)."""
    return evaluate_walk(factory, images, truth, exclude, checks=False)[0]


def evaluate_walk(
    factory: Factory,
    images: Sequence[np.ndarray],
    truth: dict[int, set[int]],
    exclude: int,
    checks: bool = True,
    decision: WalkDecisionConfig | None = None,
) -> list[MethodResult]:
    """One walk, answered twice: by the method alone, and after the one-walk decision.

    Each frame is described once, queried against the frames before it (less the last
    ``exclude``), scored against every earlier frame for :class:`~landmarks.recognition.walk.
    WalkDecision` (``checks`` and a method with ``scores``), then added to the map as its own
    place.  ``decision`` defaults to the method's calibrated one
    (:func:`landmarks.recognition.walk.decision_for`), with ``exclude`` set to this walk's.

    Returns
    -------
    list of MethodResult
        The method's own answers, then (when checked) the answers after the walk's checks, named
        ``<method> +walk`` with ``extra["walk_checks"] = True``.
    """
    t0 = time.perf_counter()
    method = factory()
    _fit(method, list(images))
    setup = time.perf_counter() - t0
    checked = checks and supports_walk_decision(method)
    walk = WalkDecision(replace(decision or decision_for(method.name), exclude=exclude)) if checked else None
    # A frame whose true matches all lie in the excluded recent past cannot be answered right.
    reachable = {i: {r for r in truth[i] if r < i - exclude} for i in truth}
    own: list[PlaceAnswer] = []
    after: list[PlaceAnswer] = []
    times, walk_times = [], []
    for i, image in enumerate(images):
        t = time.perf_counter()
        described = method.describe(image) if checked else None
        extra = {"described": described} if checked else {}
        a = (method.query(image, allowed=lambda p, i=i: p < i - exclude, **extra) if i > exclude
             else PlaceAnswer(None, 0.0))  # fmt: skip
        times.append(time.perf_counter() - t)
        own.append(a)
        if walk is not None:
            t = time.perf_counter()
            after.append(walk.decide(method.scores(described, list(range(i)))))
            walk_times.append(times[-1] + time.perf_counter() - t)
        method.add(image, i, **extra)
    has_truth = [bool(reachable[i]) for i in range(len(images))]

    def result(name: str, answers: list[PlaceAnswer], seconds: list[float], **extra) -> MethodResult:
        flags = [a.place is not None and a.place in reachable[i] for i, a in enumerate(answers)]
        return MethodResult(name, answers, flags, sum(has_truth), float(np.median(seconds)), setup,
                            {"exclude": exclude, **extra}, has_truth)  # fmt: skip

    out = [result(method.name, own, times)]
    if walk is not None:
        cfg = walk.config
        out.append(result(f"{method.name} {WALK_SUFFIX}", after, walk_times, walk_checks=True,
                          base_method=method.name, island=cfg.island, sequence=cfg.sequence,
                          min_score=cfg.min_score))  # fmt: skip
    return out


def plot_precision_recall(results: Sequence[MethodResult], path: str | Path, title: str) -> None:
    """Precision-recall curves, one panel per number of training images (one panel for a walk)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({r.extra.get("images_per_location") for r in results}, key=lambda t: (t is None, t))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2), squeeze=False)
    for ax, t in zip(axes[0], panels, strict=True):
        for r in (r for r in results if r.extra.get("images_per_location") == t):
            pr = r.precision_recall()
            label = f"{r.method} (R@100%P {pr['recall_at_100_precision']:.2f}, AP {pr['auc_pr']:.2f})"
            ax.plot([0.0, *pr["recall"]], [1.0, *pr["precision"]], drawstyle="steps-post", label=label)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_title(title if t is None else f"{title}, T = {t}")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def method_factory(name: str) -> Factory:
    """The factory of a registered recognizer (:data:`landmarks.recognition.registry.METHODS`)."""
    try:
        return METHODS[name]
    except KeyError:
        raise LoopDataError(f"unknown method {name!r}; choose from {', '.join(METHODS)}") from None


# -- ground truth from poses -------------------------------------------------------------------
def truth_from_poses(
    poses: Sequence[np.ndarray], max_distance_m: float = 0.5, max_angle_deg: float = 30.0
) -> dict[int, set[int]]:
    """``frame -> earlier frames`` seen from within ``max_distance_m`` and ``max_angle_deg``."""
    from geometry.se3 import pose_distance

    P = np.stack([np.asarray(p, float) for p in poses])
    truth: dict[int, set[int]] = {}
    for i in range(len(P)):
        near = np.flatnonzero(np.linalg.norm(P[:i, :3, 3] - P[i, :3, 3], axis=1) <= max_distance_m)
        truth[i] = {int(j) for j in near if pose_distance(P[j], P[i])[1] <= max_angle_deg}
    return truth


def write_ground_truth(path: str | Path, truth: dict[int, set[int]]) -> None:
    """The ``query,matching_refs`` CSV of ``truth`` (every frame a row)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["query", "matching_refs"])
        for q in sorted(truth):
            w.writerow([q, " ".join(str(r) for r in sorted(truth[q]))])


__getattr__ = renamed_attributes(__name__, {"Recogniser": "Recognizer"})
