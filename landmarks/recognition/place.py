"""The answer of a place recognizer, shared by every method the evaluation compares.

A recognizer stores map images labelled with their place and answers a query image with the
place it believes the query shows.  The evaluation harness sweeps a threshold on
:attr:`PlaceAnswer.score` to trace precision-recall, so ``score`` must be monotone in the
method's confidence; what it measures is documented by each recognizer (for
:class:`landmarks.recognition.bow.OrbBowRecognizer` the geometric inlier count).
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field


@dataclass
class PlaceAnswer:
    """A recognizer's answer to one query image.

    Attributes
    ----------
    place : Hashable or None
        The predicted place; ``None`` when the query is not recognized (no candidate survived
        the method's checks).
    score : float
        Confidence, higher is more confident; ``0.0`` when ``place`` is ``None``.
    ranking : list of (place, score)
        Candidate places with their scores on the same scale as ``score``, best first.
    evidence : dict
        Method-specific details, e.g. ``{"inliers": 23, "bow_score": 0.12, "frame": 17}``; a
        method that names a place below its own decision threshold (so that precision-recall can
        go on past it) says so with ``evidence["recognized"] = False``.
    """

    place: Hashable | None
    score: float
    ranking: list[tuple[Hashable, float]] = field(default_factory=list)
    evidence: dict = field(default_factory=dict)

    @property
    def recognized(self) -> bool:
        """The method's own decision: a place, not flagged below its decision threshold."""
        return self.place is not None and bool(self.evidence.get("recognized", True))
