"""Pose graphs from g2o files: loading, the optimum against bare gtsam, outliers, bad input."""

import gtsam
import numpy as np
import pytest
from conftest import shared_dataset

from slam import posegraph as P

COUNTS = {  # poses, edges (shared/data/README.md)
    "intel": (1728, 2512),
    "CSAIL": (1045, 1172),
    "sphere2500": (2500, 4949),
    "parking-garage": (1661, 6275),
    "torus3D": (5000, 9048),
    "smallGrid3D": (125, 297),
}


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_shared_graphs_load_with_their_counts(name):
    pg = P.load_g2o(shared_dataset("pose-graphs") / f"{name}.g2o")
    assert (pg.initial.size(), len(pg.edges)) == COUNTS[name]
    assert pg.is3d == (name in ("sphere2500", "parking-garage", "torus3D", "smallGrid3D"))


def bare_gtsam_error(path, is3d):
    """The reference: gtsam's own reader, chordal (3D) or lago (2D) start, plain LM."""
    graph, initial = gtsam.readG2o(str(path), is3d)
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.full(6 if is3d else 3, 1e-6))
    if is3d:
        graph.add(gtsam.PriorFactorPose3(0, initial.atPose3(0), prior))
        start = gtsam.InitializePose3.initialize(graph)
    else:
        graph.add(gtsam.PriorFactorPose2(0, initial.atPose2(0), prior))
        start = gtsam.lago.initialize(graph)
    result = gtsam.LevenbergMarquardtOptimizer(graph, start, gtsam.LevenbergMarquardtParams()).optimize()
    return graph.error(result)


@pytest.mark.parametrize("name", ["smallGrid3D", "sphere2500", "torus3D"])
def test_optimum_matches_bare_gtsam(name):
    path = shared_dataset("pose-graphs") / f"{name}.g2o"
    pg = P.load_g2o(path)
    result = P.optimise(pg, robust="none", init="auto")
    assert result.init == "chordal"
    assert result.final_error == pytest.approx(bare_gtsam_error(path, True), rel=1e-3)


def test_torus_needs_chordal_initialisation():
    pg = P.load_g2o(shared_dataset("pose-graphs") / "torus3D.g2o")
    chordal = P.optimise(pg, init="chordal")
    odometry = P.optimise(pg, init="odometry")
    # Measured: 12117.6 from chordal (x2 = 2.4235e4, SE-Sync's published optimum 2.423e4).
    assert 2 * chordal.final_error == pytest.approx(2.423e4, rel=2e-3)
    assert odometry.final_error > 1.5 * chordal.final_error


def test_pcm_rejects_injected_false_closures_on_intel_and_gnc_limits_the_damage():
    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    clean = P.optimise(pg)
    extent = P.map_extent(clean.values, pg.is3d)
    dirty, injected = P.inject_outliers(pg, 0.1, seed=0)

    def damage(result):
        return P.position_rmse(result.values, clean.values, pg.is3d)

    pcm, gnc, plain = (P.optimise(dirty, robust=r) for r in ("pcm", "gnc", "none"))
    found, true = set(pcm.outliers.tolist()), set(injected.tolist())
    # Measured (10 % = 79 false closures): PCM precision 1.00, recall 1.00, RMSE 0.000 m; GNC
    # 0.90 m (2.5 % of the 36 m extent); plain LM 9.1 m (25 %).
    assert len(found & true) >= 0.9 * len(true) and len(found & true) >= 0.9 * len(found)
    assert damage(pcm) <= 0.01 * extent
    assert damage(gnc) < damage(plain) / 5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n", ":3"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_FOO 0 1 1 0 0 1 0 0 1 0 1\n", ":3"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n", ":3"),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n",
            "not connected",
        ),
    ],
)
def test_bad_g2o_input_names_the_file_and_line(tmp_path, text, message):
    bad = tmp_path / "bad.g2o"
    bad.write_text(text)
    with pytest.raises(P.PoseGraphError, match=r"bad\.g2o") as err:
        P.load_g2o(bad)
    assert message in str(err.value)
