"""The factor graph: keyframe poses, a prior, odometry and loop-closure factors, and the optimiser.

Everything gtsam is in this module and visible on one page, as in GTSAM's examples:

- variables ``x_i`` (``Pose3``, ``world_T_camera``) for every keyframe;
- a ``PriorFactorPose3`` on ``x_0``;
- ``BetweenFactorPose3`` for odometry between consecutive keyframes, with a diagonal noise
  model that grows with the distance travelled;
- ``BetweenFactorPose3`` for every accepted loop closure, with the PnP covariance wrapped in a
  robust (Huber by default) noise model;
- batch Levenberg-Marquardt, then an outlier gate: the closure with the largest Mahalanobis
  error above a chi-square bound is dropped and the graph re-optimised, until none is left;
- with ``robust_kernel = "gnc"``, graduated non-convexity (``gtsam.GncLMOptimizer``, truncated
  least squares, prior and odometry known inliers) decides the closures first;
- :func:`optimise_incremental` feeds the same factors to iSAM2 keyframe by keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from geometry.se3 import relative
from slam.config import GraphConfig


@dataclass
class Factor:
    """A factor as stored in the map file.

    ``measurement`` is a 4x4 pose (prior: ``world_T_camera``; between: ``a_T_b``) and ``covariance``
    6x6 in gtsam's Pose3 tangent order (rotation, translation).
    """

    kind: str  # "prior" | "odometry" | "loop"
    keys: tuple[int, ...]
    measurement: np.ndarray
    covariance: np.ndarray
    robust: str = "none"
    active: bool = True
    chi2: float = float("nan")


@dataclass
class OptimisationResult:
    poses: list[np.ndarray]
    factors: list[Factor]
    initial_error: float
    final_error: float
    iterations: int
    rejected_loops: list[int] = field(default_factory=list)  # indices into factors


def odometry_covariance(a_T_b: np.ndarray, path_length: float, cfg: GraphConfig) -> np.ndarray:
    """Diagonal covariance of an odometry step of a forward-looking camera on a ground robot.

    Camera axes: x lateral, y down (yaw is a rotation about y), z forward.  Height, roll and pitch
    are nearly fixed for a ground robot and get ``odometry_sigma_planar``.
    """
    d = max(path_length, 1e-3)
    s = np.sqrt(d)
    floor = cfg.odometry_sigma_floor
    sig_rot = [
        cfg.odometry_sigma_planar,
        max(cfg.odometry_sigma_yaw * s, floor / 10),
        cfg.odometry_sigma_planar,
    ]
    sig_t = [
        max(cfg.odometry_sigma_lateral * s, floor),
        cfg.odometry_sigma_planar,
        max(cfg.odometry_sigma_forward * s, floor),
    ]
    return np.diag(np.square(sig_rot + sig_t))


ROBUST_KERNELS = ("none", "huber", "cauchy", "gnc")


def _noise(f: Factor, cfg: GraphConfig) -> gtsam.noiseModel.Base:
    # "gnc" weights the factors itself: its closures keep their Gaussian model.
    gaussian = gtsam.noiseModel.Gaussian.Covariance(f.covariance)
    if f.robust == "huber":
        return gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(cfg.robust_parameter), gaussian
        )
    if f.robust == "cauchy":
        return gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Cauchy.Create(cfg.robust_parameter), gaussian
        )
    return gaussian


def build_graph(factors: list[Factor], cfg: GraphConfig) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        if not f.active:
            continue
        if f.kind == "prior":
            graph.add(gtsam.PriorFactorPose3(X(f.keys[0]), gtsam.Pose3(f.measurement), _noise(f, cfg)))
        else:
            graph.add(
                gtsam.BetweenFactorPose3(
                    X(f.keys[0]), X(f.keys[1]), gtsam.Pose3(f.measurement), _noise(f, cfg)
                )
            )
    return graph


def make_factors(
    odometry_poses: list[np.ndarray],
    path_lengths: list[float],
    loops: list[tuple[int, int, np.ndarray, np.ndarray]],
    cfg: GraphConfig,
) -> list[Factor]:
    """Prior, odometry and loop factors.  ``loops`` holds ``(match, query, match_T_query, cov)``."""
    factors = [Factor("prior", (0,), odometry_poses[0], np.eye(6) * cfg.prior_sigma**2)]
    for i in range(len(odometry_poses) - 1):
        a_T_b = relative(odometry_poses[i], odometry_poses[i + 1])
        cov = odometry_covariance(a_T_b, path_lengths[i + 1] - path_lengths[i], cfg)
        factors.append(Factor("odometry", (i, i + 1), a_T_b, cov))
    for j, i, rel, cov in loops:
        factors.append(Factor("loop", (j, i), rel, cov * cfg.loop_covariance_scale, robust=cfg.robust_kernel))
    return factors


def _values(poses: list[np.ndarray]) -> gtsam.Values:
    values = gtsam.Values()
    for i, T in enumerate(poses):
        values.insert(X(i), gtsam.Pose3(T))
    return values


def _gnc_outliers(factors: list[Factor], values: gtsam.Values, cfg: GraphConfig) -> list[int]:
    """Indices (into ``factors``) of the active loop closures GNC gives a weight below 0.5."""
    active = [k for k, f in enumerate(factors) if f.active]
    graph = build_graph(factors, cfg)  # the graph's factor order is that of ``active``
    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers([n for n, k in enumerate(active) if factors[k].kind != "loop"])
    optimizer = gtsam.GncLMOptimizer(graph, values, params)
    # A closure is an inlier while its whitened error is within the chi-square bound.
    optimizer.setInlierCostThresholds(cfg.outlier_chi2 / 2.0)
    optimizer.optimize()
    weights = np.asarray(optimizer.getWeights())
    return [k for n, k in enumerate(active) if factors[k].kind == "loop" and weights[n] < 0.5]


def optimise(factors: list[Factor], initial: list[np.ndarray], cfg: GraphConfig) -> OptimisationResult:
    """Levenberg-Marquardt from ``initial`` with the loop-closure outlier gate (and GNC first if asked)."""
    if cfg.robust_kernel not in ROBUST_KERNELS:
        raise ValueError(f"unknown robust_kernel {cfg.robust_kernel!r}; choose one of {ROBUST_KERNELS}")
    values = _values(initial)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    initial_error = build_graph(factors, cfg).error(values)
    rejected: list[int] = []
    if cfg.robust_kernel == "gnc" and any(f.kind == "loop" and f.active for f in factors):
        for k in _gnc_outliers(factors, values, cfg):
            factors[k].active = False
            rejected.append(k)
    iterations = 0
    while True:
        graph = build_graph(factors, cfg)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = optimizer.optimize()
        iterations += optimizer.iterations()
        worst, worst_chi2 = None, cfg.outlier_chi2
        for k, f in enumerate(factors):
            if f.kind == "prior":
                continue
            a, b = result.atPose3(X(f.keys[0])), result.atPose3(X(f.keys[1]))
            err = gtsam.Pose3.Logmap(gtsam.Pose3(f.measurement).between(a.between(b)))
            f.chi2 = float(err @ np.linalg.solve(f.covariance, err))
            if f.kind == "loop" and f.active and f.chi2 > worst_chi2:
                worst, worst_chi2 = k, f.chi2
        if worst is None:
            break
        factors[worst].active = False
        rejected.append(worst)
    poses = [result.atPose3(X(i)).matrix() for i in range(len(initial))]
    return OptimisationResult(poses, factors, initial_error, graph.error(result), iterations, rejected)


def optimise_incremental(
    factors: list[Factor], initial: list[np.ndarray], cfg: GraphConfig
) -> list[np.ndarray]:
    """iSAM2 over the active factors, adding keyframe ``i`` with every factor whose newest key is ``i``.

    Each new pose is initialised from the previous estimate composed with the initial relative
    motion (the odometry).  Returns the final estimate of every pose.
    """
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.01)
    isam = gtsam.ISAM2(params)
    by_newest: dict[int, list[Factor]] = {}
    for f in factors:
        if f.active:
            by_newest.setdefault(max(f.keys), []).append(f)
    estimate = None
    for i in range(len(initial)):
        graph = build_graph(by_newest.get(i, []), cfg)
        values = gtsam.Values()
        if i == 0:
            values.insert(X(0), gtsam.Pose3(initial[0]))
        else:
            guess = estimate.atPose3(X(i - 1)).matrix() @ relative(initial[i - 1], initial[i])
            values.insert(X(i), gtsam.Pose3(guess))
        isam.update(graph, values)
        estimate = isam.calculateEstimate()
    isam.update()  # one more relinearisation pass once everything is in
    estimate = isam.calculateEstimate()
    return [estimate.atPose3(X(i)).matrix() for i in range(len(initial))]


def write_g2o(factors: list[Factor], poses: list[np.ndarray], path: str) -> None:
    """Write the active graph and ``poses`` in g2o format (readable by g2o and gtsam.readG2o)."""
    values = gtsam.Values()
    for i, T in enumerate(poses):
        values.insert(i, gtsam.Pose3(T))
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        if f.active and f.kind != "prior":
            noise = gtsam.noiseModel.Gaussian.Covariance(f.covariance)
            graph.add(gtsam.BetweenFactorPose3(f.keys[0], f.keys[1], gtsam.Pose3(f.measurement), noise))
    gtsam.writeG2o(graph, values, path)
