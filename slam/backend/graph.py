"""The factor graph: keyframe poses, a prior, odometry and loop-closure factors, and the optimizer.

Everything gtsam is in this module and visible on one page, as in GTSAM's examples (the robust
treatment of loop closures in :mod:`slam.backend.robust`, which ``slam optimize`` shares):

- variables ``x_i`` (``Pose3``, ``world_T_camera``) for every keyframe;
- a ``PriorFactorPose3`` on ``x_0``;
- ``BetweenFactorPose3`` for odometry between consecutive keyframes, with a diagonal noise
  model that grows with the distance travelled;
- ``BetweenFactorPose3`` for every accepted loop closure, with the PnP covariance wrapped in a
  robust (Huber by default) noise model;
- an initial estimate from chordal relaxation (``gtsam.InitializePose3``), or from odometry;
- batch Levenberg-Marquardt, then an outlier gate: the closure with the largest Mahalanobis
  error above a chi-square bound is dropped and the graph re-optimized, until none is left;
- with ``robust_kernel = "gnc"``, graduated non-convexity (``gtsam.GncLMOptimizer``, truncated
  least squares, prior and odometry known inliers) decides the closures first; with ``"pcm"``,
  pairwise consistency maximization (:func:`slam.backend.pcm.clique_and_unsupported`) does, and
  the closures it left out whose innovation fits the optimum come back (not those no testable pair
  supports);
- :func:`optimize_incremental` feeds the same factors to iSAM2 keyframe by keyframe, gating each
  loop closure with the same bound when it arrives.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from geometry.compat import renamed_attributes
from geometry.se3 import relative, rotation_angle
from slam.backend.pcm import clique_and_unsupported
from slam.backend.robust import KERNELS, gnc_optimizer, linearized_with_marginal, noise_model
from slam.config import CHOICES, GraphConfig
from slam.types import Factor

LOOP_KINDS = ("loop", "relocalization")  # gated as loop closures


@dataclass
class OptimizationResult:
    poses: list[np.ndarray]
    factors: list[Factor]
    initial_error: float
    final_error: float
    iterations: int
    rejected_loops: list[int] = field(default_factory=list)  # indices into factors
    init: str = "odometry"  # the initial estimate used: "chordal" or "odometry"
    optimizer: str = "batch"
    values: gtsam.Values | None = field(default=None, repr=False)  # the optimum, every variable


#: ``GraphConfig.odometry_model``: "ground" (a wheeled robot's camera), "visual" (6-DoF odometry
#: estimated from the cameras), "auto" (decided by the odometry source, :func:`odometry_model_for`).
ODOMETRY_MODELS = CHOICES[("graph", "odometry_model")]
#: The ``--odometry`` sources that estimate the motion from the sequence's own cameras.
VISUAL_ODOMETRY = ("rgbd", "rgbd-dense", "stereo")


def odometry_model_for(cfg: GraphConfig, odometry_source: str | None) -> str:
    """``cfg.odometry_model`` with "auto" resolved: "visual" for odometry estimated from the
    cameras (a hand-held camera or a drone rolls and pitches; so does the estimate's error),
    "ground" otherwise (wheel odometry, ground truth with noise)."""
    if cfg.odometry_model not in ODOMETRY_MODELS:
        raise ValueError(
            f"unknown [graph] odometry_model {cfg.odometry_model!r}; choose one of {ODOMETRY_MODELS}"
        )
    if cfg.odometry_model != "auto":
        return cfg.odometry_model
    name = (odometry_source or "").split("?")[0]
    return "visual" if name in VISUAL_ODOMETRY else "ground"


def odometry_covariance(a_T_b: np.ndarray, path_length: float, cfg: GraphConfig) -> np.ndarray:
    """Diagonal covariance of an odometry step (rotation first, gtsam's order).

    "ground" (``cfg.odometry_model``): a forward-looking camera on a ground robot.  Camera axes: x
    lateral, y down (yaw is a rotation about y), z forward.  Height, roll and pitch are nearly
    fixed for a ground robot and get ``odometry_sigma_planar``.  "visual": odometry estimated from
    images errs in all six degrees of freedom alike, in proportion to the motion of the step:
    every rotation sigma is ``odometry_sigma_visual`` of the step's angle (``odometry_sigma_floor``
    / 10 radians at least), every translation sigma that fraction of its length
    (``odometry_visual_floor_m`` at least).  ("auto" is resolved by :func:`odometry_model_for`
    before; here it means "ground".)
    """
    floor = cfg.odometry_sigma_floor
    if cfg.odometry_model == "visual":
        angle = rotation_angle(a_T_b)
        dist = float(np.linalg.norm(a_T_b[:3, 3]))
        sig_r = max(cfg.odometry_sigma_visual * angle, floor / 10)
        sig_d = max(cfg.odometry_sigma_visual * dist, cfg.odometry_visual_floor_m)
        return np.diag(np.square([sig_r] * 3 + [sig_d] * 3))
    d = max(path_length, 1e-3)
    s = np.sqrt(d)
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


ROBUST_KERNELS = KERNELS  # slam.backend.robust: "none", "huber", "cauchy", "gnc", "pcm", "auto"
INITIALIZATIONS = CHOICES[("graph", "init")]  # "auto", "chordal", "odometry"
OPTIMIZERS = CHOICES[("graph", "optimizer")]  # "batch", "isam2"


def _noise(f: Factor, cfg: GraphConfig, robust: bool = True) -> gtsam.noiseModel.Base:
    # "gnc" and "pcm" decide the closures themselves: their closures keep their Gaussian model.
    gaussian = gtsam.noiseModel.Gaussian.Covariance(f.covariance)
    kernel = run_kernel(cfg) if f.robust == "auto" else f.robust
    return noise_model(kernel, cfg.robust_parameter, gaussian) if robust else gaussian


def run_kernel(cfg: GraphConfig) -> str:
    """``cfg.robust_kernel``, with ``auto`` resolved for a run: ``pcm`` with the batch optimizer
    (what ``slam optimize --robust auto`` takes for a graph with odometry), ``huber`` with iSAM2,
    for which PCM, a batch method, is not available."""
    if cfg.robust_kernel != "auto":
        return cfg.robust_kernel
    return "pcm" if cfg.optimizer == "batch" else "huber"


def build_graph(factors: list[Factor], cfg: GraphConfig, robust: bool = True) -> gtsam.NonlinearFactorGraph:
    """The active factors; ``robust=False`` gives every factor its plain Gaussian noise model."""
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        if not f.active:
            continue
        noise = _noise(f, cfg, robust)
        if f.kind == "prior":
            graph.add(gtsam.PriorFactorPose3(X(f.keys[0]), gtsam.Pose3(f.measurement), noise))
        else:
            graph.add(gtsam.BetweenFactorPose3(X(f.keys[0]), X(f.keys[1]), gtsam.Pose3(f.measurement), noise))
    return graph


def make_factors(
    odometry_poses: list[np.ndarray],
    path_lengths: list[float],
    loops: list[tuple[int, int, np.ndarray, np.ndarray]],
    cfg: GraphConfig,
    hypotheses: list[int] | None = None,
) -> list[Factor]:
    """Prior, odometry and loop factors.  ``loops`` holds ``(match, query, match_T_query, cov)``;
    ``hypotheses``, when given, the index of the loop hypothesis each comes from (``Factor.hypothesis``)."""
    if hypotheses is not None and len(hypotheses) != len(loops):
        raise ValueError(f"{len(loops)} loops but {len(hypotheses)} hypothesis ids")
    factors = [Factor("prior", (0,), odometry_poses[0], np.eye(6) * cfg.prior_sigma**2)]
    for i in range(len(odometry_poses) - 1):
        a_T_b = relative(odometry_poses[i], odometry_poses[i + 1])
        cov = odometry_covariance(a_T_b, path_lengths[i + 1] - path_lengths[i], cfg)
        factors.append(Factor("odometry", (i, i + 1), a_T_b, cov))
    for n, (j, i, rel, cov) in enumerate(loops):
        factors.append(Factor("loop", (j, i), rel, cov * cfg.loop_covariance_scale, robust=cfg.robust_kernel,
                              hypothesis=None if hypotheses is None else hypotheses[n]))  # fmt: skip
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
    known = [n for n, k in enumerate(active) if factors[k].kind not in LOOP_KINDS]
    # A closure is an inlier while its whitened error is within the chi-square bound.
    optimizer = gnc_optimizer(graph, values, known, cost_threshold=cfg.outlier_chi2 / 2.0)
    optimizer.optimize()
    weights = np.asarray(optimizer.getWeights())
    return [k for n, k in enumerate(active) if factors[k].kind in LOOP_KINDS and weights[n] < 0.5]


def _pcm_outliers(factors: list[Factor], cfg: GraphConfig) -> tuple[list[int], list[int]]:
    """Indices (into ``factors``) of the active loop closures outside PCM's largest consistent set,
    pairs tested with the gate's bound ``cfg.outlier_chi2``: those that may come back, and those no
    testable pair supports (:func:`slam.backend.pcm.unsupported`), which never do: where the map is
    loose, a false closure's innovation is small, and once in, it bends the map."""
    clique, unsupported = clique_and_unsupported(factors, cfg.outlier_chi2, LOOP_KINDS)
    kept, refuted = set(clique), set(unsupported)
    outside = [k for k, f in enumerate(factors) if f.kind in LOOP_KINDS and f.active and k not in kept]
    return [k for k in outside if k not in refuted], [k for k in outside if k in refuted]


def _fitting(
    factors: list[Factor],
    candidates: list[int],
    values: gtsam.Values,
    cfg: GraphConfig,
    extra: gtsam.NonlinearFactorGraph | None,
) -> list[int]:
    """The ``candidates`` (closures outside the graph) whose innovation at ``values``, the optimum
    of the active factors and ``extra``, is within ``cfg.outlier_chi2`` (see :func:`_innovation`)."""
    if not candidates:
        return []
    graph = build_graph(factors, cfg, robust=False)
    if extra is not None:
        graph.push_back(extra)
    marginals = gtsam.Marginals(graph, values)
    return [k for k in candidates if _innovation(factors[k], values, marginals) <= cfg.outlier_chi2]


def initial_estimate(
    factors: list[Factor], odometry_poses: list[np.ndarray], cfg: GraphConfig
) -> tuple[gtsam.Values, str]:
    """The initial estimate ``cfg.init`` asks for over the active factors, and which one it is.

    ``chordal``: ``gtsam.InitializePose3.initialize`` (chordal relaxation of the rotations, then the
    translations) on the plain Gaussian graph; ``odometry``: the odometry poses; ``auto``: chordal,
    unless gtsam fails, returns non-finite poses, or a start with a higher graph error than odometry.
    """
    if cfg.init not in INITIALIZATIONS:
        raise ValueError(f"unknown init {cfg.init!r}; choose one of {INITIALIZATIONS}")
    odometry = _values(odometry_poses)
    if cfg.init == "odometry":
        return odometry, "odometry"
    gaussian = build_graph(factors, cfg, robust=False)
    try:
        chordal = gtsam.InitializePose3.initialize(gaussian)
        error = gaussian.error(chordal)
        if not np.isfinite(error):
            raise RuntimeError("non-finite poses")
    except RuntimeError:
        if cfg.init == "chordal":
            raise
        return odometry, "odometry"
    if cfg.init == "auto" and error > gaussian.error(odometry):
        return odometry, "odometry"
    return chordal, "chordal"


def _gate(factors: list[Factor], values: gtsam.Values, candidates: list[int], cfg: GraphConfig) -> int | None:
    """Update every between factor's ``chi2`` at ``values``; the candidate loop closure with the
    largest one above ``cfg.outlier_chi2``, if any."""
    worst, worst_chi2, candidates = None, cfg.outlier_chi2, set(candidates)
    for k, f in enumerate(factors):
        if f.kind == "prior" or not all(values.exists(X(key)) for key in f.keys):
            continue
        a, b = values.atPose3(X(f.keys[0])), values.atPose3(X(f.keys[1]))
        err = gtsam.Pose3.Logmap(gtsam.Pose3(f.measurement).between(a.between(b)))
        f.chi2 = float(err @ np.linalg.solve(f.covariance, err))
        if k in candidates and f.active and f.chi2 > worst_chi2:
            worst, worst_chi2 = k, f.chi2
    return worst


def optimize(
    factors: list[Factor],
    initial: list[np.ndarray],
    cfg: GraphConfig,
    extra: gtsam.NonlinearFactorGraph | None = None,
    start: list[np.ndarray] | None = None,
    extra_values: gtsam.Values | None = None,
) -> OptimizationResult:
    """Optimize with the loop-closure outlier gate (and GNC or PCM first if asked); ``initial`` is
    odometry.

    ``cfg.robust_kernel``: ``huber``, ``cauchy``, ``none``: the closures' noise model; ``gnc``: GNC
    from odometry drops the closures it weighs below 0.5; ``pcm``: the closures outside PCM's
    largest consistent set leave, and each time the gated optimum is reached those of them whose
    innovation there is within ``cfg.outlier_chi2`` come back (PCM's pairwise test refuses true
    pairs where drift exceeds the odometry noise model) and the graph is re-optimized from it;
    those no testable pair supports (:func:`slam.backend.pcm.unsupported`) never come back, as in
    ``slam optimize``.  The gate runs in every case.  Re-admission is why the clique's refusals
    cost nothing: a true closure the clique dropped fits the gated optimum and comes back, a false
    one does not fit it and stays out (figures: ``docs/benchmarks.md`` section 5); a true closure
    that agrees with none of the closures it can be tested against (drift beyond the odometry's
    noise model on every pair) is lost (the demo and the TUM piece lose none).

    ``extra``: further factors, trusted (the wall-line factors, the wall-plane factors);
    ``start``: the initial estimate to use instead of ``cfg.init``'s (the wall-tracked poses);
    ``extra_values``: initial values of variables other than the poses that ``extra`` uses (the
    walls' ``OrientedPlane3``).  ``OptimizationResult.values`` holds the optimum of all of them.
    ``cfg.optimizer == "isam2"`` hands over to :func:`optimize_incremental`.
    """
    if cfg.robust_kernel not in ROBUST_KERNELS:
        raise ValueError(f"unknown robust_kernel {cfg.robust_kernel!r}; choose one of {ROBUST_KERNELS}")
    if cfg.optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {cfg.optimizer!r}; choose one of {OPTIMIZERS}")
    cfg = dataclasses.replace(cfg, robust_kernel=run_kernel(cfg))
    if cfg.optimizer == "isam2":
        if extra is not None and extra.size():
            raise ValueError("wall-line factors need the batch optimizer; use --optimizer batch")
        return optimize_incremental(factors, initial, cfg)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    rejected: list[int] = []
    left_out: list[int] = []  # by PCM, until they fit the optimum
    if cfg.robust_kernel == "gnc" and any(f.kind in LOOP_KINDS and f.active for f in factors):
        # From odometry, GNC's known inliers: a chordal start through unvetted closures is bent.
        for k in _gnc_outliers(factors, _values(initial), cfg):
            factors[k].active = False
            rejected.append(k)
    if cfg.robust_kernel == "pcm":
        left_out, refuted = _pcm_outliers(factors, cfg)
        for k in left_out + refuted:
            factors[k].active = False
            rejected.append(k)
    if start is not None:
        values, used = _values(start), "tracked"
    else:
        values, used = initial_estimate(factors, initial, cfg)
    if extra_values is not None:
        values.insert(extra_values)

    def full_graph() -> gtsam.NonlinearFactorGraph:
        graph = build_graph(factors, cfg)
        if extra is not None:
            graph.push_back(extra)
        return graph

    initial_error = full_graph().error(values)
    loops = [k for k, f in enumerate(factors) if f.kind in LOOP_KINDS]
    iterations = 0
    while True:
        graph = full_graph()
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = optimizer.optimize()
        iterations += optimizer.iterations()
        worst = _gate(factors, result, loops, cfg)
        if worst is None:
            back = _fitting(factors, left_out, result, cfg, extra)  # PCM's, fitting the optimum now
            if not back:
                break
            for k in back:
                factors[k].active = True
                rejected.remove(k)
                left_out.remove(k)
            values = result
            continue
        factors[worst].active = False
        rejected.append(worst)
        if used == "chordal":  # the rejected closure bent the chordal start too
            values, used = initial_estimate(factors, initial, cfg)
            if extra_values is not None:
                values.insert(extra_values)
    poses = [result.atPose3(X(i)).matrix() for i in range(len(initial))]
    return OptimizationResult(
        poses, factors, initial_error, graph.error(result), iterations, rejected, used, values=result
    )


def optimize_incremental(
    factors: list[Factor], initial: list[np.ndarray], cfg: GraphConfig
) -> OptimizationResult:
    """iSAM2 over the active factors, adding keyframe ``i`` with every factor whose newest key is ``i``.

    Each new pose is initialized from the previous estimate composed with the odometry.  A loop
    closure is gated when it arrives by its *innovation*: its Mahalanobis distance from the current
    estimate under its covariance plus that of the prediction (the joint marginal of its two poses),
    as an EKF gates a measurement; one whose innovation exceeds ``cfg.outlier_chi2`` never enters.
    (The residual after adding it would not do: the first closure of a lap must absorb the lap's
    drift alone and is judged too harshly.)  At the end the batch gate runs on the iSAM2 estimate,
    removing closures from iSAM2, so that the result is the batch one.  GNC and PCM are batch-only.
    """
    cfg = dataclasses.replace(cfg, robust_kernel=run_kernel(cfg))
    if cfg.robust_kernel in ("gnc", "pcm"):
        raise ValueError(
            f"robust_kernel {cfg.robust_kernel!r} is batch-only: use huber, cauchy or none with isam2"
        )
    # gtsam's defaults (relinearize every 10th step, variables whose step exceeds 0.01, wildfire
    # 0.001) stall short of the batch optimum on a loop-closing run; relinearizing every step at
    # a threshold of 1e-4 reaches it (the batch and iSAM2 tests compare the two).
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-4)
    params.relinearizeSkip = 1
    params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(1e-6))
    isam = gtsam.ISAM2(params)
    by_newest: dict[int, list[int]] = {}
    for k, f in enumerate(factors):
        if f.active:
            by_newest.setdefault(max(f.keys), []).append(k)
    estimate, slot, rejected = gtsam.Values(), {}, []
    initial_error = build_graph(factors, cfg).error(_values(initial))
    for i in range(len(initial)):
        new = by_newest.get(i, [])
        values = gtsam.Values()
        if i == 0:
            values.insert(X(0), gtsam.Pose3(initial[0]))
        else:
            guess = estimate.atPose3(X(i - 1)).matrix() @ relative(initial[i - 1], initial[i])
            values.insert(X(i), gtsam.Pose3(guess))
        steps = [k for k in new if factors[k].kind not in LOOP_KINDS]
        update = isam.update(build_graph([factors[k] for k in steps], cfg), values)
        slot.update(zip(steps, update.getNewFactorsIndices(), strict=True))
        estimate = isam.calculateEstimate()
        arriving = [k for k in new if factors[k].kind in LOOP_KINDS]
        if not arriving:
            continue
        in_isam = [factors[k] for k in slot if factors[k].active]
        marginals = gtsam.Marginals(build_graph(in_isam, cfg, robust=False), estimate)
        for k in arriving:
            if _innovation(factors[k], estimate, marginals) > cfg.outlier_chi2:
                factors[k].active = False
                rejected.append(k)
        admitted = [k for k in arriving if factors[k].active]
        update = isam.update(build_graph([factors[k] for k in admitted], cfg), gtsam.Values())
        slot.update(zip(admitted, update.getNewFactorsIndices(), strict=True))
        estimate = _converge(isam, isam.calculateEstimate())
    estimate = _converge(isam, estimate)
    loops = [k for k, f in enumerate(factors) if f.kind in LOOP_KINDS]
    while (worst := _gate(factors, estimate, loops, cfg)) is not None:
        isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [slot[worst]])
        factors[worst].active = False
        rejected.append(worst)
        estimate = _converge(isam, isam.calculateEstimate())
    poses = [estimate.atPose3(X(i)).matrix() for i in range(len(initial))]
    final_error = build_graph(factors, cfg).error(estimate)
    return OptimizationResult(poses, factors, initial_error, final_error, 0, rejected, "odometry", "isam2")


