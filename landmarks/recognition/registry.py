"""The place recognizers that ``slam loops`` compares, by name.

Which recognizer does what, in one place:

- ``slam run`` (loop closing inside a SLAM run) uses none of these: its location database is the
  front end's (:class:`slam.frontend.Frontend`), whose landmarks were seen in three consecutive
  keyframes and triangulated, and :mod:`slam.loops.detection` verifies a candidate place patch by
  patch and solves its pose by PnP.  A SLAM run needs a relative pose, not only a place label,
  so it cannot use a recognizer that only names places.  It does use their one-walk decision
  (:mod:`landmarks.recognition.walk`) to choose the place it verifies.
- ``slam loops`` (place recognition scored as Table 1 of seed 001, Fraundorfer, Bischof and
  Ober's natural salient patches) runs every method below, or
  those named by ``--method``, on the same images, and compares each with the ``"orb-bow"``
  baseline by a paired bootstrap.  Its default set is all of them; the recommended one for
  two traversals is ``"kadir-brady+mst-laf/sift-affine"`` (the studies in ``docs/results/``
  say why and on which data).

Every factory builds a fresh recognizer, so that one evaluation's state never leaks into the next.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from typing import Protocol

import numpy as np

from landmarks.recognition.place import PlaceAnswer


class Recognizer(Protocol):
    """What the protocols call (``PatchRecognizer``, ``OrbBowRecognizer``); a recognizer may also
    have ``end_segment()``, called before an image that does not follow the previous one."""

    name: str

    def fit(self, images: Sequence[np.ndarray]) -> None: ...

    def add(self, image: np.ndarray, place: Hashable) -> None: ...

    def query(self, image: np.ndarray, allowed: Callable[[Hashable], bool] | None = None) -> PlaceAnswer: ...


Factory = Callable[[], Recognizer]


def _patch_method(**settings) -> Factory:
    def make():
        from landmarks.recognition.patch import PatchRecognizer, PatchRecognizerConfig

        return PatchRecognizer(PatchRecognizerConfig(**settings))

    return make


def _keyframe_method(**settings) -> Factory:
    def make():
        from landmarks.recognition.keyframe import KeyframeRecognizer, KeyframeRecognizerConfig

        return KeyframeRecognizer(KeyframeRecognizerConfig(**settings))

    return make


def _orb_bow() -> Recognizer:
    from landmarks.recognition.bow import OrbBowRecognizer

    return OrbBowRecognizer()


METHODS: dict[str, Factory] = {
    # seed 001: interest-point clusters, NCC of low-resolution patches (T_A = 0.7)
    "mst-laf/patch": _patch_method(),
    # seed 000: scale saliency, Gabor texture distance d <= 20 (similarity 0.636)
    "kadir-brady/gabor": _patch_method(
        detector="kadir-brady", descriptor="gabor", min_similarity=0.636, link_similarity=0.636
    ),
    # seed 000's regions, described by gradient histograms of the normalized patch
    "kadir-brady/sift": _patch_method(
        detector="kadir-brady", descriptor="sift", min_similarity=0.0, link_similarity=0.7
    ),
    # seed 000's and seed 001's regions together, keyframes verified by affine spatial consistency
    "kadir-brady+mst-laf/sift-affine": _keyframe_method(),
    # ... counting only matches that no look-alike place elsewhere in the map fits as well
    "kadir-brady+mst-laf/sift-affine+distinct": _keyframe_method(distinct_places=True),
    # the baseline: ORB, DBoW2-style vocabulary, TF-IDF and a fundamental-matrix check
    "orb-bow": _orb_bow,
}
