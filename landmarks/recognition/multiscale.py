"""Regions of several detectors and image scales, detected on two threads.

The keyframe recognizer describes an image by Kadir-Brady regions and by MST-LAF regions of the
image enlarged 1, 2 and 3 times (a small image holds too few clusters at one scale); that
detection is most of a query's time, and it is OpenCV and numpy work that releases the GIL for
long stretches, so two threads do it in about two thirds of the time (``docs/benchmarks.md``,
section 9).  The result is the same, in the same order, as detecting one after another.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from landmarks.kadir_brady import KadirBradyParams
from landmarks.threads import map_in_threads
from landmarks.types import Patch, Region


def detect_one(
    grey: np.ndarray, detector: str, factor: int, kadir_brady: KadirBradyParams | None = None
) -> tuple[list[Region], list[Patch]]:
    """Regions of ``detector`` in ``grey`` enlarged ``factor`` times (bicubic), and their patches,
    in the enlarged image's coordinates."""
    from landmarks import detect_regions, extract_patches

    img = grey if factor == 1 else cv2.resize(grey, None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC)
    found = detect_regions(img, detector, kadir_brady if detector == "kadir-brady" else None)
    return found, extract_patches(img, found)


def detect_at_scales(
    grey: np.ndarray, detectors: Sequence[tuple[str, int]], kadir_brady: KadirBradyParams | None = None
) -> list[tuple[list[Region], list[Patch]]]:
    """:func:`detect_one` of every ``(detector, factor)``, in the order given."""
    # the largest image first: the other thread takes the smaller ones meanwhile
    order = sorted(range(len(detectors)), key=lambda i: -detectors[i][1])
    return map_in_threads(detect_one, [(grey, d, f, kadir_brady) for d, f in detectors], first=order)
