"""The robust treatment of loop closures, one module for a run's graph and ``slam optimize``.

A loop closure may be wrong (a look-alike place, a bad match); the prior and odometry are trusted.
The methods, by the names both :attr:`slam.config.GraphConfig.robust_kernel` and
``slam optimize --robust`` take (:data:`KERNELS`):

- ``none``: every closure keeps its Gaussian noise model;
- ``huber`` / ``cauchy``: that M-estimator around every closure's Gaussian model
  (:func:`noise_model`);
- ``gnc``: graduated non-convexity, ``gtsam.GncLMOptimizer`` with truncated least squares, the
  prior and odometry known inliers (:func:`gnc_optimizer`); a closure with a final weight below
  0.5 is an outlier;
- ``pcm``: pairwise consistency maximization, the largest set of closures that agree pairwise
  with the odometry between them (:mod:`slam.backend.pcm`: :func:`~slam.backend.pcm.pcm_consistency`
  for a g2o graph, :func:`~slam.backend.pcm.clique_and_unsupported` for a run's factors);
- ``auto``: one of these, chosen by the graph (``pcm`` where it applies).

Also here: chi-square bounds (:func:`chi2_bound`) and the linearized two-pose factor with the
joint marginal of its poses (:func:`linearized_with_marginal`) that innovation tests use.

Only numpy and gtsam are imported: ``slam optimize`` loads this module, and a process should cost
little more than a bare gtsam script.
"""

from __future__ import annotations

from collections.abc import Iterable

import gtsam
import numpy as np

#: the robust methods for loop closures, for runs and for ``slam optimize``; ``auto`` picks one by
#: the graph (:func:`slam.backend.posegraph.choose_robust`, :func:`slam.backend.graph.run_kernel`)
#: (its own copy of ``slam.config.CHOICES``' entry, tested equal: ``slam optimize`` does not import the
#: run configuration and what it brings)
KERNELS = ("none", "huber", "cauchy", "gnc", "pcm", "auto")
#: the methods that wrap each closure's Gaussian noise model in an M-estimator
M_ESTIMATORS = ("huber", "cauchy")

# scipy.stats.chi2.ppf(probability, dof) of the probabilities the code uses by default; importing
# scipy.stats costs more than optimizing many graphs does.  Any other quantile comes from scipy
# (tests/test_posegraph.py checks these against it).
_CHI2_PPF = {(0.99, 3): 11.344866730144373, (0.99, 6): 16.811893829770927}


def chi2_bound(probability: float, dof: int) -> float:
    """The ``probability`` quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    bound = _CHI2_PPF.get((probability, dof))
    if bound is None:
        from scipy.stats import chi2

        bound = float(chi2.ppf(probability, dof))
    return bound


def family_bound(bound: float, dof: int, tests: int) -> float:
    """The chi-square bound on the largest of ``tests`` statistics (``dof`` degrees of freedom) that
    holds them all with the probability ``bound`` holds one (Sidak's correction).

    The prune of ``--robust pcm`` asks the closures of largest deleted residual among all it keeps
    (:func:`slam.backend.consensus.consensus`): under the per-closure bound, 1 % of 4,000 true
    closures are above a 99 % bound, and the prune refutes true closures round after round while its
    ranking reaches into the distribution's tail (torus3D with 10 % false closures after the probe:
    26 true closures in six rounds, no false one).
    """
    if tests <= 1:
        return bound
    from scipy.special import chdtrc, chdtri  # chi-square survival and its inverse, without scipy.stats

    miss = chdtrc(dof, bound)  # the per-closure probability of a true closure above ``bound``
    return float(chdtri(dof, -np.expm1(np.log1p(-miss) / tests)))


def noise_model(kernel: str, parameter: float, gaussian: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
    """A closure's noise model: ``gaussian`` wrapped in the M-estimator ``kernel`` (``huber`` or
    ``cauchy``, threshold ``parameter`` on the whitened residual norm), else ``gaussian`` itself
    (``gnc`` and ``pcm`` decide the closures and leave them Gaussian)."""
    if kernel == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(parameter), gaussian)
    if kernel == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(parameter), gaussian)
    return gaussian


def gnc_optimizer(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    known_inliers: Iterable[int],
    *,
    cost_threshold: float | None = None,
    probability: float | None = None,
    lm_iterations: int | None = None,
) -> gtsam.GncLMOptimizer:
    """GNC over ``graph`` from ``values``: truncated least squares, ``known_inliers`` (indices into
    ``graph``: the prior and odometry) never down-weighted.

    A factor is an inlier while its error (gtsam's, half the squared whitened residual) is within
    ``cost_threshold``, or within the chi-square bound at ``probability`` of its dimension;
    ``lm_iterations``: of each GNC step's Levenberg-Marquardt (gtsam's default if ``None``).
    Call ``optimize()``, then ``getWeights()``: an outlier's weight ends below 0.5.
    """
    if (cost_threshold is None) == (probability is None):
        raise ValueError("give either cost_threshold or probability")
    if lm_iterations is None:
        params = gtsam.GncLMParams()
    else:
        lm_params = gtsam.LevenbergMarquardtParams()
        lm_params.setMaxIterations(lm_iterations)
        params = gtsam.GncLMParams(lm_params)
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers(list(known_inliers))
    optimizer = gtsam.GncLMOptimizer(graph, values, params)
    if probability is None:
        optimizer.setInlierCostThresholds(cost_threshold)
    else:
        optimizer.setInlierCostThresholdsAtProbability(probability)
    return optimizer


def linearized_with_marginal(
    factor: gtsam.NonlinearFactor, values: gtsam.Values, marginals: gtsam.Marginals
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A two-pose factor's whitened Jacobian ``A`` (d, 2d) and residual ``e`` (d,) at ``values``,
    and the joint marginal covariance ``S`` (2d, 2d) of its poses, blocks in the factor's key order.

    ``e^T (I + A S A^T)^-1 e`` is then the factor's innovation (its measurement against the
    prediction of a graph without it), ``e^T (I - A S A^T)^-1 e`` its linearized deleted residual
    (for a factor inside the graph).
    """
    A, e = factor.linearize(values).jacobian()
    a, b = factor.keys()
    joint = marginals.jointMarginalCovariance(gtsam.KeyVector([a, b]))
    return A, e, np.block([[joint.at(a, a), joint.at(a, b)], [joint.at(b, a), joint.at(b, b)]])
