"""Robust loop closures: PCM's pairwise test from the graph's own covariances, ``--robust auto``,
the injection recipe of the robust back ends' papers, and both on real graphs.

The real graphs come from ``../shared/data/pose-graphs`` (skipped with the reason when absent).
"""

import json
import subprocess
import sys

import gtsam
import numpy as np
import pytest
from conftest import shared_dataset

from slam.backend import posegraph as P
from slam.backend.graph import run_kernel
from slam.backend.pcm import pairwise_consistent
from slam.config import GraphConfig


def _pose2(T):
    return gtsam.Pose2(T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0]))


def _spd(rng, d, scale):
    A = rng.normal(size=(d, d)) * scale
    return A @ A.T + np.eye(d) * scale**2


def _chain_2d(rng, n=14):
    """Odometry steps of a noisy walk, their covariances, and five closures with theirs."""
    turns = rng.normal(size=(n - 1, 2)) * [0.1, 0.3]
    steps = np.array([gtsam.Pose2(1.0, dy, dt).matrix() for dy, dt in turns])
    step_cov = np.array([_spd(rng, 3, 0.05) for _ in range(n - 1)])
    P_ = [np.eye(3)]
    for Z in steps:
        P_.append(P_[-1] @ Z)
    ends = [(0, 6), (2, 9), (3, 12), (7, 13), (11, 5)]  # the last one backwards
    Z = []
    for a, b in ends:  # the true relative pose, a little off
        off = gtsam.Pose2.Expmap(rng.normal(size=3) * 0.05).matrix()
        Z.append(np.linalg.inv(P_[a]) @ P_[b] @ off)
    cov = np.array([_spd(rng, 3, 0.1) for _ in ends])
    return steps, step_cov, np.array(ends), np.array(Z), cov


