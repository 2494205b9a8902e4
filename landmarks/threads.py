"""Independent calls on the machine's two cores: OpenCV and the compiled kernels release the GIL.

Region detection at several image scales and the verification of many tentative matches are sums
of independent calls whose time is mostly OpenCV and numba code that runs without the GIL, so
two threads do them in well under twice the time of one.  :func:`map_in_threads` returns what
the calls return, in their order: the same as calling them one after another, as long as each
call is a function of its arguments alone (the verification's RANSAC seeds its own generator,
which numba keeps per thread).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

#: worker threads (the development machine's cores)
WORKERS = 2

#: the helper threads' name prefix (benchmarks tell their time apart by it)
THREAD_PREFIX = "salient-helper"
_POOL: list[ThreadPoolExecutor] = []
# a forked child has the pool object but not its threads: it makes its own
os.register_at_fork(after_in_child=_POOL.clear)

R = TypeVar("R")


def map_in_threads(
    call: Callable[..., R], arguments: Sequence[tuple], first: Sequence[int] | None = None
) -> list[R]:
    """``[call(*a) for a in arguments]``, the calls spread over the calling thread and
    :data:`WORKERS` - 1 others.

    Each thread takes the next call not yet started, so a long call does not hold up the rest.
    ``first``: the order in which to start them (e.g. the longest first, so that the other thread
    takes the short ones meanwhile); the result is in the order of ``arguments`` whatever it is.
    Fewer than two calls run in the calling thread alone.  An exception of a call is raised here
    once the calls started are done.
    """
    if len(arguments) < 2 or WORKERS < 2 or threading.current_thread().name.startswith(THREAD_PREFIX):
        # a call made from a helper runs there alone: the helper would otherwise wait for work
        # queued behind itself
        return [call(*a) for a in arguments]
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=WORKERS - 1, thread_name_prefix=THREAD_PREFIX))
    order = iter(range(len(arguments)) if first is None else first)
    taking = threading.Lock()
    results: dict[int, R] = {}
    failures: list[BaseException] = []

    def work() -> None:
        while not failures:
            with taking:
                i = next(order, None)
            if i is None:
                return
            try:
                results[i] = call(*arguments[i])
            except BaseException as error:  # raised in the calling thread below
                failures.append(error)

    helpers = [_POOL[0].submit(work) for _ in range(WORKERS - 1)]
    work()
    for helper in helpers:
        helper.result()
    if failures:
        raise failures[0]
    return [results[i] for i in range(len(arguments))]
