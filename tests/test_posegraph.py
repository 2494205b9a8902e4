"""slam.backend.posegraph on the shared g2o benchmarks: counts, the optimum, false loop closures, bad input.

The real graphs come from ``../shared/data/pose-graphs`` (skipped with the reason when absent).
Figures quoted in comments were measured on a 2-core machine with gtsam 4.3.
"""

import os

import gtsam
import numpy as np
import pytest
from conftest import shared_dataset

from slam.backend import posegraph as P

COUNTS = {  # vertices, edges (shared/data/README.md)
    "intel": (1728, 2512),
    "CSAIL": (1045, 1172),
    "sphere2500": (2500, 4949),
    "parking-garage": (1661, 6275),
    "torus3D": (5000, 9048),
    "smallGrid3D": (125, 297),
}
IS3D = {"intel": False, "CSAIL": False}


def g2o(name):
    return shared_dataset("pose-graphs") / f"{name}.g2o"


@pytest.fixture(scope="module")
def loaded():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = P.load_g2o(g2o(name))
        return cache[name]

    return get


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_shared_graphs_load_with_the_published_counts(loaded, name):
    pg = loaded(name)
    assert (pg.initial.size(), len(pg.edges)) == COUNTS[name]
    assert pg.is3d == IS3D.get(name, True)
    assert pg.graph.size() == len(pg.edges) == len(pg.measurements) == len(pg.information)
    # every file is an unbroken odometry chain plus loop closures
    assert pg.odometry.sum() == COUNTS[name][0] - 1
    # the arrays are what gtsam read
    for k in (0, len(pg.edges) // 2, len(pg.edges) - 1):
        factor = pg.graph.at(k)
        assert np.allclose(factor.measured().matrix(), pg.measurements[k])
        assert np.allclose(factor.noiseModel().information(), pg.information[k])


def test_a_file_without_vertices_gets_the_composed_odometry(loaded):
    pg = loaded("CSAIL")  # edges only
    _, values = gtsam.readG2o(str(g2o("CSAIL")), False)  # gtsam composes them too
    assert np.allclose(P.poses(pg.initial, False), P.poses(values, False), atol=1e-9)


def bare_gtsam(name):
    """The reference: gtsam's reader, a prior, chordal (3D) or lago (2D) start, plain LM."""
    is3d = IS3D.get(name, True)
    graph, initial = gtsam.readG2o(str(g2o(name)), is3d)
    if is3d:
        graph.add(gtsam.PriorFactorPose3(0, initial.atPose3(0), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
        start = gtsam.InitializePose3.initialize(graph)
    else:
        graph.add(gtsam.PriorFactorPose2(0, initial.atPose2(0), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
        diagonal = gtsam.NonlinearFactorGraph()  # lago takes diagonal noise models only
        for k in range(graph.size()):
            f = graph.at(k)
            if isinstance(f, gtsam.BetweenFactorPose2):
                sigmas = np.sqrt(np.diag(np.linalg.inv(f.noiseModel().information())))
                f = gtsam.BetweenFactorPose2(
                    *f.keys(), f.measured(), gtsam.noiseModel.Diagonal.Sigmas(sigmas)
                )
            diagonal.add(f)
        start = gtsam.lago.initialize(diagonal)
    result = gtsam.LevenbergMarquardtOptimizer(graph, start, gtsam.LevenbergMarquardtParams()).optimize()
    return graph.error(result)


@pytest.mark.parametrize("name", ["smallGrid3D", "intel", "sphere2500", "torus3D"])
def test_optimum_within_a_thousandth_of_bare_gtsam(loaded, name):
    result = P.optimize(loaded(name), robust="none", init="auto")
    assert result.init == ("chordal" if IS3D.get(name, True) else "lago")
    assert result.final_error == pytest.approx(bare_gtsam(name), rel=1e-3)
    assert result.final_error_inliers == pytest.approx(result.final_error, rel=1e-9)  # nothing rejected
    assert result.final_error < result.initial_error and len(result.outliers) == 0


def test_torus_from_odometry_ends_in_a_local_minimum(loaded):
    pg = loaded("torus3D")
    chordal = P.optimize(pg, init="chordal")
    odometry = P.optimize(pg, init="odometry")
    # Measured: 12117.6 from chordal, 29953.9 from odometry (ratio 2.47; LM converged in 64
    # iterations, 13 s; bare gtsam LM from the file's vertices ends at the same 29953.9).
    assert odometry.init == "odometry" and odometry.iterations < 100  # it converged, to the wrong place
    assert odometry.final_error > 2.0 * chordal.final_error


def precision_recall(result, injected):
    found, true = set(result.outliers.tolist()), set(injected.tolist())
    return len(found & true) / max(1, len(found)), len(found & true) / len(true)


@pytest.fixture(scope="module")
def intel_30(loaded):
    pg = loaded("intel")
    clean = P.optimize(pg)
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0)
    return pg, clean, dirty, injected, P.map_extent(clean.values, False)


def test_pcm_on_intel_with_30_percent_false_closures(intel_30):
    _, clean, dirty, injected, extent = intel_30
    pcm = P.optimize(dirty, robust="pcm")
    # Measured (236 false closures of the file's information): precision 1.000, recall 0.996, RMSE
    # 0.97 % of the extent: the consensus's probe lets in one false closure in a loose part of the map
    # (its innovation is small, and no test refutes it: docs/results/robust.md, fourth run), and the
    # kept edges' error is 6 % above the clean optimum's (the clean solution exactly before the probe).
    precision, recall = precision_recall(pcm, injected)
    assert precision >= 0.99 and recall >= 0.99
    assert P.position_rmse(pcm.values, clean.values, False) <= 0.01 * extent
    assert clean.final_error <= pcm.final_error_inliers <= 1.1 * clean.final_error
    assert pcm.final_error > 1e3 * pcm.final_error_inliers  # the false closures, not fitted


def test_gnc_on_intel_with_30_percent_false_closures(intel_30):
    _, clean, dirty, injected, extent = intel_30
    gnc = P.optimize(dirty, robust="gnc")
    plain = P.optimize(dirty, robust="none")
    damage = P.position_rmse(gnc.values, clean.values, False)
    # Measured: GNC precision 1.000, recall 0.987 (3 false closures kept: they lie 1-4 m from the
    # truth, and intel's loose covariances make bending the map for them cheaper than TLS's
    # rejection cost); RMSE 0.42 m = 1.17 % of the 36.4 m extent, so *not* within 1 %.
    # Plain LM: 8.0 m (22 %).
    precision, recall = precision_recall(gnc, injected)
    assert gnc.init == "odometry" and precision >= 0.99 and recall >= 0.97
    assert damage <= 0.015 * extent
    assert P.position_rmse(plain.values, clean.values, False) > 10 * damage


@pytest.mark.parametrize("name", ["sphere2500", "parking-garage"])
def test_pcm_on_3d_graphs_with_30_percent_false_closures(loaded, name):
    pg = loaded(name)
    clean = P.optimize(pg)
    extent = P.map_extent(clean.values, True)
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0)
    pcm = P.optimize(dirty, robust="pcm")
    # Plain LM, capped at 1 iteration: with 735 / 1384 false closures between random poses every
    # linear solve is nearly dense (1.3 s instead of 0.03 s); one is enough to show the damage.
    plain = P.optimize(dirty, robust="none", max_iterations=1)
    # Measured (seeds 0-2): precision and recall 1.000, RMSE below 1e-6 of the extent; plain LM
    # 29-30 % of it.
    precision, recall = precision_recall(pcm, injected)
    assert precision >= 0.999 and recall >= 0.999
    damage = P.position_rmse(pcm.values, clean.values, True)
    assert damage <= 0.001 * extent
    assert P.position_rmse(plain.values, clean.values, True) > 0.1 * extent


def test_pcm_grows_past_the_clique_and_prunes_what_the_clique_let_in(loaded):
    sphere = loaded("sphere2500")
    clique = sphere.loop_closures[P.max_clique(P.pcm_consistency(sphere))]
    assert len(clique) < 0.5 * len(sphere.loop_closures)  # measured: 1008 of 2450
    assert len(P.optimize(sphere, robust="pcm").outliers) == 0  # the growth brings back the rest
    garage = loaded("parking-garage")
    dirty, injected = P.inject_outliers(garage, 0.3, seed=2)
    clique = dirty.loop_closures[P.max_clique(P.pcm_consistency(dirty))]
    let_in = np.intersect1d(clique, injected)
    assert len(let_in) == 1  # residual 12.9 at the true optimum, within the bound 16.8
    pcm = P.optimize(dirty, robust="pcm")
    assert let_in[0] in pcm.outliers and precision_recall(pcm, injected) == (1.0, 1.0)


def test_pcm_admits_by_innovation_where_the_clique_leaves_the_map_loose(loaded):
    pg = loaded("smallGrid3D")
    clique = pg.loop_closures[P.max_clique(P.pcm_consistency(pg))]
    clean = P.optimize(pg)
    default, by_residual = P.optimize(pg, robust="pcm"), P.optimize(pg, robust="pcm", pcm_admit=False)
    extent = P.map_extent(clean.values, True)
    # Measured: the clique keeps 22 of 173 closures; by residual alone the set stayed that small
    # (149 rejected, 35.7 % of the extent off).  A set of fewer than half the closures admits by
    # innovation even with pcm_admit=False (3 rejected, 0.43 % off); a graph this small admits by
    # innovation by default (2 rejected, 0.36 % off).
    assert len(clique) < 30
    for result in (default, by_residual):
        assert len(result.outliers) <= 5
        assert P.position_rmse(result.values, clean.values, True) < 0.01 * extent
    assert len(default.outliers) <= len(by_residual.outliers)


@pytest.mark.skipif(
    not os.environ.get("SLAM_LONG_TESTS"),
    reason="GNC on the full parking-garage with "
    "30 % false closures takes minutes (dense solves); set SLAM_LONG_TESTS=1",
)
def test_gnc_on_parking_garage_with_30_percent_false_closures(loaded):
    pg = loaded("parking-garage")
    clean = P.optimize(pg)
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0)
    gnc = P.optimize(dirty, robust="gnc")
    # Measured (435 s): precision 1.00, recall 0.97; the ~40 false closures kept bend the map by
    # 10.2 % of its extent, so GNC does *not* meet 1 % here (PCM does, see above).
    precision, recall = precision_recall(gnc, injected)
    assert precision >= 0.99 and recall >= 0.95
    assert P.position_rmse(gnc.values, clean.values, True) <= 0.12 * P.map_extent(clean.values, True)


def test_inject_outliers_is_reproducible_and_sized(loaded):
    pg = loaded("smallGrid3D")
    a, ia = P.inject_outliers(pg, 0.5, seed=3)
    b, ib = P.inject_outliers(pg, 0.5, seed=3)
    c, _ = P.inject_outliers(pg, 0.5, seed=4)
    n_loops = len(pg.loop_closures)
    assert len(ia) == round(0.5 * n_loops) and (ia == ib).all() and (ia >= len(pg.edges)).all()
    assert (a.edges == b.edges).all() and np.allclose(a.measurements, b.measurements)
    assert not (a.edges[ia] == c.edges[ia]).all()
    assert a.graph.size() == len(a.edges) and not a.odometry[ia].any()
    assert (np.abs(a.edges[ia, 0] - a.edges[ia, 1]) > 1).all()
    assert (a.edges[: len(pg.edges)] == pg.edges).all() and pg.graph.size() == COUNTS["smallGrid3D"][1]


def test_pcm_keeps_every_closure_of_a_clean_graph(loaded):
    for name in ("intel", "CSAIL", "parking-garage"):
        pg = loaded(name)
        assert P.pcm_consistency(pg).sum(axis=1).min() == len(pg.loop_closures) - 1  # all pairs consistent
        assert len(P.optimize(pg, robust="pcm").outliers) == 0


def test_max_clique_on_a_small_graph():
    A = np.zeros((6, 6), bool)
    for i, j in [(0, 1), (0, 2), (1, 2), (2, 3), (3, 4), (0, 3), (1, 3)]:
        A[i, j] = A[j, i] = True
    assert P.max_clique(A).tolist() == [0, 1, 2, 3]


def test_save_and_load_round_trip(loaded, tmp_path):
    pg = loaded("intel")
    result = P.optimize(pg)
    out = tmp_path / "intel-optimized.g2o"
    P.save_g2o(out, P.build_graph(pg), result.values)  # the prior is not written
    back = P.load_g2o(out)
    assert (back.edges == pg.edges).all() and back.is3d == pg.is3d
    assert np.allclose(back.measurements, pg.measurements) and np.allclose(back.information, pg.information)
    assert np.allclose(P.poses(back.initial, False), P.poses(result.values, False), atol=1e-5)
    again = P.optimize(back, init="odometry")
    assert again.initial_error == pytest.approx(result.final_error, rel=1e-4)
    assert again.final_error == pytest.approx(result.final_error, rel=1e-6)


V2 = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n"
E2 = "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"


@pytest.mark.parametrize(
    ("text", "line", "problem"),
    [
        (V2 + "EDGE_SE2 0 1 1 0 zero 1 0 0 1 0 1\n", 3, "not a number"),
        (V2 + "EDGE_SE2 0 1 1 0 0 1 0 0 1 0\n", 3, "needs 11 fields"),
        (V2 + "EDGE_SE2 0 1.5 1 0 0 1 0 0 1 0 1\n", 3, "not a number"),
        (V2 + "EDGE_SE2 0 1 1 0 nan 1 0 0 1 0 1\n", 3, "non-finite"),
        (V2 + "EDGE_FOO 0 1 1 0 0 1 0 0 1 0 1\n", 3, "unknown tag 'EDGE_FOO'"),
        (V2 + "EDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n", 3, "undefined vertex 7"),
        (V2 + "VERTEX_SE2 2 2 0 0\n" + E2, 3, "vertex 2 is not connected"),
        (V2 + "VERTEX_SE2 1 2 0 0\n" + E2, 3, "vertex 1 is defined twice"),
        (V2 + "EDGE_SE2 0 0 1 0 0 1 0 0 1 0 1\n", 3, "to itself"),
        (V2 + "EDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n", 3, "not positive definite"),
        (V2 + "VERTEX_SE3:QUAT 2 0 0 0 0 0 0 1\n" + E2, 3, "mixes 2D and 3D"),
        ("# a comment\n\n" + V2 + "FIX 0\n" + E2 + "VERTEX_SE2 5 0 0 0\n", 7, "vertex 5 is not connected"),
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 0\n"
            "EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1 1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1\n",
            2,
            "zero quaternion",
        ),
    ],
)
def test_bad_input_names_the_file_the_line_and_the_problem(tmp_path, text, line, problem):
    bad = tmp_path / "bad.g2o"
    bad.write_text(text)
    with pytest.raises(P.PoseGraphError) as err:
        P.load_g2o(bad, strict=True)  # without strict, an indefinite information matrix is repaired
    assert str(err.value).startswith(f"{bad}:{line}: ") and problem in str(err.value)


def test_comments_blank_and_fix_lines_are_ignored(tmp_path):
    ok = tmp_path / "ok.g2o"
    ok.write_text("# header\n\n" + V2 + "FIX 0\n" + E2)
    pg = P.load_g2o(ok)
    assert len(pg.edges) == 1 and pg.odometry.all() and not pg.is3d
    assert P.optimize(pg).final_error == pytest.approx(0.0, abs=1e-12)


def test_empty_or_missing_files(tmp_path):
    empty = tmp_path / "empty.g2o"
    empty.write_text(V2)
    with pytest.raises(P.PoseGraphError, match="no edges"):
        P.load_g2o(empty)
    with pytest.raises(P.PoseGraphError, match="cannot read"):
        P.load_g2o(tmp_path / "missing.g2o")


def test_pcm_rejects_injected_false_closures_on_intel_and_gnc_limits_the_damage():
    pg = P.load_g2o(g2o("intel"))
    clean = P.optimize(pg)
    extent = P.map_extent(clean.values, pg.is3d)
    dirty, injected = P.inject_outliers(pg, 0.1, seed=0)

    def damage(result):
        return P.position_rmse(result.values, clean.values, pg.is3d)

    pcm, gnc, plain = (P.optimize(dirty, robust=r) for r in ("pcm", "gnc", "none"))
    found, true = set(pcm.outliers.tolist()), set(injected.tolist())
    # Measured (10 % = 79 false closures): PCM precision 1.00, recall 1.00, RMSE 0.000 m; GNC
    # 0.90 m (2.5 % of the 36 m extent); plain LM 9.1 m (25 %).
    assert len(found & true) >= 0.9 * len(true) and len(found & true) >= 0.9 * len(found)
    assert damage(pcm) <= 0.01 * extent
    assert damage(gnc) < damage(plain) / 5


def test_interleaved_lines_read_and_merged_lines_are_named(tmp_path):
    mixed = tmp_path / "mixed.g2o"  # vertices and edges interleaved: read by tag
    mixed.write_text(V2 + E2 + "VERTEX_SE2 2 2 0 0\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n")
    pg = P.load_g2o(mixed)
    assert pg.keys.tolist() == [0, 1, 2] and pg.edges.tolist() == [[0, 1], [1, 2]]
    merged = tmp_path / "merged.g2o"  # two vertices on one line, then a blank line: still named
    merged.write_text("VERTEX_SE2 0 0 0 0 VERTEX_SE2 1 1 0 0\n\n" + E2)
    with pytest.raises(P.PoseGraphError, match=r"merged.g2o:1: VERTEX_SE2 needs 4 fields"):
        P.load_g2o(merged)


def test_chi2_bounds_are_scipys():
    from scipy.stats import chi2

    from slam.backend.robust import _CHI2_PPF, chi2_bound

    for (probability, dof), bound in _CHI2_PPF.items():  # the defaults, without importing scipy.stats
        assert chi2_bound(probability, dof) == bound == float(chi2.ppf(probability, dof))
    assert chi2_bound(0.95, 2) == float(chi2.ppf(0.95, 2))


def test_slam_optimize_imports_only_numpy_and_gtsam():
    """The modules of ``slam optimize`` leave out scipy.stats, the run's graph and types, landmarks
    and OpenCV (together about 2 s of imports): the process is within 1.2x of a bare gtsam script
    (benchmarks/speed/bench_cli.py)."""
    import subprocess
    import sys

    code = (
        "import sys, slam.cli.optimize, slam.backend.posegraph\n"
        "heavy = ('scipy', 'cv2', 'landmarks', 'matplotlib', 'open3d', 'evo', 'faiss', 'slam.types',"
        " 'slam.backend.graph', 'slam.config')\n"
        "print(sorted(m for m in sys.modules if m.startswith(heavy)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_slam_optimize_offers_the_robust_methods_runs_have():
    import argparse

    from slam.backend.graph import ROBUST_KERNELS
    from slam.backend.robust import KERNELS
    from slam.cli import optimize

    # the parser names them itself: building it must not import gtsam (slam --help)
    sub = argparse.ArgumentParser().add_subparsers()
    optimize.add_parser(sub)
    (robust,) = [a for a in sub.choices["optimize"]._actions if a.dest == "robust"]
    assert tuple(robust.choices) == KERNELS == P.ROBUST == ROBUST_KERNELS


def test_a_comment_may_hold_any_text_but_data_lines_only_ascii(tmp_path):
    good = tmp_path / "comment.g2o"
    good.write_text("# Graph von Müller, 2 poses\n" + V2 + "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n")
    assert len(P.load_g2o(good).edges) == 1
    bad = tmp_path / "data.g2o"
    bad.write_text(V2 + "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 １\n")
    with pytest.raises(P.PoseGraphError, match=r"data\.g2o:3: character '１'"):
        P.load_g2o(bad)
