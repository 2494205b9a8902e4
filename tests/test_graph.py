"""The factor graph: odometry alone reproduces odometry; a correct loop closure removes drift."""

import itertools

import numpy as np
import pytest

from geometry.se3 import body_T_camera, invert, planar_pose, pose_distance, relative
from slam.backend.graph import make_factors, optimize, optimize_incremental
from slam.config import GraphConfig

CAM = body_T_camera(1.2)


def square_loop(n_side: int = 10, side: float = 4.0) -> list[np.ndarray]:
    """Camera poses of a robot driving a square twice around (true poses)."""
    poses = []
    step = side / n_side
    x = y = yaw = 0.0
    for _ in range(2):
        for _ in range(4):
            for _ in range(n_side):
                poses.append(planar_pose(x, y, yaw) @ CAM)
                x += step * np.cos(yaw)
                y += step * np.sin(yaw)
            yaw += np.pi / 2
    poses.append(planar_pose(x, y, yaw) @ CAM)
    return poses


def drifted(true: list[np.ndarray], yaw_bias: float) -> list[np.ndarray]:
    """Integrate the true relative motions with a heading bias per step (odometry drift)."""
    out = [true[0]]
    bias = invert(CAM) @ planar_pose(0, 0, yaw_bias) @ CAM
    for a, b in itertools.pairwise(true):
        out.append(out[-1] @ relative(a, b) @ bias)
    return out


def path_lengths(poses):
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in itertools.pairwise(poses)]
    return list(np.concatenate([[0.0], np.cumsum(steps)]))


def position_rmse(a, b):
    return float(np.sqrt(np.mean([np.sum((x[:3, 3] - y[:3, 3]) ** 2) for x, y in zip(a, b, strict=True)])))


def test_odometry_only_graph_reproduces_odometry():
    true = square_loop()
    odo = drifted(true, 0.01)
    factors = make_factors(odo, path_lengths(odo), [], GraphConfig())
    # Start away from the answer: the optimizer must pull the poses back onto the odometry chain.
    rng = np.random.default_rng(0)
    initial = [T @ planar_pose(*rng.normal(0, 0.05, 2), rng.normal(0, 0.02)) for T in odo]
    result = optimize(factors, initial, GraphConfig())
    assert position_rmse(result.poses, odo) < 1e-4
    assert result.final_error < 1e-6


def test_one_correct_loop_closure_removes_injected_drift():
    true = square_loop()
    odo = drifted(true, 0.003)  # 14 deg of heading drift over the two laps
    drift_before = position_rmse(odo, true)
    assert drift_before > 0.3
    # The end of lap 2 sees the start again: the true relative pose, with a realistic covariance.
    i, j = 80, 0
    rel = relative(true[j], true[i])
    cov = np.diag([1e-4] * 3 + [1e-3] * 3)
    factors = make_factors(odo, path_lengths(odo), [(j, i, rel, cov)], GraphConfig())
    result = optimize(factors, odo, GraphConfig())
    assert not result.rejected_loops
    end_err, end_ang = pose_distance(result.poses[i], true[i])
    assert end_err < 0.05 and end_ang < 2.0
    assert position_rmse(result.poses, true) < 0.2 * drift_before


def test_outlier_gate_rejects_a_wrong_closure():
    true = square_loop()
    odo = drifted(true, 0.002)
    good = (0, 80, relative(true[0], true[80]), np.diag([1e-4] * 3 + [1e-3] * 3))
    # A closure to the wrong corner: 4 m off (a look-alike door elsewhere).
    wrong = (10, 50, relative(true[20], true[50]), np.diag([1e-4] * 3 + [1e-3] * 3))
    factors = make_factors(odo, path_lengths(odo), [good, wrong], GraphConfig())
    result = optimize(factors, odo, GraphConfig())
    loops = [k for k, f in enumerate(result.factors) if f.kind == "loop"]
    assert result.rejected_loops == [loops[1]]
    assert result.factors[loops[0]].active
    assert position_rmse(result.poses, true) < position_rmse(odo, true)


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
def test_robust_kernels_build(kernel):
    true = square_loop(n_side=3)
    cfg = GraphConfig(robust_kernel=kernel)
    factors = make_factors(
        true, path_lengths(true), [(0, 12, relative(true[0], true[12]), np.eye(6) * 1e-3)], cfg
    )
    result = optimize(factors, true, cfg)
    assert result.final_error < 1e-6


def _hallway_like():
    true = square_loop()
    odo = drifted(true, 0.003)
    cov = np.diag([1e-4] * 3 + [1e-3] * 3)
    good = [(j, j + 40, relative(true[j], true[j + 40]), cov) for j in range(0, 40, 5)]
    return true, odo, good, cov


