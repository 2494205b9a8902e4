"""Wall-line factors: zero residual on the true pose, analytic Jacobian, pose recovery, bad input."""

import gtsam
import numpy as np
import pytest

from geometry.se3 import BODY_R_CAMERA, make_pose
from slam.walls.line_factors import image_line, line_residuals, wall_line_factor

K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
# A corridor seen from its axis: the end wall at x = 6 with door edges, floor and ceiling lines.
LINES = np.array(
    [
        [[6.0, -1.5, 0.0], [6.0, -1.5, 2.5]],  # vertical door / corner edges
        [[6.0, 0.4, 0.0], [6.0, 0.4, 2.5]],
        [[6.0, 1.5, 0.0], [6.0, 1.5, 2.5]],
        [[6.0, -2.0, 0.0], [6.0, 2.0, 0.0]],  # end wall / floor
        [[2.0, -2.0, 0.0], [8.0, -2.0, 0.0]],  # side walls / floor
        [[2.0, 2.0, 0.0], [8.0, 2.0, 0.0]],
        [[3.0, 2.0, 2.5], [8.0, 2.0, 2.5]],  # side wall / ceiling
    ]
)
TRUE = gtsam.Pose3(make_pose(BODY_R_CAMERA, [0.0, 0.1, 1.2]))


def project(pose, P):
    X = pose.transformTo(P)
    return (K @ (X / X[2]))[:2]


def observed(pose, line, t=(0.2, 0.7)):
    """A detected segment: a part of the projected line (LSD does not find the end points)."""
    a, b = project(pose, line[0]), project(pose, line[1])
    return np.array([a + t[0] * (b - a), a + t[1] * (b - a)])


def test_zero_residual_at_the_true_pose_for_any_part_of_the_line():
    for line in LINES:
        for t in [(0.0, 1.0), (0.3, 0.4), (-0.2, 1.5)]:
            r = line_residuals(TRUE, K, line, image_line(observed(TRUE, line, t)))
            assert np.abs(r).max() < 1e-9


def test_analytic_jacobian_matches_central_differences():
    pose = TRUE.retract(np.array([0.02, -0.03, 0.01, 0.1, -0.05, 0.08]))
    for line in LINES:
        seg = image_line(observed(TRUE, line))
        H = np.zeros((2, 6))
        line_residuals(pose, K, line, seg, H)
        numeric = np.zeros((2, 6))
        eps = 1e-6
        for i in range(6):
            d = np.zeros(6)
            d[i] = eps
            plus = line_residuals(pose.retract(d), K, line, seg)
            minus = line_residuals(pose.retract(-d), K, line, seg)
            numeric[:, i] = (plus - minus) / (2 * eps)
        assert np.allclose(H, numeric, rtol=1e-5, atol=1e-4), (H, numeric)


def test_the_factor_in_a_graph_recovers_a_perturbed_pose():
    graph = gtsam.NonlinearFactorGraph()
    for line in LINES:
        graph.add(wall_line_factor(0, K, line, observed(TRUE, line), sigma_px=1.0))
    # A weak prior (a metre, half a radian) only fixes what the lines leave free: nothing here.
    graph.add(gtsam.PriorFactorPose3(0, TRUE, gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
    values = gtsam.Values()
    start = TRUE.retract(np.array([0.03, -0.05, 0.04, 0.2, -0.15, 0.1]))  # ~3 deg, ~0.28 m
    values.insert(0, start)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    err = gtsam.Pose3.Logmap(TRUE.between(result.atPose3(0)))
    assert np.linalg.norm(err[3:]) < 1e-3 and np.linalg.norm(err[:3]) < 1e-4
    assert graph.error(result) < 1e-6 < graph.error(values)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="two distinct finite end points"):
        image_line(np.array([[10.0, 10.0], [10.0, 10.0]]))
    with pytest.raises(ValueError, match="two distinct finite end points"):
        image_line(np.array([[np.nan, 10.0], [20.0, 10.0]]))
    behind = np.array([[-3.0, 0.0, 0.0], [-3.0, 0.0, 2.0]])
    with pytest.raises(ValueError, match="behind the camera"):
        line_residuals(TRUE, K, behind, image_line(np.array([[0.0, 0.0], [1.0, 1.0]])))
