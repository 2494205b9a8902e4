"""slam.backend.certify: SE-Sync's objective and certificate of global optimality; the g2o reader's
repair of information matrices that are not positive definite.

The published optima are SE-Sync's (Rosen et al., IJRR 2019, Tables 1-2, four significant figures,
in its own cost); the real graphs come from ``../shared/data/pose-graphs`` (skipped with the reason
when absent).  Times quoted in comments were measured on a 2-core machine.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest
from conftest import shared_dataset

from slam.backend import certify as C
from slam.backend import posegraph as P
from slam.backend import sesync as S
from slam.backend.g2o import REPAIR_FLOOR, RepairedInformationWarning

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = C.PUBLISHED_OPTIMA


def slam(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "slam.cli", *map(str, args)], capture_output=True, text=True, cwd=ROOT
    )


# ------------------------------------------------------------------------------------ a tiny graph
def write_graph(path: Path, poses: list[gtsam.Pose3], edges, rng, noise: float, info: np.ndarray) -> Path:
    """A 3D g2o file: ``poses`` as vertices, each edge ``(a, b)`` measured from them with a random
    perturbation of ``noise`` (radians and metres), ``info`` (6x6, g2o order: translation first)."""
    iu = np.triu_indices(6)
    lines = []
    for k, T in enumerate(poses):
        q = T.rotation().toQuaternion()
        values = [*map(float, T.translation()), q.x(), q.y(), q.z(), q.w()]
        lines.append(f"VERTEX_SE3:QUAT {k} {' '.join(map(repr, values))}")
    for a, b in edges:
        Z = poses[a].between(poses[b]).compose(gtsam.Pose3.Expmap(rng.normal(scale=noise, size=6)))
        q, t = Z.rotation().toQuaternion(), Z.translation()
        values = [*t, q.x(), q.y(), q.z(), q.w(), *info[iu]]
        lines.append(f"EDGE_SE3:QUAT {a} {b} {' '.join(map(repr, map(float, values)))}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> P.PoseGraph:
    """Twelve poses around a tilted ring, odometry and four closures, 0.05 noise."""
    rng = np.random.default_rng(7)
    poses = [
        gtsam.Pose3(gtsam.Rot3.Ypr(2 * np.pi * k / 12, 0.1 * np.sin(k), 0.0), gtsam.Point3(*(5 * np.array(
            [np.cos(2 * np.pi * k / 12), np.sin(2 * np.pi * k / 12), 0.3 * np.sin(k)]))))
        for k in range(12)
    ]  # fmt: skip
    edges = [(k, k + 1) for k in range(11)] + [(11, 0), (0, 6), (3, 9), (2, 7)]
    info = np.diag([20.0, 20.0, 20.0, 400.0, 400.0, 400.0])  # translation, then quaternion part
    path = write_graph(tmp_path_factory.mktemp("tiny") / "tiny.g2o", poses, edges, rng, 0.05, info)
    return P.load_g2o(path)


def test_the_data_matrix_gives_the_objective(tiny):
    problem = C.sesync_problem(tiny)
    R, t = C.split_poses(P.poses(tiny.initial, True))
    X = C.stacked(R, t)
    M = C.data_matrix(problem)
    assert np.trace(X @ (M @ X.T)) == pytest.approx(C.objective(problem, R, t), rel=1e-10)
    assert abs(M - M.T).max() < 1e-12
    # SE-Sync's weights from the information: tau = 3 / tr(Omega_tt^-1), kappa = 3 / (2 tr(Omega_RR^-1))
    assert problem.tau == pytest.approx(np.full(15, 20.0)) and problem.kappa == pytest.approx(
        np.full(15, 200.0)
    )


def test_the_optimum_is_certified_and_a_perturbed_candidate_is_not(tiny):
    result = P.optimize(tiny)
    cert = C.certify_values(tiny, result.values)
    assert cert.certified and abs(cert.lambda_min) < 1e-8 and cert.gradient_norm < 1e-8
    # the bound on f(candidate) - f*: the eigenvalue tolerance's slack, eta d n, and rounding
    assert cert.gap_bound <= 1e-9 * cert.sesync_objective + 1.01 * cert.tolerance * 3 * 12
    problem = C.sesync_problem(tiny)
    rng = np.random.default_rng(1)
    R = cert.rotations @ S._exp(rng.normal(scale=0.3, size=(tiny.keys.size, 3)), 3)
    bad = C.certify(problem, R, cert.translations, refine_iterations=0)
    assert not bad.certified and bad.sesync_objective > cert.sesync_objective
    # the dual bound holds: the optimum is above it, the perturbed candidate's own cost is not below
    assert bad.lower_bound <= cert.sesync_objective + 1e-9 <= bad.sesync_objective
    # refined from there it goes back to the certified optimum
    again = C.certify(problem, R, cert.translations)
    assert again.certified and again.sesync_objective == pytest.approx(cert.sesync_objective, rel=1e-9)


def test_a_rigid_motion_of_the_candidate_changes_nothing(tiny):
    cert = C.certify_values(tiny, P.optimize(tiny).values)
    problem = C.sesync_problem(tiny)
    G = gtsam.Rot3.Ypr(0.7, -0.4, 1.1).matrix()
    moved = C.certify(
        problem, G @ cert.rotations, cert.translations @ G.T + [3.0, -1.0, 2.0], refine_iterations=0
    )
    assert moved.certified
    assert moved.sesync_objective == pytest.approx(cert.sesync_objective, rel=1e-10)
    assert moved.lambda_min == pytest.approx(cert.lambda_min, abs=1e-8)


def test_a_noiseless_graph_has_zero_cost(tmp_path):
    rng = np.random.default_rng(3)
    poses = [
        gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), gtsam.Point3(*rng.normal(size=3)))
        for _ in range(6)
    ]
    edges = [(k, k + 1) for k in range(5)] + [(0, 3), (1, 5)]
    pg = P.load_g2o(write_graph(tmp_path / "exact.g2o", poses, edges, rng, 0.0, np.eye(6)))
    cert = C.certify_values(pg, pg.initial)
    assert cert.certified and cert.sesync_objective == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- the shared graphs
@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_the_published_optimum_is_reached_and_certified(name):
    """f* within 0.1 % of SE-Sync's Tables 1-2, certified (about 15 s for the five on 2 cores)."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / f"{name}.g2o")
    cert = C.certify_values(pg, P.optimize(pg).values)
    assert cert.sesync_objective == pytest.approx(PUBLISHED[name], rel=1e-3)
    assert cert.certified and cert.lambda_min >= -cert.tolerance and cert.gradient_norm < 1e-6


