"""Regions of several detectors and image scales, detected on two threads.

The keyframe recognizer describes an image by Kadir-Brady regions and by MST-LAF regions of the
image enlarged 1, 2 and 3 times (a small image holds too few clusters at one scale); that
detection is most of a query's time, and it is OpenCV and numpy work that releases the GIL for
long stretches, so two threads do it in about two thirds of the time (``docs/benchmarks.md``,
section 9).  The result is the same, in the same order, as detecting one after another.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from landmarks.kadir_brady import KadirBradyParams
from landmarks.types import Patch, Region

#: threads of the detection (the development machine's cores)
WORKERS = 2

_POOL: list[ThreadPoolExecutor] = []
# a forked child has the pool object but not its threads: it makes its own
os.register_at_fork(after_in_child=_POOL.clear)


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
    if len(detectors) < 2:
        return [detect_one(grey, d, f, kadir_brady) for d, f in detectors]
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=WORKERS, thread_name_prefix="detect"))
    # the largest image first: the other thread takes the smaller ones meanwhile
    order = sorted(range(len(detectors)), key=lambda i: -detectors[i][1])
    futures = {i: _POOL[0].submit(detect_one, grey, *detectors[i], kadir_brady) for i in order}
    return [futures[i].result() for i in range(len(detectors))]