def _reference_statistic(steps, step_cov, ends, Z, cov, i, j, h=1e-6):
    """The pair's squared Mahalanobis distance by brute force: the cycle ``Z_i``, odometry
    ``b_i -> b_j``, ``Z_j^-1``, odometry ``a_j -> a_i`` composed with gtsam from every measurement
    perturbed on the right, its Jacobian by central differences, the covariance ``J Sigma J^T``."""
    n = len(steps)

    def cycle(x):
        perturbed = [s @ gtsam.Pose2.Expmap(x[3 * k : 3 * k + 3]).matrix() for k, s in enumerate(steps)]
        closures = []
        for k, (a, b) in ((i, ends[i]), (j, ends[j])):
            Zk = Z[k] @ gtsam.Pose2.Expmap(x[3 * n + 3 * (k == j) :][:3]).matrix()
            # both closures from the smaller id, as the test orients them
            closures.append((a, b, Zk) if a < b else (b, a, np.linalg.inv(Zk)))
        poses = [np.eye(3)]
        for s in perturbed:
            poses.append(poses[-1] @ s)
        (ai, bi, Zi), (aj, bj, Zj) = closures
        inv = np.linalg.inv
        cycle = Zi @ inv(poses[bi]) @ poses[bj] @ inv(Zj) @ inv(poses[aj]) @ poses[ai]
        return gtsam.Pose2.Logmap(_pose2(cycle))

    x0 = np.zeros(3 * n + 6)
    J = np.empty((3, len(x0)))
    for k in range(len(x0)):
        e = np.zeros_like(x0)
        e[k] = h
        J[:, k] = (cycle(x0 + e) - cycle(x0 - e)) / (2 * h)
    Sigma = np.zeros((len(x0), len(x0)))
    for k in range(n):
        Sigma[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = step_cov[k]
    Sigma[3 * n : 3 * n + 3, 3 * n : 3 * n + 3] = cov[i]
    Sigma[3 * n + 3 :, 3 * n + 3 :] = cov[j]
    r = cycle(x0)
    return float(r @ np.linalg.solve(J @ Sigma @ J.T, r))


def test_the_pairwise_test_is_the_first_order_propagation_of_every_covariance():
    rng = np.random.default_rng(4)
    steps, step_cov, ends, Z, cov = _chain_2d(rng)
    linked = np.ones(len(steps), bool)
    m = len(ends)
    for i in range(m):
        for j in range(i + 1, m):
            ref = _reference_statistic(steps, step_cov, ends, Z, cov, i, j)
            # the adjoint propagation linearizes at the identity cycle, the brute force at the
            # measured one: measured within 9 % of each other here
            above = pairwise_consistent(steps, step_cov, linked, ends[:, 0], ends[:, 1], Z, cov, 1.12 * ref)
            below = pairwise_consistent(steps, step_cov, linked, ends[:, 0], ends[:, 1], Z, cov, 0.88 * ref)
            assert above[i, j] and above[j, i] and not below[i, j] and not below[j, i], (i, j, ref)


def test_a_broken_odometry_chain_is_not_a_cycle():
    rng = np.random.default_rng(5)
    steps, step_cov, ends, Z, cov = _chain_2d(rng)
    linked = np.ones(len(steps), bool)
    Z_bad = Z.copy()
    Z_bad[1] = Z[1] @ gtsam.Pose2(3.0, -2.0, 1.0).matrix()  # closure 1 (2 -> 9) is wrong
    ok = pairwise_consistent(steps, step_cov, linked, ends[:, 0], ends[:, 1], Z_bad, cov, 11.34)
    assert not ok[1, [0, 2]].any() and ok[0, 2]
    linked[7] = False  # no odometry 7 -> 8: closure 1 (2 -> 9) crosses the break, closure 0 (0 -> 6) not
    ok = pairwise_consistent(steps, step_cov, linked, ends[:, 0], ends[:, 1], Z_bad, cov, 11.34)
    assert ok[0, 1] and ok[1, 0]  # not one cycle: nothing to test


def test_unit_information_injection_is_the_papers_recipe_on_the_same_pairs():
    pg = P.load_g2o(shared_dataset("pose-graphs") / "CSAIL.g2o")
    unit, injected = P.inject_outliers(pg, 0.3, seed=7, information="unit")
    file, same = P.inject_outliers(pg, 0.3, seed=7)
    assert len(injected) == round(0.3 * len(pg.loop_closures)) and (injected == same).all()
    assert (unit.edges == file.edges).all() and np.allclose(unit.measurements, file.measurements)
    assert np.allclose(unit.information[injected], np.eye(3))
    assert np.allclose(unit.graph.at(int(injected[0])).noiseModel().information(), np.eye(3))
    with pytest.raises(ValueError, match="unknown information"):
        P.inject_outliers(pg, 0.3, information="half")


def test_auto_says_what_it_picks():
    pg = P.load_g2o(shared_dataset("pose-graphs") / "CSAIL.g2o")
    assert P.choose_robust(pg) == ("pcm", "128 loop closures on 1044 odometry steps")
    result = P.optimize(pg, robust="auto")
    assert result.robust == "pcm" and result.choice.startswith("128 loop closures")
    assert len(result.outliers) == 0  # a clean graph keeps every closure
    assert run_kernel(GraphConfig(robust_kernel="auto")) == "pcm"
    assert run_kernel(GraphConfig(robust_kernel="auto", optimizer="isam2")) == "huber"
    assert run_kernel(GraphConfig(robust_kernel="cauchy")) == "cauchy"


@pytest.mark.parametrize("name", ["intel", "CSAIL"])
def test_auto_holds_the_map_with_30_percent_false_closures_of_unit_information(name):
    """Issue 27's recipe: random pairs, random relative poses, unit information, 30 %.  Decided on
    each closure's own covariance, intel's map bends by 2.5 % and 3.1 % (24 and 16 false closures
    fitting their loose sigma kept); decided on the common one, 0.218 % (one false closure) and the
    clean optimum (measured, seeds 0 and 1)."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / f"{name}.g2o")
    clean = P.optimize(pg)
    extent = P.map_extent(clean.values, False)
    for seed in (0, 1):
        dirty, injected = P.inject_outliers(pg, 0.3, seed=seed, information="unit")
        plain = P.optimize(dirty)
        result = P.optimize(dirty, robust="auto")
        true_rejected = np.setdiff1d(result.outliers, injected)
        assert len(true_rejected) <= 0.05 * len(pg.loop_closures)
        assert P.position_rmse(result.values, clean.values, False) <= 0.01 * extent
        assert P.position_rmse(plain.values, clean.values, False) > 0.02 * extent  # the damage is real
    own = P.optimize(dirty, robust="pcm", pcm_closure_noise="own")
    if name == "intel":  # seed 1: the loose false closures the own covariances let in (16 of them)
        assert not np.isin(injected, own.outliers).all()
        assert P.position_rmse(own.values, clean.values, False) > 0.005 * extent


def test_the_common_closure_noise_is_the_median_closures_and_leaves_a_clean_optimum():
    from slam.backend.consensus import common_closure_noise

    pg = P.load_g2o(shared_dataset("pose-graphs") / "CSAIL.g2o")  # closures of very unequal information
    common = common_closure_noise(pg)
    loops = pg.loop_closures
    assert np.allclose(common.information[loops], common.information[loops[0]])
    logdet = np.linalg.slogdet(pg.information[loops])[1]
    chosen = np.linalg.slogdet(common.information[loops[0]])[1]
    assert np.quantile(logdet, 0.45) <= chosen <= np.quantile(logdet, 0.55)  # the median closure's
    assert np.exp(logdet.max() - logdet.min()) > 100  # which is why CSAIL
    assert np.array_equal(common.information[pg.odometry], pg.information[pg.odometry])
    k = int(loops[0])
    assert np.allclose(common.graph.at(k).noiseModel().information(), common.information[k])
    plain, pcm = P.optimize(pg), P.optimize(pg, robust="pcm")
    assert len(pcm.outliers) == 0 and abs(pcm.final_error - plain.final_error) < 1e-9 * plain.final_error


def test_small_graphs_take_their_marginals_from_one_sparse_factorization():
    import gtsam

    from slam.backend import innovation
    from slam.backend.robust import linearized_with_marginal

    pg = P.load_g2o(shared_dataset("pose-graphs") / "smallGrid3D.g2o")
    values = P.optimize(pg).values
    graph = P.build_graph(pg)
    assert len(pg.keys) * pg.dim <= innovation.SPARSE_COVARIANCE_MAX
    marginals = gtsam.Marginals(graph, values)
    # a few edges: sparse solves for their poses; all of them: most poses, one dense inverse
    for edges in (pg.loop_closures[::7], pg.loop_closures):
        A, e, S = innovation.linearized_sparse(pg, graph, values, edges)
        for i, k in enumerate(edges.tolist()):
            A_ref, e_ref, S_ref = linearized_with_marginal(pg.graph.at(k), values, marginals)
            assert np.allclose(A[i], A_ref) and np.allclose(e[i], e_ref)
            np.testing.assert_allclose(S[i], S_ref, rtol=1e-8, atol=1e-12 * np.abs(S_ref).max())


def test_the_adjoint_test_holds_smallgrid3d_where_the_per_axis_one_bends_it():
    """smallGrid3D states covariances close to its errors and drifts: decided on its own
    covariances, the per-axis test's clique bends the map by over a twentieth of its extent under 30 %
    false closures of unit information (measured 8.7 %; 15 % before the prune's bound on the largest,
    34 % before the consensus's restart), the full first-order propagation keeps it near 1 %."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / "smallGrid3D.g2o")
    clean = P.optimize(pg)
    extent = P.map_extent(clean.values, True)
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0, information="unit")
    per_axis = P.optimize(dirty, robust="pcm", pcm_closure_noise="own")
    adjoint = P.optimize(dirty, robust="pcm", pcm_propagation="adjoint", pcm_closure_noise="own")
    assert P.position_rmse(per_axis.values, clean.values, True) > 0.05 * extent
    assert P.position_rmse(adjoint.values, clean.values, True) < 0.02 * extent
    assert len(np.setdiff1d(adjoint.outliers, injected)) <= 0.1 * len(pg.loop_closures)


def test_slam_optimize_robust_auto_reports_its_choice(tmp_path):
    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0, information="unit")
    src, out = tmp_path / "intel-dirty.g2o", tmp_path / "out.g2o"
    P.save_g2o(src, P.build_graph(dirty), dirty.initial)
    run = subprocess.run(
        [sys.executable, "-m", "slam", "optimize", str(src), "--out", str(out), "--robust", "auto", "--json"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    summary = json.loads(run.stdout)
    assert summary["robust"] == "pcm" and summary["robust_choice"].startswith("auto: pcm, 1021 loop closures")
    assert summary["outliers_rejected"] >= 0.95 * len(injected)
    assert P.load_g2o(out).loop_closures.size == summary["loop_closures"] - summary["outliers_rejected"]


def assert_pcm_holds(name: str, fraction: float, of_extent: float, true_lost: float) -> None:
    """``--robust pcm`` on the shared graph ``name`` with ``fraction`` false closures of unit
    information (seed 0): within ``of_extent`` of the map's extent, at most ``true_lost`` of the true
    closures rejected, every false one."""
    pg = P.load_g2o(shared_dataset("pose-graphs") / f"{name}.g2o")
    clean = P.optimize(pg)
    dirty, injected = P.inject_outliers(pg, fraction, seed=0, information="unit")
    result = P.optimize(dirty, robust="pcm")
    extent = P.map_extent(clean.values, pg.is3d)
    assert P.position_rmse(result.values, clean.values, pg.is3d) < of_extent * extent
    assert len(np.setdiff1d(result.outliers, injected)) <= true_lost * len(pg.loop_closures)
    assert np.isin(injected, result.outliers).all()


def test_a_minority_consensus_looks_for_the_true_closures_it_misses():
    """smallGrid3D drifts: the per-axis clique keeps 22 of its 173 true closures and the growth by
    residual stops there (35.7 % of the extent under 30 % false closures before this rule).  A set
    of fewer than half the closures admits by innovation: within 0.5 % of the extent, >= 98 % of
    the true closures kept, no false one (measured 0.167 %, 0.994, none; 0.36 %, 0.988 before the prune
    took the bound on the largest of the kept closures; 0.58 %, 0.983 before its suspects were left
    out together and small graphs admitted by innovation)."""
    assert_pcm_holds("smallGrid3D", 0.3, of_extent=0.005, true_lost=0.02)


def test_a_consensus_grown_from_a_bent_start_restarts_from_its_own_closures():
    """A start built through false closures can hold the growth in a local minimum they made.
    Seeded with intel's true closures but started from the chordal estimate through every
    closure (30 % false ones), the set settled at 770 of 785 and 2.3 % of the extent; LM from its
    own closures' initialization, once, at the first settled set: all 785 and 0.014 % (measured)."""
    from slam.backend.consensus import common_closure_noise, consensus
    from slam.backend.robust import chi2_bound

    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    clean = P.optimize(pg)
    extent = P.map_extent(clean.values, False)
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0, information="unit")
    decide = common_closure_noise(dirty)
    odometry, loops = np.flatnonzero(decide.odometry), decide.loop_closures
    true = loops[~np.isin(loops, injected)]
    bent, _ = P.initialize(decide)  # through every closure, the false ones too
    bound = chi2_bound(0.99, decide.dim)

    def reinitialize(closures):
        return P.initialize(decide, edges=np.sort(np.concatenate([odometry, closures])))[0]

    # without the probe: it lets in one false closure here that no test refutes (innovation 2.7 in
    # a loose part of the map), and this test is of the restart alone
    stuck, stuck_values, _ = consensus(decide, true, bent, bound, probe=False)
    kept, values, _ = consensus(decide, true, bent, bound, reinitialize=reinitialize, probe=False)
    assert np.array_equal(kept, true)
    assert P.position_rmse(values, clean.values, False) < 0.001 * extent
    assert P.position_rmse(stuck_values, clean.values, False) > 0.01 * extent  # the minimum is real
    assert len(stuck) < len(true)


def test_the_per_axis_test_runs_on_a_graph_of_two_odometry_chains(tmp_path):
    """A file of two sessions joined only by closures (ais2klinik is one): the per-axis test as on
    one chain for pairs within the first, and pairs whose cycle would cross the break pass."""
    from slam.backend.pcm import pcm_consistency

    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    odometry = np.flatnonzero(pg.odometry)
    cut = odometry[len(odometry) // 2]
    split = tmp_path / "intel-two-sessions.g2o"
    P.save_g2o(split, P.build_graph(pg, np.setdiff1d(np.arange(len(pg.edges)), [cut])), pg.initial)
    two = P.load_g2o(split)
    assert two.odometry_chain[-1] == 1 and len(two.loop_closures) == len(pg.loop_closures)
    whole, parts = pcm_consistency(pg), pcm_consistency(two)
    break_at = pg.edges[cut].max()
    ends = pg.edges[pg.loop_closures]
    before = (ends < break_at).all(axis=1)
    across = (ends.min(axis=1) < break_at) & (ends.max(axis=1) >= break_at)
    assert np.array_equal(parts[np.ix_(before, before)], whole[np.ix_(before, before)])
    assert parts[np.ix_(before, across)].all()
    assert not whole[np.ix_(before, before)].all()  # the test refuses pairs there: it is a test


def test_suspects_left_out_together_are_refuted_as_one_at_a_time():
    """The prune leaves its suspects out together (one re-optimization) rather than one at a time:
    with five false closures of the common noise kept among smallGrid3D's true ones, a group of
    them and three true closures refutes exactly the false ones, as the one-at-a-time test does."""
    from slam.backend.consensus import _leave_out, common_closure_noise
    from slam.backend.robust import chi2_bound

    pg = P.load_g2o(shared_dataset("pose-graphs") / "smallGrid3D.g2o")
    dirty, injected = P.inject_outliers(pg, 5 / len(pg.loop_closures), seed=3, information="unit")
    decide = common_closure_noise(dirty)
    odometry, loops = np.flatnonzero(decide.odometry), decide.loop_closures
    values = P.optimize(decide).values  # every closure kept: the false ones bend the map
    true = loops[~np.isin(loops, injected)]
    suspects = np.concatenate([injected, true[[0, 40, 80]]])
    bound = chi2_bound(0.99, decide.dim)
    group = _leave_out(decide, odometry, loops, values, suspects, bound, 5.0, 100)
    single = _leave_out(decide, odometry, loops, values, suspects, bound, 5.0, 100, one_at_a_time=True)
    assert np.array_equal(np.sort(group[2]), np.sort(injected))
    assert np.array_equal(np.sort(single[2]), np.sort(injected))
    assert np.array_equal(group[0], true) and np.array_equal(single[0], true)
    assert group[3] < single[3]  # fewer LM iterations: one re-optimization, not eight


def test_larger_graphs_take_joint_marginals_a_chunk_of_edges_at_a_time():
    """One Bayes-tree query over the poses of many edges gives each edge's joint marginal, as the
    query of its two poses does (parking-garage: 9,966 unknowns, three chunks)."""
    import gtsam

    from slam.backend import innovation
    from slam.backend.robust import linearized_with_marginal

    pg = P.load_g2o(shared_dataset("pose-graphs") / "parking-garage.g2o")
    values = P.optimize(pg).values
    graph = P.build_graph(pg)
    edges = pg.loop_closures[: 2 * innovation.JOINT_MARGINAL_EDGES + 7]
    assert len(pg.keys) * pg.dim > innovation.SPARSE_COVARIANCE_MAX
    A, e, S = innovation.linearized(pg, graph, values, edges)
    marginals = gtsam.Marginals(graph, values)
    for i, k in enumerate(edges.tolist()):
        A_ref, e_ref, S_ref = linearized_with_marginal(pg.graph.at(k), values, marginals)
        assert np.allclose(A[i], A_ref) and np.allclose(e[i], e_ref)
        np.testing.assert_allclose(S[i], S_ref, rtol=1e-5, atol=1e-8 * np.abs(S_ref).max())


def test_the_prune_bound_holds_the_largest_of_the_kept_closures_as_one_bound_holds_one():
    from scipy.stats import chi2

    from slam.backend.robust import chi2_bound, family_bound

    bound = chi2_bound(0.99, 6)
    assert family_bound(bound, 6, 1) == bound
    bounds = [family_bound(bound, 6, n) for n in (2, 10, 173, 4049)]
    assert np.all(np.diff(bounds) > 0) and bounds[0] > bound
    for n, b in zip((2, 10, 173, 4049), bounds, strict=True):
        assert chi2.cdf(b, 6) ** n == pytest.approx(0.99, rel=1e-9)  # P(the largest of n below it)
    # 4,049 true closures: 1 % are above the per-closure bound, their largest rarely above this one
    draws = np.random.default_rng(0).chisquare(6, size=(200, 4049))
    assert (draws.max(axis=1) > bounds[-1]).mean() < 0.05 and (draws > bound).mean() > 0.009


def test_a_probe_brings_back_true_closures_the_map_relaxed_away_from():
    """smallGrid3D without the 72 true closures that touch poses 50-79: the map relaxes, and every
    one of them misfits it (squared residuals up to 1,800 against the bound 16.8).  Heard under
    Cauchy's kernel with 17 false closures of unit information, all but a few fit the probe's map
    and no false one does (measured 2 and none, three LM iterations)."""
    from slam.backend.consensus import _probe, common_closure_noise
    from slam.backend.g2o import levenberg_marquardt, residual_chi2
    from slam.backend.robust import chi2_bound

    pg = P.load_g2o(shared_dataset("pose-graphs") / "smallGrid3D.g2o")
    clean = P.optimize(pg)
    dirty, injected = P.inject_outliers(pg, 0.1, seed=0, information="unit")
    decide = common_closure_noise(dirty)
    odometry, loops = np.flatnonzero(decide.odometry), pg.loop_closures
    away = ((decide.edges[loops] >= 50) & (decide.edges[loops] < 80)).any(axis=1)
    kept, outside = loops[~away], loops[away]
    bound = chi2_bound(0.99, decide.dim)
    relaxed, _ = levenberg_marquardt(
        P.build_graph(decide, np.sort(np.concatenate([odometry, kept]))), clean.values, 100
    )
    assert (residual_chi2(decide, relaxed)[outside] > bound).all()
    probe, iterations = _probe(decide, odometry, kept, np.union1d(outside, injected), relaxed, bound, 3)
    r2 = residual_chi2(decide, probe)
    assert iterations <= 3
    assert (r2[outside] > bound).sum() <= 5 and (r2[injected] > bound).all()


def test_a_probe_never_hears_again_the_closures_an_earlier_probe_brought_in(monkeypatch):
    """intel with 30 % false closures (seed 1) decided on each closure's own covariance: the same 3
    loose false closures fit every probe's map and left at every growth after it, and the consensus
    went round until its cap (about 3,000 rounds, 400-550 s).  A closure a probe brought in has been
    judged by the Gaussian map: later probes do not hear it, so the probes end (measured 4 of them,
    3 s)."""
    from slam.backend import consensus as C
    from slam.backend.g2o import residual_chi2

    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    dirty, injected = P.inject_outliers(pg, 0.3, seed=1, information="unit")
    heard, fits = [], []
    probe = C._probe

    def recording(pg_, odometry, kept, outside, values, bound, iterations):
        if np.isin(outside, np.concatenate([[], *fits])).any():
            raise AssertionError("a probe heard again a closure an earlier probe brought in")
        if len(heard) == 10:
            raise AssertionError("more than 10 probes")  # the cycle ran to 3,000 rounds
        probed = probe(pg_, odometry, kept, outside, values, bound, iterations)
        heard.append(outside)
        fits.append(outside[residual_chi2(pg_, probed[0])[outside] < bound])
        return probed

    monkeypatch.setattr(C, "_probe", recording)
    result = P.optimize(dirty, robust="pcm", pcm_closure_noise="own")
    assert len(heard) >= 2 and len(np.concatenate(fits)) >= 1  # the probes brought closures in
    assert np.isin(injected, result.outliers).mean() > 0.9


def test_while_the_prune_refutes_all_it_asks_nothing_is_admitted(monkeypatch):
    """smallGrid3D with 50 % false closures (seed 1): the first admission lets in 34 false closures
    with the true ones, and the prune then refutes 3, 6, 12 in a row.  Between two such prunes an
    admission ran on the map the false closures still bent, a converged optimization each (over
    the nine cases of 10/30/50 %: 197 -> 167 innovation queries, 327 -> 300 LM runs, the same
    closures kept; measured)."""
    from slam.backend import consensus as C

    pg = P.load_g2o(shared_dataset("pose-graphs") / "smallGrid3D.g2o")
    clean = P.optimize(pg)
    dirty, injected = P.inject_outliers(pg, 0.5, seed=1, information="unit")
    calls, depth = [], [0]
    leave_out, admissible = C._leave_out, C._admissible

    def prune(pg_, odometry, kept, values, suspects, *args, **kwargs):
        depth[0] += 1
        try:
            result = leave_out(pg_, odometry, kept, values, suspects, *args, **kwargs)
        finally:
            depth[0] -= 1
        if not depth[0]:
            calls.append(("prune", len(suspects), len(result[2])))
        return result

    def admit(pg_, graph, values, outside, *args, **kwargs):
        calls.append(("admit", len(outside), 0))
        return admissible(pg_, graph, values, outside, *args, **kwargs)

    monkeypatch.setattr(C, "_leave_out", prune)
    monkeypatch.setattr(C, "_admissible", admit)
    result = P.optimize(dirty, robust="pcm")
    all_refuted = [i for i, (kind, n, refuted) in enumerate(calls) if kind == "prune" and refuted == n > 0]
    assert len(all_refuted) >= 3
    assert all(calls[i + 1][0] == "prune" for i in all_refuted if i + 1 < len(calls))
    assert np.isin(injected, result.outliers).all()
    assert P.position_rmse(result.values, clean.values, True) <= 0.005 * P.map_extent(clean.values, True)


def test_pcm_holds_torus3d_by_the_closures_it_probes():
    """torus3D with 10 % false closures: the growth by residual left 602 true closures outside
    (1.05 % of the extent) before the probe; now within 0.5 %, >= 98 % of the true closures kept,
    no false one (measured 0.10 %, 0.997)."""
    assert_pcm_holds("torus3D", 0.1, of_extent=0.005, true_lost=0.02)


def test_a_closure_no_testable_pair_supports_is_refuted_and_only_within_its_chains(tmp_path):
    """:func:`slam.backend.pcm.unsupported` counts only the pairs whose cycle closes within the
    chains: on intel cut into two sessions, a closure consistent with none of the closures inside
    the first session is refuted although every pair across the break passes (untested); a group
    in which no closure has a consistent partner is not judged.  ``auto`` takes PCM there too."""
    from slam.backend.pcm import unsupported

    pg = P.load_g2o(shared_dataset("pose-graphs") / "intel.g2o")
    cut = np.flatnonzero(pg.odometry)[len(pg.keys) // 2]
    split = tmp_path / "intel-two-sessions.g2o"
    P.save_g2o(split, P.build_graph(pg, np.setdiff1d(np.arange(len(pg.edges)), [cut])), pg.initial)
    two = P.load_g2o(split)
    ends = two.edges[two.loop_closures]
    before = np.flatnonzero((ends < pg.edges[cut].max()).all(axis=1))
    consistent = np.ones((len(ends), len(ends)), bool)  # as the test leaves untested pairs
    lone = before[3]
    consistent[lone, before], consistent[before, lone] = False, False
    assert unsupported(two, consistent).tolist() == [lone]
    consistent[np.ix_(before, before)] = False  # nobody in the first session agrees with anybody
    np.fill_diagonal(consistent, True)
    assert len(unsupported(two, consistent)) == 0
    assert len(unsupported(pg, np.ones_like(consistent))) == 0
    said = f"{len(ends)} loop closures on {int(two.odometry.sum())} odometry steps in 2 sessions"
    assert P.choose_robust(two) == ("pcm", said)


def test_ais2klinik_refutes_the_false_closures_no_pair_supports_and_no_true_one():
    """ais2klinik, two sessions joined only by closures, 30 % false closures of unit information:
    each false closure is consistent with none of the closures it can be tested against (measured:
    every one of the 484 injected, against 2-400 partners for each true closure); before this rule
    three of them joined, each in a part of the map loose enough for its innovation to pass, and
    bent it by 6.9 % of the extent."""
    from slam.backend.consensus import common_closure_noise
    from slam.backend.pcm import pcm_consistency, unsupported

    pg = P.load_g2o(shared_dataset("pose-graphs") / "ais2klinik.g2o")
    dirty, injected = P.inject_outliers(pg, 0.3, seed=0, information="unit")
    decide = common_closure_noise(dirty)
    refuted = decide.loop_closures[unsupported(decide, pcm_consistency(decide))]
    assert np.isin(refuted, injected).all()
    assert len(refuted) >= 0.95 * len(injected)


def test_marginals_gtsam_calls_indeterminate_come_from_a_sparse_factorization():
    """ais2klinik's clean graph: gtsam's Cholesky calls the system indeterminate (poses tens of
    metres uncertain beside a gauge of 1 mm), SuperLU's pivots do not; the innovations are finite
    and a closure's deleted residual is at least its residual (its leverage is in [0, 1))."""
    from slam.backend import innovation
    from slam.backend.g2o import residual_chi2

    pg = P.load_g2o(shared_dataset("pose-graphs") / "ais2klinik.g2o")
    values = P.optimize(pg).values
    graph = P.build_graph(pg)
    with pytest.raises(RuntimeError, match="Indeterminate"):
        gtsam.Marginals(graph, values)
    edges = pg.loop_closures[::80]
    deleted = innovation.innovations(pg, graph, values, edges, -1.0)
    r2 = residual_chi2(pg, values)[edges]
    assert len(deleted) == len(edges) and np.isfinite(deleted).all()
    assert (deleted >= r2 - 1e-9).all()


def test_pcm_holds_ais2klinik_two_sessions_joined_only_by_closures():
    """ais2klinik (15,115 poses, two sessions) with 10 % false closures: within 0.1 % of the extent,
    every true closure kept, every false one rejected (measured: the clean optimum).  Before the
    unsupported closures were refuted, the marginals taken where gtsam's Cholesky gives up and the
    kept set optimized from its own initialization too, PCM kept 0.57 of the true closures (7.6 %)
    and GNC, then ``auto``'s choice here, bent the map by 9.3 % at 30 %."""
    assert_pcm_holds("ais2klinik", 0.1, of_extent=0.001, true_lost=0.0)
