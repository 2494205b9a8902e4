"""Peak memory and time of the text readers on large files, against a baseline reading the same file.

Issue 26: a file of 10^6 lines must be read within bounded memory.  Two files are generated in a
temporary folder: a TUM trajectory (``t tx ty tz qx qy qz qw``, ``--lines`` poses) and a 2D g2o
pose graph of as many lines (half ``VERTEX_SE2``, half ``EDGE_SE2``: an odometry chain and one
loop closure; ``--g2o-3d`` for ``*_SE3:QUAT``).  Each reader runs in its own process, which
imports its modules first, then reads the file once; the figures are that process's peak
resident memory during the read above what it held before (Linux: the peak ``VmHWM`` reset through
``/proc/self/clear_refs`` after the imports, less ``VmRSS`` then), and the read's wall-clock time
(median of ``--repeats`` processes).

- TUM: ours ``slam.io.common.read_tum_trajectory`` (timestamps and 4x4 poses, every line checked);
  baseline ``numpy.loadtxt`` of the same file (the table alone); also evo's
  ``file_interface.read_tum_trajectory_file``.
- g2o: ours ``slam.backend.g2o.load_g2o`` (the file checked, the gtsam graph and the edges as
  arrays); baseline ``gtsam.readG2o`` (the gtsam graph alone).

The arrays a reader returns set a floor: TUM ``n`` poses as 4x4 float64 are ``128 n`` bytes (128 MB
for 10^6), the timestamps ``8 n``.

    python benchmarks/speed/bench_large_files.py [--lines 1000000] [--repeats 3] [--g2o-3d]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

from _common import REPO_ROOT, environment, median, table

#: One reader in a child process: ``python -c CHILD READER PATH``; prints one JSON line.
CHILD = r"""
import json, sys, time, warnings
reader, path = sys.argv[1], sys.argv[2]

def status_mb(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024

if reader == "ours-tum":
    from slam.io.common import read_tum_trajectory as read
elif reader == "numpy-loadtxt":
    import numpy as np
    read = lambda p: np.loadtxt(p, comments="#")
elif reader == "evo-tum":
    from evo.tools.file_interface import read_tum_trajectory_file as read
elif reader == "ours-g2o":
    from slam.backend.g2o import load_g2o as read
elif reader in ("gtsam-readG2o", "gtsam-readG2o-3d"):
    import gtsam
    read = lambda p: gtsam.readG2o(p, reader.endswith("3d"))
import numpy, scipy.spatial.transform  # the imports every reader pays for, before the baseline
# the peak so far is the imports': reset it (Linux clear_refs 5) so that the read's own shows
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
before = status_mb("VmRSS")
t0 = time.perf_counter()
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    result = read(path)
seconds = time.perf_counter() - t0
print(json.dumps({"seconds": seconds, "before_mb": before, "peak_mb": status_mb("VmHWM")}))
"""


def write_tum(path: Path, n: int) -> None:
    """A smooth walk with unit quaternions, 6 decimals as the TUM tools print them."""
    rng = np.random.default_rng(0)
    t = 1305031102.0 + 0.01 * np.arange(n)
    xyz = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    q = rng.normal(0, 1, (n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    with open(path, "w") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        np.savetxt(f, np.column_stack([t, xyz, q]), fmt=["%.6f"] + ["%.6f"] * 7)


def write_g2o(path: Path, lines: int, is3d: bool) -> None:
    """``lines // 2`` vertices on a chain, as many edges: odometry and one loop closure."""
    n = lines // 2
    k = np.arange(n)
    with open(path, "w") as f:
        if is3d:
            info = " ".join("100" if i == j else "0" for i in range(6) for j in range(i, 6))
            f.writelines(f"VERTEX_SE3:QUAT {i} {i * 0.1:.3f} 0 0 0 0 0 1\n" for i in k.tolist())
            f.writelines(f"EDGE_SE3:QUAT {i} {i + 1} 0.1 0 0 0 0 0 1 {info}\n" for i in k[:-1].tolist())
            f.write(f"EDGE_SE3:QUAT 0 {n - 1} {(n - 1) * 0.1:.3f} 0 0 0 0 0 1 {info}\n")
        else:
            f.writelines(f"VERTEX_SE2 {i} {i * 0.1:.3f} 0 0\n" for i in k.tolist())
            f.writelines(f"EDGE_SE2 {i} {i + 1} 0.1 0 0 100 0 0 100 0 1000\n" for i in k[:-1].tolist())
            f.write(f"EDGE_SE2 0 {n - 1} {(n - 1) * 0.1:.3f} 0 0 100 0 0 100 0 1000\n")


def run(reader: str, path: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, reader, str(path)], capture_output=True, text=True, cwd=REPO_ROOT
    )
    if out.returncode:
        raise RuntimeError(f"{reader} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lines", type=int, default=1_000_000, help="lines of each file (default 10^6)")
    parser.add_argument("--repeats", type=int, default=3, help="processes per reader (median)")
    parser.add_argument("--g2o-3d", action="store_true", help="a 3D (SE3:QUAT) g2o file instead of 2D")
    parser.add_argument("--no-evo", action="store_true", help="skip evo's TUM reader (slow)")
    args = parser.parse_args()
    print(environment())
    with tempfile.TemporaryDirectory() as tmp:
        tum, g2o = Path(tmp) / "trajectory.txt", Path(tmp) / "graph.g2o"
        t0 = time.perf_counter()
        write_tum(tum, args.lines)
        write_g2o(g2o, args.lines, args.g2o_3d)
        sizes = {p: p.stat().st_size / 2**20 for p in (tum, g2o)}
        dims = "3D" if args.g2o_3d else "2D"
        print(f"generated in {time.perf_counter() - t0:.1f} s: {tum.name} {sizes[tum]:.1f} MB, "
              f"{g2o.name} {sizes[g2o]:.1f} MB ({dims}), {args.lines} lines each\n")  # fmt: skip
        cases = [("TUM", "ours-tum", tum), ("TUM", "numpy-loadtxt", tum)]
        if not args.no_evo:
            cases.append(("TUM", "evo-tum", tum))
        cases += [("g2o", "ours-g2o", g2o), ("g2o", "gtsam-readG2o" + ("-3d" if args.g2o_3d else ""), g2o)]
        results: dict[str, dict] = {}
        for _, reader, path in cases:
            runs = [run(reader, path) for _ in range(args.repeats)]
            results[reader] = {
                "seconds": median([r["seconds"] for r in runs]),
                "growth_mb": median([r["peak_mb"] - r["before_mb"] for r in runs]),
            }
        rows = []
        for kind, reader, path in cases:
            base = results["numpy-loadtxt" if kind == "TUM" else cases[-1][1]]
            mb, s = results[reader]["growth_mb"], results[reader]["seconds"]
            rows.append(
                [
                    kind,
                    reader,
                    sizes[path],
                    mb,
                    mb / sizes[path],
                    mb / base["growth_mb"],
                    s,
                    s / base["seconds"],
                ]
            )
    print(f"## Peak memory above the imports and read time (median of {args.repeats} processes)\n")
    header = ["file", "reader", "file MB", "peak MB", "x file", "x baseline", "s", "x baseline s"]
    print(table(header, rows))
    floor = 136 * args.lines / 2**20
    print(
        f"\nThe TUM reader's own output (4x4 poses and timestamps) is {floor:.0f} MB for {args.lines} poses."
    )


if __name__ == "__main__":
    main()