def test_a_candidate_not_yet_refined_gets_a_lower_bound_not_a_certificate():
    """gtsam's optimum of parking-garage before any step in SE-Sync's cost: not a critical point of
    it, so not certified, but the dual gives a bound below the published optimum (by the inertia of
    sparse LUs: Lanczos on the Schur complement had taken minutes here and found none)."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / "parking-garage.g2o")
    R, t = S.split_poses(P.poses(P.optimize(pg).values, pg.is3d))
    cert = C.certify(S.sesync_problem(pg), R, t, refine_iterations=0)
    assert not cert.certified and cert.lambda_min < 0
    assert 0.5 * PUBLISHED["parking-garage"] < cert.lower_bound <= PUBLISHED["parking-garage"] * (1 + 1e-3)
    assert cert.lower_bound <= cert.sesync_objective


@pytest.mark.slow
def test_torus_from_odometry_is_a_local_minimum_and_the_escape_certifies():
    """gtsam from odometry stops at 2.47x the optimum (about 22 s); not certified, with a lower bound
    below the optimum; the chordal escape reaches f* and is certified (about 7 s)."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / "torus3D.g2o")
    local = P.optimize(pg, init="odometry")
    R, t = C.split_poses(P.poses(local.values, True))
    # gtsam's local minimum as it is (refined, it moves for tens of steps and stays uncertified)
    cert = C.certify(C.sesync_problem(pg), R, t, refine_iterations=0)
    assert not cert.certified and cert.lambda_min < -1e-3
    assert cert.sesync_objective > 1.5 * PUBLISHED["torus3D"]
    assert cert.lower_bound <= PUBLISHED["torus3D"] * (1 + 1e-3)
    escaped, result = C.escape(pg, "chordal")
    assert escaped.certified and escaped.escape == "chordal"
    assert escaped.sesync_objective == pytest.approx(PUBLISHED["torus3D"], rel=1e-3)
    assert result.final_error < 0.5 * local.final_error


