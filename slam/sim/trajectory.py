"""The hallway drive without images: the centreline, each lap's lateral offsets and speed, the
ground-truth poses, the wheel odometry (its noise model is in :mod:`slam.sim.hallway`'s docstring)
and the lighting of every frame."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from geometry.se3 import body_T_camera, planar_pose
from slam.sim.config import FRAME_RATE, SIZES, HallwayConfig


class Centreline:
    """The rounded-rectangle centreline, arc length ``s`` from (r, 0) heading +x, counter-clockwise."""

    def __init__(self, config: HallwayConfig) -> None:
        L, Wd = SIZES[config.size]["length"], SIZES[config.size]["width"]
        r = self.r = config.corner_radius
        self.corners = np.array([[0.0, 0.0], [L, 0.0], [L, Wd], [0.0, Wd]])
        self.sides = [L, Wd, L, Wd]
        self.pieces = []  # (s0, length, is_arc, anchor, heading0)
        s0 = 0.0
        for k in range(4):
            psi = k * np.pi / 2
            u, n = np.array([np.cos(psi), np.sin(psi)]), np.array([-np.sin(psi), np.cos(psi)])
            self.pieces.append((s0, self.sides[k] - 2 * r, False, self.corners[k] + r * u, psi))
            s0 += self.sides[k] - 2 * r
            self.pieces.append((s0, np.pi * r / 2, True, self.corners[(k + 1) % 4] - r * u + r * n, psi))
            s0 += np.pi * r / 2
        self.lap_length = s0

    def straight_start(self, k: int) -> float:
        return self.pieces[2 * k][0]

    def __call__(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (n, 2) and heading (n,) at arc lengths ``s`` (wrapped to one lap)."""
        s = np.mod(np.asarray(s, dtype=float), self.lap_length)
        pos, psi = np.zeros((s.size, 2)), np.zeros(s.size)
        for s0, length, is_arc, anchor, psi0 in self.pieces:
            m = (s >= s0) & (s < s0 + length)
            if is_arc:
                psi[m] = psi0 + (s[m] - s0) / self.r
                pos[m] = anchor + self.r * np.stack([np.sin(psi[m]), -np.cos(psi[m])], axis=1)
            else:
                psi[m] = psi0
                pos[m] = anchor + (s[m] - s0)[:, None] * np.array([np.cos(psi0), np.sin(psi0)])
        return pos, psi


def _waves(
    rng: np.random.Generator, periods: tuple[float, float], n: int = 4
) -> tuple[Callable[[np.ndarray], np.ndarray], float, float]:
    """A random smooth signal (a sum of ``n`` sinusoids), its largest value and its standard deviation."""
    period, amp, phase = rng.uniform(*periods, n), rng.uniform(0.5, 1.0, n), rng.uniform(0, 2 * np.pi, n)

    def f(x: np.ndarray) -> np.ndarray:
        return (amp[:, None] * np.sin(2 * np.pi * x[None, :] / period[:, None] + phase[:, None])).sum(0)

    return f, float(amp.sum()), float(np.sqrt(0.5 * np.sum(amp**2)))


@dataclass
class HallwayTrajectory:
    """Ground truth, odometry and lighting of every frame (no images).

    Body poses are planar rows ``(x, y, yaw)`` (yaw unwrapped: it grows by 2 pi per lap); camera
    poses are 4x4 ``world_T_camera``.
    """

    timestamps: np.ndarray  # (n,)
    gt_body: np.ndarray  # (n, 3)
    odometry_body: np.ndarray  # (n, 3)
    gt_poses: np.ndarray  # (n, 4, 4)
    odometry_poses: np.ndarray  # (n, 4, 4)
    lap: np.ndarray  # (n,) lap index of each frame
    path_s: np.ndarray  # (n,) centreline arc length travelled
    lateral_offset: np.ndarray  # (n,) metres, left of the centreline
    gain: np.ndarray  # (n,)
    gradient: np.ndarray  # (n, 2)
    lap_length: float

    def position_error(self) -> np.ndarray:
        """Distance (m) between odometry and ground-truth positions, per frame."""
        return np.linalg.norm(self.odometry_body[:, :2] - self.gt_body[:, :2], axis=1)

    def drift_per_lap(self) -> list[dict[str, float]]:
        """Per lap: the largest and the final odometry position error (m)."""
        err = self.position_error()
        laps = [err[self.lap == k] for k in np.unique(self.lap)]
        return [
            {"lap": k, "max_error_m": float(e.max()), "final_error_m": float(e[-1])}
            for k, e in enumerate(laps)
        ]


