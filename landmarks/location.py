"""The location decision: which place a query image shows, if any.

Seed 001 (Fraundorfer, Bischof and Ober's natural salient patches), Sec. 4, decides "by the number
of corresponding regions and the achieved average cross-correlation value of the interest points
within the matched regions".  Places are ranked by the number of verified region matches, ties
broken by the mean NCC of the verified points (weighted by point count).  A place is recognized when
it has at least ``min_regions`` verified regions with a mean NCC of at least ``min_mean_ncc``, and
beats the runner-up clearly: more regions, or as many with a mean NCC higher by ``ncc_margin``.
Otherwise the answer is "not recognized".
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from landmarks.verify import MatchResult


@dataclass(frozen=True)
class LocationDecisionParams:
    """Thresholds of the decision.

    Attributes
    ----------
    min_regions : int
        Verified corresponding regions a recognized place needs.
    min_mean_ncc : float
        Mean correlation of their verified points a recognized place needs.
    ncc_margin : float
        With as many regions as the runner-up, the mean NCC must be higher by this much.
    """

    min_regions: int = 2
    min_mean_ncc: float = 0.85
    ncc_margin: float = 0.02


@dataclass
class LocationDecision:
    """The decision and its evidence.

    ``ranking`` lists ``(place, num_regions, mean_ncc)`` for every place with a verified match,
    best first; ``score`` is ``num_regions * mean_ncc`` of the chosen place.
    """

    place: Hashable | None
    recognized: bool
    num_regions: int
    mean_ncc: float
    score: float
    ranking: list[tuple[Hashable, int, float]] = field(default_factory=list)


def decide_location(
    matches: Mapping[Hashable, Sequence[MatchResult]], params: LocationDecisionParams | None = None
) -> LocationDecision:
    """Decide the place from the verification results of the regions matched at each place."""
    params = params or LocationDecisionParams()
    ranking = []
    for place, results in matches.items():
        verified = [m for m in results if m.verified]
        if not verified:
            continue
        points = np.array([m.num_points for m in verified], dtype=float)
        ncc = float(np.sum(points * [m.mean_ncc for m in verified]) / points.sum())
        ranking.append((place, len(verified), ncc))
    ranking.sort(key=lambda r: (r[1], r[2]), reverse=True)
    if not ranking:
        return LocationDecision(None, False, 0, 0.0, 0.0, [])
    place, n, ncc = ranking[0]
    clear = len(ranking) == 1 or n > ranking[1][1] or ncc >= ranking[1][2] + params.ncc_margin
    recognized = n >= params.min_regions and ncc >= params.min_mean_ncc and clear
    return LocationDecision(place, recognized, n, ncc, n * ncc, ranking)
