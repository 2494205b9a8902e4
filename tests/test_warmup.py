"""slam.warmup: the numba kernels compiled at set-up are the versions a run uses."""

from __future__ import annotations

import numpy as np

from slam.warmup import compile_kernels


def _kernels():
    from geometry import homography
    from landmarks import mst_kernel, ncc_kernel, sift_kernel

    return {
        "nearest_neighbours": mst_kernel.nearest_neighbours,
        "consistent_components": mst_kernel.consistent_components,
        "ncc_search": ncc_kernel.ncc_search,
        "ransac": homography._ransac,
        "sift histograms": sift_kernel._descriptors,
        "sift bytes": sift_kernel._as_bytes,
        "sift gradients": sift_kernel._gradients,
    }


def test_the_warmup_compiles_the_versions_a_run_uses(small_hallway_map):
    from landmarks.recognition.keyframe import KeyframeRecognizer
    from slam.sim.hallway import HallwayConfig, make_hallway

    # a SLAM run (the session's small hallway map) and a place query have compiled what they use
    image = next(f.image for f in make_hallway(HallwayConfig(seed=0, laps=2, size="small")) if f.index == 5)
    KeyframeRecognizer().describe(image)
    used = {name: list(k.signatures) for name, k in _kernels().items()}
    assert all(used.values()), used
    seconds = compile_kernels()
    assert set(seconds) == {"clustering", "verification", "sift", "pcm"} and min(seconds.values()) >= 0
    # the warm-up compiled no other version: the cache it leaves is the one runs load
    after = {name: list(k.signatures) for name, k in _kernels().items()}
    assert after == used
    assert np.isfinite(list(seconds.values())).all()


def test_the_warmup_compiles_what_slam_optimize_pcm_uses(tmp_path):
    from slam.backend import pcm_kernel
    from slam.backend.g2o import load_g2o
    from slam.backend.posegraph import optimize

    compile_kernels()
    kernels = (pcm_kernel.per_axis_consistency, pcm_kernel.pairwise_statistics)
    warmed = [list(k.signatures) for k in kernels]
    assert all(warmed)
    # another graph, 2D with its own shapes, both propagations: no new version
    rows = [f"VERTEX_SE2 {i} {i} {0.1 * i} 0" for i in range(8)]
    rows += [f"EDGE_SE2 {i} {i + 1} 1 0.1 0 100 0 0 100 0 1000" for i in range(7)]
    rows += ["EDGE_SE2 0 5 5 0.5 0 100 0 0 100 0 1000", "EDGE_SE2 1 7 6 0.6 0 100 0 0 100 0 1000"]
    path = tmp_path / "line.g2o"
    path.write_text("\n".join(rows) + "\n")
    for propagation in ("per-axis", "adjoint"):
        optimize(load_g2o(path), robust="pcm", pcm_propagation=propagation)
    assert [list(k.signatures) for k in kernels] == warmed
