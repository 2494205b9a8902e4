"""The fast parts of the robust back end give what the plain computation gives: gtsam's log maps
in numpy, every edge's residual at once, the compiled per-axis pairwise test, and the growth of
the consensus with unconverged rounds.

The real graphs come from ``../shared/data/pose-graphs`` (skipped with the reason when absent).
"""

import gtsam
import numpy as np
import pytest
from conftest import shared_dataset

from geometry.se3 import chart_coordinates, invert_rigid
from slam.backend import posegraph as P
from slam.backend.consensus import common_closure_noise, consensus
from slam.backend.pcm import _compose, _pairwise, max_clique, pcm_consistency
from slam.backend.robust import chi2_bound


def test_chart_coordinates_are_gtsams_log_maps():
    rng = np.random.default_rng(3)
    angles = np.r_[0.0, 1e-12, 1e-7, 1e-3, 0.3, 2.0, np.pi - 1e-3, rng.uniform(0, np.pi, 200)]
    poses3, expected3 = [], []
    for angle in angles:
        axis = rng.normal(size=3)
        T = gtsam.Pose3(gtsam.Rot3.Rodrigues(axis / np.linalg.norm(axis) * angle), rng.normal(size=3) * 5)
        poses3.append(T.matrix())
        expected3.append(gtsam.Pose3.Logmap(T))
    np.testing.assert_allclose(chart_coordinates(np.array(poses3)), expected3, atol=1e-6)
    poses2, expected2 = [], []
    for angle in np.r_[0.0, 1e-12, 1e-8, -0.5, np.pi, rng.uniform(-np.pi, np.pi, 200)]:
        T = gtsam.Pose2(*(rng.normal(size=2) * 5), angle)
        poses2.append(T.matrix())
        expected2.append(gtsam.Pose2.Logmap(T))
    np.testing.assert_allclose(chart_coordinates(np.array(poses2)), expected2, atol=1e-6)


@pytest.mark.parametrize("name", ["intel", "smallGrid3D"])
def test_every_residual_at_once_is_each_factors_own(name):
    pg = P.load_g2o(shared_dataset("pose-graphs") / f"{name}.g2o")
    dirty, _ = P.inject_outliers(pg, 0.3, seed=0, information="unit")
    dirty = common_closure_noise(dirty)
    values = P.initialize(dirty)[0]
    expected = 2.0 * np.array([dirty.graph.at(k).error(values) for k in range(dirty.graph.size())])
    np.testing.assert_allclose(P.residual_chi2(dirty, values), expected, rtol=1e-6, atol=1e-9)


def _per_axis_by_pair(P_, step_var, a, b, Z, loop_var, bound, chain):
    """The per-axis test written pair by pair, as :func:`slam.backend.pcm.pcm_consistency` says."""
    n = P_.shape[-1] - 1
    a, b, Z = a.copy(), b.copy(), Z.copy()
    flip = a > b
    Z[flip], a[flip], b[flip] = invert_rigid(Z[flip]), b[flip], a[flip]
    cum_r, cum_t = (np.concatenate([[0.0], np.cumsum(v)]) for v in step_var)
    D = [P_[i] @ z @ np.linalg.inv(P_[j]) for i, j, z in zip(a, b, Z, strict=True)]
    m = len(a)
    ok = np.zeros((m, m), bool)
    for i in range(m):
        for j in range(m):
            if i == j:
                continue
            if chain[a[i]] != chain[a[j]] or chain[b[i]] != chain[b[j]]:
                ok[i, j] = True
                continue
            E = D[i] @ np.linalg.inv(D[j])
            Pa = P_[a[i]]
            cycle = np.linalg.inv(Pa) @ E @ Pa  # seen from a_i
            cos = (np.trace(cycle[:n, :n]) - (1 if n == 3 else 0)) / 2
            theta2 = np.arccos(np.clip(cos, -1, 1)) ** 2
            t2 = float(cycle[:n, n] @ cycle[:n, n])
            var_r = (
                loop_var[0][i]
                + loop_var[0][j]
                + abs(cum_r[b[i]] - cum_r[b[j]])
                + abs(cum_r[a[i]] - cum_r[a[j]])
            )
            var_t = (
                loop_var[1][i]
                + loop_var[1][j]
                + abs(cum_t[b[i]] - cum_t[b[j]])
                + abs(cum_t[a[i]] - cum_t[a[j]])
            )
            ok[i, j] = theta2 / var_r + t2 / var_t < bound
    return ok & ok.T


@pytest.mark.parametrize("dim", [2, 3])
def test_the_compiled_per_axis_test_is_the_test_pair_by_pair(dim):
    rng = np.random.default_rng(dim)
    n, m = 40, 30
    if dim == 2:
        steps = np.array(
            [gtsam.Pose2(1.0, *(rng.normal(size=2) * [0.1, 0.2])).matrix() for _ in range(n - 1)]
        )
    else:
        turns, sideways = rng.normal(size=(n - 1, 3)) * 0.1, rng.normal(size=(n - 1, 2)) * 0.1
        pairs = zip(turns, sideways, strict=True)
        steps = np.array([gtsam.Pose3(gtsam.Rot3.Rodrigues(*w), [1.0, *s]).matrix() for w, s in pairs])
    P_ = _compose(steps)
    a, b = rng.integers(0, n, m), rng.integers(0, n, m)
    # half true closures (the odometry's relative pose, slightly off), half random ones
    Z = np.array([np.linalg.inv(P_[i]) @ P_[j] for i, j in zip(a, b, strict=True)])
    Z[::2, :dim, dim] += rng.normal(size=(len(Z[::2]), dim)) * 3
    step_var = (rng.uniform(1e-4, 1e-3, n - 1), rng.uniform(1e-3, 1e-2, n - 1))
    loop_var = (rng.uniform(1e-4, 1e-3, m), rng.uniform(1e-2, 1e-1, m))
    bound = chi2_bound(0.99, 3 if dim == 2 else 6)
    for chain in (np.zeros(n, int), (np.arange(n) >= 25).astype(int)):
        expected = _per_axis_by_pair(P_, step_var, a, b, Z, loop_var, bound, chain)
        got = _pairwise(P_, step_var, a, b, Z, loop_var, bound, chain if chain.any() else None)
        assert 0.1 < expected.mean() < 0.9  # both kinds of pair are in the test
        np.testing.assert_array_equal(got, expected)


def test_growing_on_unconverged_rounds_keeps_the_set_and_its_optimum():
    """While the set changes, one LM iteration a round; the set returned is the one full rounds
    give, at its converged optimum (intel, 30 % false closures of unit information)."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    dirty, _ = P.inject_outliers(pg, 0.3, seed=0, information="unit")
    decide = common_closure_noise(dirty)
    seed = decide.loop_closures[max_clique(pcm_consistency(decide))]
    start, _ = P.initialize(decide, "auto", np.sort(np.concatenate([np.flatnonzero(decide.odometry), seed])))
    bound = chi2_bound(0.99, decide.dim)
    fast, at_fast, _ = consensus(decide, seed, start, bound, growth_iterations=1)
    full, at_full, _ = consensus(decide, seed, start, bound, growth_iterations=100)
    np.testing.assert_array_equal(fast, full)
    # both converged by LM's tolerance; the set holds a false closure the probe let into a loose part
    # of the map, where that tolerance leaves more play (measured 3.7e-6 of the extent; 4e-7 before)
    assert P.position_rmse(at_fast, at_full, False) < 1e-5 * P.map_extent(at_full, False)
