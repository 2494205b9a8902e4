"""Loop detection along one walk: a revisit told from the part of the building just walked.

A place recognizer answers "which stored place does this image show?".  Along one walk the
question is another -- "have I been here before?" -- and most of the time the true answer is no:
in a corridor of look-alike doors every new frame resembles the frames just walked, and the
frames a little further back (the same corridor seen from farther away) score as well as a true
revisit does.  This module decides from how a query scores against *every* earlier frame of the
walk (its *profile*, in the recognizer's own score: :meth:`KeyframeRecognizer.scores`, verified
support; :meth:`OrbBowRecognizer.scores`, the bag-of-words score), in four steps:

1. **Normalized** by what the query scores against its own recent past (DBoW2's
   ``s(v_t, v_j) / s(v_t, v_{t-1})``, Galvez-Lopez and Tardos, IEEE T-RO 2012, Sec. V-A), so that
   images rich and poor in structure are scored alike.  The denominator is floored at the
   median of that score over the walk so far: after a sudden change of view (a fast turn, a cut
   in the recording) the previous frame resembles nothing, and DBoW2 skips such queries; here
   they are scored against the walk's typical likeness instead.
2. **Islands**: the normalized profile averaged over ``2 island + 1`` consecutive frames (DBoW2's
   islands, seed 001's places of several images): a revisit resembles a stretch of the walk, a
   chance match one frame.
3. **A model of "no revisit"**: a frame counts by how much more the query resembles the island
   around it than the *median frame walked since* -- the contrast.  Walking on through a new
   part of a look-alike building, the frames since any earlier one include those just walked,
   which resemble the query at least as much, so every contrast is about 0; a revisit is a
   place the walk left, and the frames since do not look like it.
4. **Temporal consistency**: the contrast summed over the last ``sequence`` queries along one
   constant offset (each query one frame after the last, its match one frame after the last
   match: SeqSLAM's sequence matching, Milford and Wyeth, ICRA 2012, at the speed of the first
   visit) -- DBoW2's "k consecutive queries agree" as one score, so that the threshold sweep of
   precision-recall still orders the answers.

The answer is the frame of the best sequence, its score the mean contrast along it, recognized
when that reaches ``min_score``.  Queries are frames in walk order, places their indices; the
last ``exclude`` frames before a query are never an answer (the recognizers' own exclusion).

Every setting was chosen on ``corridor-dev`` walked as one (docs/results/loop-walk.md says on
which data each one was chosen, and how it does on walks no setting was chosen on).
"""

from __future__ import annotations

from bisect import insort
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np

from landmarks.recognition.place import PlaceAnswer


