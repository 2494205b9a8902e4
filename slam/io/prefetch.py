"""Frames read ahead in a background thread, so that decoding and odometry overlap the mapping.

A sequence's frames cost, before the front end sees them, their decoding (PNG/JPEG, 5-10 ms for a
640x480 RGB-D pair) and, for odometry from the cameras, the tracking (10-20 ms a frame): work
done in OpenCV, which releases the GIL.  :func:`prefetched` runs the sequence's iterator in a
thread and hands its frames over through a bounded queue, in order; on two cores the reading and
odometry then cost the front end almost nothing.  The frames are the same as without it (the
iterator does not depend on the consumer), and an exception of the iterator (a corrupt image, a
missing file: :class:`slam.io.SequenceError`) is raised in the consumer, at the frame where it
happened, after every frame read before it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

#: frames read ahead at most: enough to cover a slow keyframe, few enough to bound the memory
AHEAD = 8

_DONE = object()


def prefetched(frames: Iterable[T], ahead: int = AHEAD) -> Iterator[T]:
    """The items of ``frames`` in order, produced by a background thread at most ``ahead`` ahead.

    Closing the returned generator (or leaving the loop over it) stops the thread at its next
    item.
    """
    box: queue.Queue = queue.Queue(maxsize=ahead)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                box.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in frames:
                if not put((item, None)):
                    return
        except BaseException as exc:  # handed to the consumer, raised there
            put((_DONE, exc))
            return
        put((_DONE, None))

    thread = threading.Thread(target=work, name="frame-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item, exc = box.get()
            if item is _DONE:
                if exc is not None:
                    raise exc
                return
            yield item
    finally:
        stop.set()
        thread.join(timeout=5.0)
