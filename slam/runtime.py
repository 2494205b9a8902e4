"""Process settings the pipeline runs best with: memory that numpy frees is kept for the next image.

The detectors and the front end work on whole images in numpy and OpenCV, and each image makes a
few dozen temporaries of one to three megabytes (a 960x720 float32 image is 2.7 MB).  glibc's
malloc takes memory of that size from the operating system and gives it back when it is freed
(``munmap``, or a trim of the heap's top once the free space there exceeds its threshold), so the
next image's arrays fault every page in again: 11 000 page faults in one MST-LAF detection at
960x720 on the development VM, half of its time, and 290 000 in a `slam run` of the 150-frame TUM
piece (docs/benchmarks.md, section 9).  :func:`keep_freed_memory` raises glibc's two thresholds,
so that freed memory stays in the process and is reused; the process then holds up to
``TRIM_THRESHOLD`` more than it uses at a time.  The ``slam`` command, the test suite and the
benchmarks call it; a program that uses the library can too.

:func:`one_blas_thread` is the other setting: the BLAS libraries on one thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform

from threadpoolctl import threadpool_limits

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's ``mallopt`` parameters (malloc.h)
MMAP_THRESHOLD = 32 * 2**20
"""Allocations above this still come from ``mmap`` (glibc's largest allowed value on 64-bit)."""
TRIM_THRESHOLD = 256 * 2**20
"""The free memory at the heap's top kept before it is given back."""
ENVIRONMENT = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
"""glibc's own variables: a user who sets either (or ``glibc.malloc`` tunables) keeps their settings."""


def keep_freed_memory() -> bool:
    """Raise glibc's ``mmap`` and trim thresholds for this process; whether they are raised.

    Nothing is done (False) on a C library other than glibc, or when the environment sets either
    of glibc's own variables (:data:`ENVIRONMENT`) or a ``glibc.malloc`` tunable
    (``GLIBC_TUNABLES``).  Calling it again changes nothing.
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    tunables = os.environ.get("GLIBC_TUNABLES", "")
    if any(name in os.environ for name in ENVIRONMENT) or "glibc.malloc." in tunables:
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # the mmap threshold first: setting either turns off glibc's own adjustment of both
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def one_blas_thread() -> threadpool_limits:
    """A context in which the BLAS libraries run on one thread, as the ``slam`` command runs.

    The pipeline's matrix products are many and small (descriptor matching, the location
    database's exact search, patch verification) and its own threads (frames read ahead,
    verifications on a helper) keep the cores busy: threaded BLAS gains nothing on such products,
    and its threads waiting for a core made them up to 100 times slower (docs/benchmarks.md,
    section 9).  Libraries loaded later (scipy's own OpenBLAS) read ``OPENBLAS_NUM_THREADS``,
    set to 1 here unless the environment sets it.
    """
    import numpy  # noqa: F401  -- its BLAS loaded first: threadpoolctl limits only loaded libraries

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    return threadpool_limits(limits=1, user_api="blas")
