"""Loop-closure geometry: the PnP covariance exposes degenerate point configurations."""

import numpy as np

from geometry.camera import PinholeCamera
from geometry.se3 import invert, make_pose
from slam.loops import pnp_covariance


def worst_sigma(points: np.ndarray) -> float:
    cam = PinholeCamera.from_fov(320, 240, 70)
    query_T_ref = invert(make_pose(np.eye(3), [0.1, 0.0, -0.2]))
    cov = pnp_covariance(points, query_T_ref, cam, sigma_px=0.5)
    return float(np.sqrt(np.linalg.eigvalsh(cov[3:, 3:])[-1]))


def test_spread_points_constrain_the_pose_and_collinear_ones_do_not():
    rng = np.random.default_rng(0)
    spread = np.c_[rng.uniform(-1.5, 1.5, 40), rng.uniform(-1.0, 1.0, 40), rng.uniform(2.5, 5.0, 40)]
    line = np.c_[np.linspace(-0.2, 0.2, 40), np.full(40, 0.3), np.full(40, 12.0)] + rng.normal(
        0, 1e-3, (40, 3)
    )
    assert worst_sigma(spread) < 0.01  # a few millimetres from half-pixel noise
    assert worst_sigma(line) > 0.2  # beyond LoopConfig.max_sigma_m: rejected as degenerate