def test_the_shonan_escape_certifies():
    """Shonan rotation averaging with SE-Sync's weights as the start (smallGrid3D: seconds)."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / "smallGrid3D.g2o")
    optimum = C.certify_values(pg, P.optimize(pg).values)
    escaped, _ = C.escape(pg, "shonan")
    assert escaped.certified and escaped.escape == "shonan"
    assert escaped.sesync_objective == pytest.approx(optimum.sesync_objective, rel=1e-6)


# ---------------------------------------------------------------- information matrices repaired
V2 = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0.1 0\n"
GOOD = "EDGE_SE2 1 2 1 0.1 0 100 0 0 100 0 1000\n"
INDEFINITE = "EDGE_SE2 0 1 1 0 0 100 0 0 -50 0 1000\n"  # y information -50
CLOSURE = "EDGE_SE2 0 2 2 0.1 0 100 0 0 100 0 1000\n"


def test_an_indefinite_information_matrix_is_repaired_with_one_warning(tmp_path):
    path = tmp_path / "indefinite.g2o"
    path.write_text(V2 + INDEFINITE + GOOD + INDEFINITE.replace("0 1 1", "1 2 1") + CLOSURE)
    with pytest.warns(RepairedInformationWarning, match=rf"{path}:4: 2 information matrices") as caught:
        pg = P.load_g2o(path)
    assert len(caught) == 1 and pg.repaired.tolist() == [0, 2] and pg.first_repaired_line == 4
    w = np.linalg.eigvalsh(pg.information[0])
    assert w.min() == pytest.approx(REPAIR_FLOOR * 1000.0) and w.max() == pytest.approx(1000.0)
    assert np.allclose(pg.information[1], np.diag([100.0, 100.0, 1000.0]))  # untouched
    # gtsam's factor carries the repaired matrix, so the optimum is finite
    assert np.allclose(pg.graph.at(0).noiseModel().information(), pg.information[0])
    assert np.isfinite(P.optimize(pg).final_error)
    with pytest.raises(P.PoseGraphError, match=rf"{path}:4: information matrix is not positive definite"):
        P.load_g2o(path, strict=True)


@pytest.mark.parametrize("zero", ["0", "-0"])
def test_a_zero_information_entry_that_gtsam_refuses_is_repaired_too(tmp_path, zero):
    # gtsam.readG2o raises on some matrices that are not positive definite ("-0" on the diagonal,
    # found by the fuzz test); it reads them as the identity, and the repaired matrix replaces it
    path = tmp_path / "zero.g2o"
    path.write_text(V2 + f"EDGE_SE2 0 1 1 0.1 0.05 {zero} 0 0 500 0 5000\n" + GOOD + CLOSURE)
    with pytest.warns(RepairedInformationWarning, match=rf"{path}:4: 1 information matrix"):
        pg = P.load_g2o(path)
    assert pg.repaired.tolist() == [0]
    assert np.allclose(pg.graph.at(0).noiseModel().information(), pg.information[0])
    assert np.allclose(pg.graph.at(1).noiseModel().information(), np.diag([100.0, 100.0, 1000.0]))
    assert np.allclose(pg.graph.at(0).measured().translation(), [1.0, 0.1])
    assert np.isfinite(P.optimize(pg).final_error)


def test_non_finite_information_stays_an_error(tmp_path):
    path = tmp_path / "nan.g2o"
    path.write_text(V2 + INDEFINITE.replace("-50", "nan") + GOOD)
    with pytest.raises(P.PoseGraphError, match="non-finite"):
        P.load_g2o(path)
    path.write_text(V2 + "EDGE_SE2 0 1 1 0 0 -1 0 0 -1 0 -1\n" + GOOD)
    with pytest.raises(P.PoseGraphError, match=r":4: information matrix has no positive eigenvalue"):
        P.load_g2o(path)


def test_the_command_repairs_with_a_warning_and_refuses_with_strict(tmp_path):
    path = tmp_path / "indefinite.g2o"
    path.write_text(V2 + INDEFINITE + GOOD + CLOSURE)
    res = slam("optimize", path, "--out", tmp_path / "out.g2o", "--json", "--certify")
    assert res.returncode == 0, res.stderr
    assert res.stderr.count("warning:") == 1 and f"{path}:4: 1 information matrix" in res.stderr
    s = json.loads(res.stdout)
    assert s["information_repaired"] == 1 and s["certified"] is True
    assert {"lambda_min", "sesync_objective", "duality_gap_bound", "certify_seconds"} <= s.keys()
    res = slam("optimize", path, "--out", tmp_path / "out.g2o", "--strict")
    assert res.returncode == 2 and f"{path}:4: information matrix is not positive definite" in res.stderr


def test_the_command_reports_the_certificate(tmp_path):
    src = shared_dataset("pose-graphs") / "smallGrid3D.g2o"
    plain = slam("optimize", src, "--out", tmp_path / "a.g2o", "--json")
    assert plain.returncode == 0 and "certified" not in json.loads(plain.stdout)
    res = slam("optimize", src, "--out", tmp_path / "b.g2o", "--json", "--certify")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["certified"] is True and s["escape"] == "none" and s["lambda_min"] >= -s["certify_tolerance"]
    assert s["final_error"] == json.loads(plain.stdout)["final_error"]
    text = slam("optimize", src, "--out", tmp_path / "c.g2o", "--certify")
    assert text.returncode == 0 and "certified" in text.stdout


@pytest.mark.slow
def test_inspect_certifies_a_runs_graph(small_hallway_map):
    res = slam("inspect", small_hallway_map, "--certify", "--json")
    assert res.returncode == 0, res.stderr
    c = json.loads(res.stdout)["certificate"]
    assert c["certified"] is True and c["sesync_objective"] > 0 and c["lambda_min"] >= -c["certify_tolerance"]