@pytest.mark.parametrize("kernel", ["huber", "gnc"])
def test_a_wrong_closure_between_look_alike_doors_leaves_the_map_unchanged(kernel):
    true, odo, good, cov = _hallway_like()
    cfg = GraphConfig(robust_kernel=kernel)
    clean = optimize(make_factors(odo, path_lengths(odo), good, cfg), odo, cfg)
    # Keyframe 62 "recognizes" keyframe 25: the same door 1 m further along (a look-alike).
    door = invert(CAM) @ planar_pose(1.0, 0.0, 0.0) @ CAM
    wrong = (25, 62, relative(true[25], true[62]) @ door, cov)
    result = optimize(make_factors(odo, path_lengths(odo), [*good, wrong], cfg), odo, cfg)
    loops = [k for k, f in enumerate(result.factors) if f.kind == "loop"]
    assert result.rejected_loops == [loops[-1]]
    assert position_rmse(result.poses, clean.poses) < 0.01


def test_isam2_ends_at_the_batch_solution():
    _, odo, good, _ = _hallway_like()
    cfg = GraphConfig()
    batch = optimize(make_factors(odo, path_lengths(odo), good, cfg), odo, cfg)
    incremental = optimize_incremental(make_factors(odo, path_lengths(odo), good, cfg), odo, cfg)
    assert incremental.optimizer == "isam2" and incremental.rejected_loops == []
    assert position_rmse(incremental.poses, batch.poses) < 0.01


def test_isam2_gates_a_wrong_closure_when_it_arrives():
    true, odo, good, cov = _hallway_like()
    cfg = GraphConfig(optimizer="isam2")
    clean = optimize(make_factors(odo, path_lengths(odo), good, cfg), odo, cfg)
    door = invert(CAM) @ planar_pose(1.0, 0.0, 0.0) @ CAM
    wrong = (25, 62, relative(true[25], true[62]) @ door, cov)
    result = optimize(make_factors(odo, path_lengths(odo), [*good, wrong], cfg), odo, cfg)
    loops = [k for k, f in enumerate(result.factors) if f.kind == "loop"]
    assert result.rejected_loops == [loops[-1]] and not result.factors[loops[-1]].active
    assert position_rmse(result.poses, clean.poses) < 0.01


def test_chordal_start_is_chosen_and_reaches_the_same_optimum():
    _, odo, good, _ = _hallway_like()
    auto = optimize(make_factors(odo, path_lengths(odo), good, GraphConfig()), odo, GraphConfig())
    cfg = GraphConfig(init="odometry")
    from_odometry = optimize(make_factors(odo, path_lengths(odo), good, cfg), odo, cfg)
    assert auto.init == "chordal" and from_odometry.init == "odometry"
    # The chordal start already spreads the heading drift over the loop.  Measured: graph error 10.2
    # at the chordal start against 73.7 at odometry, 2 LM iterations against 4, same optimum 7.30.
    assert auto.initial_error < 0.2 * from_odometry.initial_error
    assert auto.iterations < from_odometry.iterations
    assert auto.final_error == pytest.approx(from_odometry.final_error, rel=1e-3)
    assert position_rmse(auto.poses, from_odometry.poses) < 1e-3
    with pytest.raises(ValueError, match="unknown init 'best'"):
        optimize(make_factors(odo, path_lengths(odo), good, cfg), odo, GraphConfig(init="best"))


def _wrong_closures(true, cov):
    """Closures a look-alike place would give: the same door 1 m further along, the wrong corner
    (4 m off), and a match to a keyframe half a lap away measured as if it were the same place."""
    door = invert(CAM) @ planar_pose(1.0, 0.0, 0.0) @ CAM
    return [
        (25, 62, relative(true[25], true[62]) @ door, cov),
        (10, 50, relative(true[20], true[50]), cov),
        (5, 66, relative(true[5], true[45]), cov),
    ]


def test_pcm_rejects_injected_wrong_closures_in_a_run():
    from slam.backend.pcm import consistent_closures

    true, odo, good, cov = _hallway_like()
    cfg = GraphConfig(robust_kernel="pcm")
    clean = optimize(make_factors(odo, path_lengths(odo), good, cfg), odo, cfg)
    assert clean.rejected_loops == []  # PCM keeps every true closure of a clean run
    factors = make_factors(odo, path_lengths(odo), [*good, *_wrong_closures(true, cov)], cfg)
    loops = [k for k, f in enumerate(factors) if f.kind == "loop"]
    # PCM alone (before any optimization) keeps exactly the true closures ...
    assert consistent_closures(factors, cfg.outlier_chi2) == loops[: len(good)]
    result = optimize(factors, odo, cfg)
    # ... and the run's graph drops the wrong ones for good (none fits the optimum to come back)
    assert sorted(result.rejected_loops) == loops[len(good) :]
    assert all(result.factors[k].active for k in loops[: len(good)])
    assert position_rmse(result.poses, clean.poses) < 1e-3
    assert position_rmse(result.poses, true) < position_rmse(odo, true)
    with pytest.raises(ValueError, match="batch-only"):
        optimize(factors, odo, GraphConfig(robust_kernel="pcm", optimizer="isam2"))


