"""A batch job's process: ``python -m slam.batch.child ARGS`` is ``slam ARGS`` that dies with its parent.

A job killed with its batch must not go on writing into the job's folder while the batch, run
again, redoes that job.  So the process asks Linux to send it SIGKILL when the thread that
started it ends (``PR_SET_PDEATHSIG``), and exits at once if that happened before it asked.
"""

from __future__ import annotations

import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent: int) -> None:
    """Be killed when the process ``parent`` (that started this one) dies; Linux only."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the request: nobody is waiting for us
        os._exit(128 + signal.SIGKILL)


def main() -> int:
    parent = os.environ.get("SLAM_BATCH_PARENT")
    if parent is not None:
        die_with_parent(int(parent))
    from slam.cli import main as slam_main

    return slam_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
