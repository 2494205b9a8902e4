"""Frames read ahead in a thread (slam.io.prefetch): the same items, in order, errors in place."""

from __future__ import annotations

import threading
import time

import pytest

from slam.io import SequenceError
from slam.io.prefetch import prefetched


def test_items_arrive_in_order_and_all_of_them():
    assert list(prefetched(range(1000), ahead=3)) == list(range(1000))
    assert list(prefetched([])) == []


def test_an_error_of_the_reader_comes_after_the_items_before_it():
    def frames():
        yield 0
        yield 1
        raise SequenceError("rgb/0002.png: not an image")

    got = []
    with pytest.raises(SequenceError, match=r"0002\.png"):
        for item in prefetched(frames()):
            got.append(item)
    assert got == [0, 1]


def test_leaving_the_loop_stops_the_reader():
    produced = []

    def frames():
        for i in range(10_000):
            produced.append(i)
            yield i

    gen = prefetched(frames(), ahead=2)
    assert [next(gen) for _ in range(3)] == [0, 1, 2]
    gen.close()
    time.sleep(0.3)
    n = len(produced)
    time.sleep(0.3)
    assert len(produced) == n < 10  # stopped, a few items ahead at most
    assert not any(t.name == "frame-prefetch" and t.is_alive() for t in threading.enumerate())