def _two_sessions(second_yaw_bias: float, cfg: GraphConfig):
    """A run over the square, then a second one with its own drift and no odometry to the first:
    five relocalizations join them, the last one wrong (the same door 1 m further along).  The
    factors as a joined multi-session map holds them, and the odometry of both, the second
    placed by the first relocalization."""
    from slam.types import Factor

    true, odo, good, cov = _hallway_like()
    n = len(true)
    second_odo = drifted(true, second_yaw_bias)
    factors = make_factors(odo, path_lengths(odo), good, cfg)
    for f in make_factors(second_odo, path_lengths(second_odo), [], cfg)[1:]:  # no prior: joined
        factors.append(Factor(f.kind, tuple(k + n for k in f.keys), f.measurement, f.covariance, f.robust))
    door = invert(CAM) @ planar_pose(1.0, 0.0, 0.0) @ CAM
    links = [(i, i, np.eye(4)) for i in (0, 20, 40, 60)] + [(30, 70, relative(true[30], true[70]) @ door)]
    for old, new, rel in links:
        factors.append(Factor("relocalization", (old, n + new), rel, cov * cfg.loop_covariance_scale, "pcm"))
    start = [*odo, *(odo[0] @ invert(second_odo[0]) @ T for T in second_odo)]
    return true, second_odo, factors, start


@pytest.mark.parametrize("second_yaw_bias", [0.001, -0.002])
def test_pcm_over_two_sessions_tests_the_relocalizations_against_each_other(second_yaw_bias):
    from slam.backend.pcm import consistent_closures

    cfg = GraphConfig(robust_kernel="pcm")
    true, second_odo, factors, start = _two_sessions(second_yaw_bias, cfg)
    n = len(true)
    closures = [k for k, f in enumerate(factors) if f.kind in ("loop", "relocalization")]
    relocalizations = closures[-5:]
    kept = consistent_closures(factors, cfg.outlier_chi2)
    assert relocalizations[-1] not in kept and set(closures[:-5]) <= set(kept)
    if second_yaw_bias < 0:
        # Drifts in opposite directions (0.2 rad apart after 40 keyframes), beyond the odometry
        # noise model: the pairwise test refuses the true pairs 40 or more keyframes apart
        # (measured: 0-40, 0-60, 20-60), and the clique drops two true ones (at 0 and 20) ...
        assert len(set(relocalizations[:-1]) - set(kept)) == 2
    else:
        assert kept == closures[:-1]
    # ... which come back once they fit the optimum; the wrong one stays out.
    result = optimize(factors, start, cfg)
    assert result.rejected_loops == [relocalizations[-1]]
    # measured: 0.05 m against the second odometry's 0.11 m (bias 0.001) and 0.22 m (-0.002)
    assert position_rmse(result.poses[n:], true) < 0.6 * position_rmse(second_odo, true)


@pytest.mark.parametrize("second_yaw_bias", [0.001, -0.002])
def test_a_relocalization_no_other_agrees_with_is_never_offered_back(second_yaw_bias, monkeypatch):
    """Of the five relocalizations joining the sessions, the wrong one is consistent with none of
    the other four, each of which agrees with another: ``pcm.unsupported``'s case, so the run never
    re-admits it, as ``slam optimize`` never does (a loose map gives a false closure a small
    innovation); the true ones the clique dropped are still offered and come back."""
    import slam.backend.graph as G
    from slam.backend.pcm import clique_and_unsupported

    cfg = GraphConfig(robust_kernel="pcm")
    _, _, factors, start = _two_sessions(second_yaw_bias, cfg)
    relocalizations = [k for k, f in enumerate(factors) if f.kind == "relocalization"]
    clique, unsupported = clique_and_unsupported(factors, cfg.outlier_chi2)
    assert unsupported == [relocalizations[-1]]
    offered = []
    fitting = G._fitting

    def recording(factors_, candidates, *args):
        offered.extend(candidates)
        return fitting(factors_, candidates, *args)

    monkeypatch.setattr(G, "_fitting", recording)
    result = G.optimize(factors, start, cfg)
    assert relocalizations[-1] not in offered
    assert set(relocalizations[:-1]) - set(clique) <= set(offered)
    assert result.rejected_loops == [relocalizations[-1]]