def random_streams(seed: int) -> dict[str, np.random.Generator]:
    names = ("layout", "posters", "path", "odometry", "lighting", "textures")
    return {k: np.random.default_rng(np.random.SeedSequence([seed, i])) for i, k in enumerate(names)}


def hallway_trajectory(config: HallwayConfig) -> HallwayTrajectory:
    """Ground-truth path, odometry and lighting of the hallway sequence, without rendering."""
    rng = random_streams(config.seed)
    cl = Centreline(config)
    total = config.laps * cl.lap_length
    # Lateral offset as a smooth function of the centreline arc length.
    m = config.lateral_offset_max
    wave, _, std = _waves(rng["path"], (6.0, 16.0))

    # Dense path: centreline plus offset, smoothed (0.15 m) so that its curvature is continuous.
    ds, pad = 0.005, 1.0
    s_grid = np.arange(-pad, total + pad + ds / 2, ds)
    centre, psi = cl(s_grid)
    lateral = config.lateral_offset_std / std * wave(s_grid)
    lateral = m * np.tanh(lateral / m) if m > 0 else 0.0 * lateral
    xy = centre + lateral[:, None] * np.stack([-np.sin(psi), np.cos(psi)], axis=1)
    xy = gaussian_filter1d(xy, 0.15 / ds, axis=0, mode="nearest")
    keep = (s_grid >= 0) & (s_grid <= total)
    s_grid, xy, lateral = s_grid[keep], xy[keep], lateral[keep]
    theta = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    sigma = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])

    # Speed profile: step per frame limited by the path curvature, with bounded acceleration.
    curv = np.abs(np.gradient(theta, sigma))
    limit = np.minimum(config.step, 0.95 * np.radians(config.max_turn_deg) / np.maximum(curv, 1e-9))
    accel = 0.05  # change of the step (m) per metre travelled
    limit = np.minimum(limit, np.minimum.accumulate(limit - accel * sigma) + accel * sigma)
    limit = np.minimum(limit, (np.minimum.accumulate((limit + accel * sigma)[::-1]))[::-1] - accel * sigma)
    sig = [0.0]
    while sig[-1] + (nxt := float(np.interp(sig[-1], sigma, limit))) <= sigma[-1]:
        sig.append(sig[-1] + nxt)
    s = np.interp(sig, sigma, s_grid)
    pos = np.stack([np.interp(sig, sigma, xy[:, 0]), np.interp(sig, sigma, xy[:, 1])], axis=1)
    theta = np.interp(sig, sigma, theta)
    lateral = np.interp(sig, sigma, lateral)
    n = len(s)
    gt = np.column_stack([pos, theta])

    # Wheel odometry.
    c, sn = np.cos(gt[:-1, 2]), np.sin(gt[:-1, 2])
    dp = np.diff(gt[:, :2], axis=0)
    fwd, left = c * dp[:, 0] + sn * dp[:, 1], -sn * dp[:, 0] + c * dp[:, 1]
    d, beta, dth = np.hypot(fwd, left), np.arctan2(left, fwd), np.diff(gt[:, 2])
    noise = rng["odometry"].standard_normal((n - 1, 2))
    d_m = d * (1 + config.odo_scale_bias) + config.odo_sigma_d * np.sqrt(d) * noise[:, 0]
    dth_m = (
        dth * (1 + config.odo_yaw_scale_bias)
        + config.odo_sigma_theta * np.sqrt(d) * noise[:, 1]
        + config.odo_yaw_drift * d
    )
    odo = np.zeros_like(gt)
    odo[0] = gt[0]
    odo[1:, 2] = gt[0, 2] + np.cumsum(dth_m)
    heading = odo[:-1, 2] + beta + 0.5 * (dth_m - dth)
    odo[1:, :2] = gt[0, :2] + np.cumsum(d_m[:, None] * np.c_[np.cos(heading), np.sin(heading)], axis=0)

    t = np.arange(n) / FRAME_RATE
    light = [_waves(rng["lighting"], periods) for periods in ((8.0, 40.0), (5.0, 30.0), (5.0, 30.0))]
    gain, gx, gy = (f(t) / top for f, top, _ in light)
    gradient = 0.08 * np.stack([gx, gy], axis=1)
    gain = 1.0 + 0.1 * gain
    bTc = body_T_camera(config.camera_height)
    return HallwayTrajectory(
        timestamps=t,
        gt_body=gt,
        odometry_body=odo,
        gt_poses=np.array([planar_pose(*p) @ bTc for p in gt]),
        odometry_poses=np.array([planar_pose(*p) @ bTc for p in odo]),
        lap=np.minimum((s // cl.lap_length).astype(int), config.laps - 1),
        path_s=s,
        lateral_offset=lateral,
        gain=gain,
        gradient=gradient,
        lap_length=cl.lap_length,
    )
