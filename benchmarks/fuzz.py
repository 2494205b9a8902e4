"""The deeper fuzzing profile: the fuzz tests (``tests/test_fuzz_*.py``) with many more examples.

CI runs them with ``SLAM_FUZZ_EXAMPLES`` unset (200 examples per reader, about a minute); this
script sets it (default 5000) and runs pytest on the same files, then prints, per test, the
examples hypothesis tried (passing, failing, invalid) from ``--hypothesis-show-statistics``, the
share of the generated files each reader read and refused, and pytest's own summary.  Its exit
status is pytest's.  Hypothesis keeps no example database (the tests set ``database=None``) and
its caches go to the temporary folder, so nothing is written to ``.hypothesis/`` in the checkout.

    python benchmarks/fuzz.py [--examples 5000] [-k EXPRESSION] [FILE ...]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: _common.py, from any directory

from _common import REPO_ROOT, environment, table

# hypothesis' statistics: a test's node id, then "- N passing examples, M failing examples, K invalid ..."
_TEST = re.compile(r"^(tests/\S+::\S+):\s*$")
_COUNTS = re.compile(r"- (\d+) passing(?: examples?)?, (\d+) failing(?: examples?)?,(?: and)? (\d+) invalid")
_EVENT = re.compile(r"^\* (\d+(?:\.\d+)?)%, (read|refused)$")


def counts(output: str) -> list[list[object]]:
    """Per test: passing, failing and invalid examples over its phases (generate, shrink, ...), and
    the share of the generated files the reader read and refused (the tests' events)."""
    rows: dict[str, list] = {}
    test = None
    for line in output.splitlines():
        if match := _TEST.match(line.strip()):
            test = match.group(1)
            rows.setdefault(test, [0, 0, 0, None, None])
        elif test and (match := _COUNTS.search(line)):
            for i, v in enumerate(match.groups()):
                rows[test][i] += int(v)
        elif test and (match := _EVENT.match(line.strip())):
            column = 3 if match.group(2) == "read" else 4
            if rows[test][column] is None:  # the generate phase's, the first listed
                rows[test][column] = float(match.group(1))
    return [[t.split("::", 1)[1], *c] for t, c in rows.items()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", help="fuzz test files (default tests/test_fuzz_*.py)")
    parser.add_argument("--examples", type=int, default=5000, help="examples per fuzzed reader")
    parser.add_argument("-k", dest="keyword", help="pytest -k expression")
    args = parser.parse_args()
    files = args.files or sorted(
        str(p.relative_to(REPO_ROOT)) for p in (REPO_ROOT / "tests").glob("test_fuzz_*.py")
    )
    print(environment())
    print(f"SLAM_FUZZ_EXAMPLES={args.examples}: {' '.join(files)}\n")
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--hypothesis-show-statistics"]
    command += [*files, *(["-k", args.keyword] if args.keyword else [])]
    t0 = time.perf_counter()
    done = subprocess.run(
        command,
        cwd=REPO_ROOT,
        env={
            "HYPOTHESIS_STORAGE_DIRECTORY": str(Path(tempfile.gettempdir()) / "slam-hypothesis"),
            **os.environ,
            "SLAM_FUZZ_EXAMPLES": str(args.examples),
        },
        capture_output=True,
        text=True,
    )
    seconds = time.perf_counter() - t0
    rows = counts(done.stdout)
    if rows:
        print(table(["test", "passing", "failing", "invalid", "read %", "refused %"], rows))
        print(f"\n{sum(r[1] for r in rows)} passing examples over {len(rows)} fuzzed tests")
    failures = [line for line in done.stdout.splitlines() if line.startswith(("FAILED", "ERROR"))]
    summary = [line for line in done.stdout.splitlines() if re.search(r"\d+ (passed|failed)", line)]
    print("\n".join([*failures, *(summary[-1:] or ["no pytest summary"]), f"{seconds:.0f} s"]))
    if done.returncode:
        sys.stderr.write(done.stdout[-20000:] + done.stderr[-5000:])
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