def _innovation(f: Factor, values: gtsam.Values, marginals: gtsam.Marginals) -> float:
    """Squared Mahalanobis distance of between factor ``f``'s measurement from its prediction."""
    noise = gtsam.noiseModel.Gaussian.Covariance(f.covariance)
    factor = gtsam.BetweenFactorPose3(X(f.keys[0]), X(f.keys[1]), gtsam.Pose3(f.measurement), noise)
    A, e, S = linearized_with_marginal(factor, values, marginals)
    return float(e @ np.linalg.solve(np.eye(len(e)) + A @ S @ A.T, e))


def _converge(
    isam: gtsam.ISAM2, estimate: gtsam.Values, tol_m: float = 1e-5, steps: int = 50
) -> gtsam.Values:
    """Extra iSAM2 steps until no position moves more than ``tol_m``.

    One update is one Gauss-Newton step on the affected part: a loop closure that corrects a lap's
    drift needs several, and gating it before they are done would judge it by a half-moved map.
    """
    before = gtsam.utilities.extractPose3(estimate)[:, 9:]
    for _ in range(steps):
        isam.update()
        estimate = isam.calculateEstimate()
        after = gtsam.utilities.extractPose3(estimate)[:, 9:]
        if np.abs(after - before).max() < tol_m:
            break
        before = after
    return estimate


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


# names before the spellings were unified, for outside scripts
__getattr__ = renamed_attributes(
    __name__,
    {
        "optimise": "optimize",
        "optimise_incremental": "optimize_incremental",
        "OptimisationResult": "OptimizationResult",
        "linearised_with_marginal": "slam.backend.robust:linearized_with_marginal",
    },
)