@dataclass(frozen=True)
class WalkDecisionConfig:
    """Settings of :class:`WalkDecision`.

    Attributes
    ----------
    island : int
        Frames each side of a frame averaged with it (an island of ``2 island + 1`` frames; 2:
        the +-2 frames of a place in corridor-dev's ground truth, seed 001's places of several
        images).
    sequence : int
        Consecutive queries whose contrasts along one offset are averaged (8; SeqSLAM uses 10,
        DBoW2 asks 3 queries to agree).  A revisit is answered from its ``sequence``-th frame on
        with full weight; its first frames score less.
    exclude : int
        The last frames before a query that are never its answer (``slam loops --exclude``).
    min_score : float
        Mean contrast along the sequence needed to answer "recognized" (the threshold of the
        recognizer's own decision; precision-recall sweeps past it).  Calibrated so that the
        first traversal of corridor-dev, where every answer is false, is not recognized.
    """

    island: int = 2
    sequence: int = 8
    exclude: int = 10
    min_score: float = 0.1

    def __post_init__(self) -> None:
        for name in ("island", "exclude"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.sequence < 1:
            raise ValueError(f"sequence must be >= 1, got {self.sequence}")


def normalized_profile(profile: np.ndarray, reference: float) -> np.ndarray:
    """``profile / reference`` (all 0 when ``reference`` is not positive: nothing to compare with)."""
    profile = np.asarray(profile, dtype=float)
    return profile / reference if reference > 0 else np.zeros_like(profile)


def island_profile(eta: np.ndarray, island: int) -> np.ndarray:
    """The mean of ``eta`` over each frame's island of ``2 island + 1`` frames (fewer at the ends)."""
    eta = np.asarray(eta, dtype=float)
    if island == 0 or not len(eta):
        return eta.copy()
    kernel = np.ones(2 * island + 1)
    return np.convolve(eta, kernel, mode="same") / np.convolve(np.ones(len(eta)), kernel, mode="same")


def contrast(islands: np.ndarray, island: int, candidates: int) -> np.ndarray:
    """Per candidate frame ``j < candidates``: ``islands[j]`` above the median of the islands of
    the frames walked since (``j + island + 1`` up to the query), floored at 0.

    ``islands`` holds one value per earlier frame, the last one being the frame just before the
    query, so the frames since ``j`` always include the recent past the query still sees.  The
    medians of every suffix come from one sorted list grown from the end (the same values as
    ``np.median`` of each suffix, without its quadratic cost on long walks).
    """
    n = len(islands)
    out = np.zeros(max(0, min(candidates, n)))
    if not len(out):
        return out
    median_from = np.zeros(n)  # median_from[j]: the median of islands[j:]
    ordered: list[float] = []
    for j in range(n - 1, -1, -1):
        insort(ordered, float(islands[j]))
        m = len(ordered)
        median_from[j] = ordered[m // 2] if m % 2 else 0.5 * (ordered[m // 2 - 1] + ordered[m // 2])
    for j in range(len(out)):
        since = j + island + 1
        out[j] = max(0.0, islands[j] - median_from[since]) if since < n else 0.0
    return out


class WalkDecision:
    """The one-walk decision, query by query (module docstring).

    Feed every frame of the walk in order: :meth:`decide` with the query's profile (its scores
    against every earlier frame, in the order they were walked), before the frame itself joins
    the map.

    Parameters
    ----------
    config : WalkDecisionConfig, optional
    """

    def __init__(self, config: WalkDecisionConfig | None = None) -> None:
        self.config = config or WalkDecisionConfig()
        self._contrasts: list[np.ndarray] = []  # per query: contrast per candidate frame
        self._previous: list[float] = []  # per query: its score against the frame before it

    def __len__(self) -> int:
        return len(self._contrasts)

    def decide(self, profile: Sequence[float], allowed: np.ndarray | None = None) -> PlaceAnswer:
        """The answer for the next frame ``t = len(self)``, given its ``t`` scores against frames
        ``0 .. t-1``; the place is a frame index.  ``allowed`` (bool per earlier frame): the frames
        that may be the answer besides the ``exclude`` rule (a SLAM run's own rule of "far enough
        back"); the profile still covers every frame, the recent ones included."""
        cfg = self.config
        t = len(self._contrasts)
        profile = np.asarray(profile, dtype=float)
        if profile.shape != (t,):
            raise ValueError(f"frame {t} needs its scores against the {t} frames before it, got shape "
                             f"{profile.shape}")  # fmt: skip
        if not np.all(np.isfinite(profile)) or np.any(profile < 0):
            raise ValueError(f"frame {t}: scores must be finite and >= 0")
        if t:
            self._previous.append(float(profile[-1]))
        reference = max(self._previous[-1], float(np.median(self._previous))) if t else 0.0
        islands = island_profile(normalized_profile(profile, reference), cfg.island)
        candidates = t - cfg.exclude  # frames 0 .. t - exclude - 1 may be answered
        self._contrasts.append(contrast(islands, cfg.island, candidates))
        evidence: dict = {"reference": reference}
        if candidates <= 0:
            return PlaceAnswer(None, 0.0, [], evidence)
        total = np.zeros(candidates)
        frames = np.arange(candidates)
        for lag in range(min(cfg.sequence, t + 1)):
            earlier = self._contrasts[t - lag]
            j = frames - lag
            ok = (j >= 0) & (j < len(earlier))
            total[ok] += earlier[j[ok]]
        score = total / cfg.sequence
        if allowed is not None:
            allowed = np.asarray(allowed, dtype=bool)
            if allowed.shape != (t,):
                raise ValueError(f"frame {t}: allowed needs one flag per earlier frame, got shape "
                                 f"{allowed.shape}")  # fmt: skip
            score[~allowed[:candidates]] = 0.0
        best = int(np.argmax(score))
        if score[best] <= 0:
            return PlaceAnswer(None, 0.0, [], evidence)
        order = np.argsort(-score, kind="stable")[:5]
        ranking: list[tuple[Hashable, float]] = [(int(j), float(score[j])) for j in order if score[j] > 0]
        evidence.update(recognized=bool(score[best] >= cfg.min_score),
                        contrast=float(self._contrasts[t][best]))  # fmt: skip
        return PlaceAnswer(best, float(score[best]), ranking, evidence)


def supports_walk_decision(recognizer: object) -> bool:
    """Whether ``recognizer`` can score a query against named places (``describe`` and ``scores``)."""
    return callable(getattr(recognizer, "scores", None)) and callable(getattr(recognizer, "describe", None))


# ``min_score`` per recognizer: the smallest one-significant-digit value above every score the
# decision gave on the first traversal of corridor-dev, where every answer is false (the model
# of "no revisit"; docs/results/loop-walk.md).  The scales differ because the profiles do: a
# verified support is near 0 between unrelated frames, a bag-of-words score is not.
CALIBRATED_MIN_SCORE: dict[str, float] = {
    "kadir-brady+mst-laf/sift-affine": 0.04,
    "kadir-brady+mst-laf/sift-affine+distinct": 0.04,
    "orb-bow": 0.01,
}


def decision_for(method: str) -> WalkDecisionConfig:
    """The walk decision for a recognizer by name, with its calibrated ``min_score`` (the
    default's for a recognizer not calibrated)."""
    default = WalkDecisionConfig()
    return WalkDecisionConfig(min_score=CALIBRATED_MIN_SCORE.get(method, default.min_score))
