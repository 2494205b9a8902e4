"""Compile the numba kernels once at set-up, so that the first run does not wait for it.

numba compiles a kernel at its first call and caches the machine code beside its module
(``cache=True``): on a fresh checkout the first ``slam demo`` spent about 23 of its 37 s compiling
(13.5 s once cached, docs/benchmarks.md section 9).  ``scripts/setup.sh`` runs this module after
installing the package.  Each kernel is reached through the entry point the pipeline calls, with
small inputs of the types it passes, so that the cached versions are the ones a run uses.  The
pose-graph kernels of ``slam optimize --robust pcm`` (``slam.backend.pcm_kernel``: about 14 s)
are compiled on a small graph of poses.

    python -m slam.warmup
"""

from __future__ import annotations

import time


def compile_kernels() -> dict[str, float]:
    """Call every compiled kernel of a SLAM run, of ``slam loops`` and of ``slam optimize --robust
    pcm`` once; seconds per group.

    Returns
    -------
    dict
        ``clustering`` (seed 001's interest-point clustering: the pixel-grid and bucket-grid
        neighbours, Kruskal's forest), ``verification`` (the patch verification's NCC search and
        the compiled RANSAC homography), ``sift`` (the batched SIFT descriptor), ``pcm`` (the
        pairwise consistency of loop closures, both propagations): seconds each, about zero when
        the kernels were cached already.
    """
    import cv2
    import numpy as np

    from geometry.homography import ransac_homography
    from landmarks import detect_regions, verify_match
    from landmarks.mst_clustering import mst_clusters
    from landmarks.patch_descriptor import describe_patches

    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 256, (240, 320)).astype(np.uint8), (0, 0), 2.0)
    seconds = {}
    start = time.perf_counter()
    detect_regions(image, "mst-laf")  # interest points on the pixel grid
    mst_clusters(rng.random((200, 2)) * 100.0)  # points off the grid: the bucket grid
    seconds["clustering"] = time.perf_counter() - start

    start = time.perf_counter()
    patch = image[90:150, 130:190].astype(np.float32)
    # a frame a little off (scaled 3 %), so that the refinement iterates and fits
    frame = np.array([[1.03, 0.0, 129.0], [0.0, 1.03, 89.0], [0.0, 0.0, 1.0]])
    verify_match(patch, image.astype(np.float32), frame)
    src = rng.random((30, 2)) * 60.0
    ransac_homography(src, src + 0.5, 1.5)
    seconds["verification"] = time.perf_counter() - start

    start = time.perf_counter()
    describe_patches([patch, patch[::-1].copy()], "sift")
    seconds["sift"] = time.perf_counter() - start

    start = time.perf_counter()
    _pose_graph_pcm()
    seconds["pcm"] = time.perf_counter() - start
    return seconds


def _pose_graph_pcm() -> None:
    """``slam optimize --robust pcm``'s consistency test, per axis and by the adjoint, on 12 poses
    along a line with three loop closures (a g2o file, read as the command reads one)."""
    import tempfile
    import warnings
    from pathlib import Path

    from slam.backend.g2o import load_g2o
    from slam.backend.posegraph import optimize

    def edge(i: int, j: int) -> str:  # the poses are (i, 0.1 i, 0): a step of (j - i, 0.1 (j - i), 0)
        return f"EDGE_SE2 {i} {j} {j - i} {0.1 * (j - i)!r} 0 100 0 0 100 0 1000"

    lines = [f"VERTEX_SE2 {i} {i} {0.1 * i!r} 0" for i in range(12)]
    lines += [edge(i, i + 1) for i in range(11)] + [edge(0, 6), edge(2, 9), edge(3, 10)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "line.g2o"
        path.write_text("\n".join(lines) + "\n")
        graph = load_g2o(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for propagation in ("per-axis", "adjoint"):
            optimize(graph, robust="pcm", pcm_propagation=propagation)


def main() -> int:
    seconds = compile_kernels()
    print("setup: numba kernels ready (" + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items()) + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
