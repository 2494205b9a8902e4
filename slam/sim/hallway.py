"""The embedded default sequence: a rendered hallway loop with identical doors and distinct posters.

A rectangular loop corridor (2.2 m wide, 2.6 m high) runs between an outer rectangle and an
inner block; its centreline is an 18 m x 8 m rectangle (``size="default"``, about 51 m per lap
with the rounded corners) or 8 m x 5 m (``size="small"``, about 25 m per lap).  A robot drives
it ``laps`` times counter-clockwise with a forward-looking camera at ``camera_height``.  Every
lap follows the centreline with a different, smooth lateral offset (up to ``lateral_offset_max``)
and turns the corners on arcs of ``corner_radius``, slowing down so that the heading changes by
at most ``max_turn_deg`` per frame; frames come at 10 Hz, ``step`` metres apart on straights.

Appearance: plain, low-contrast walls (with a skirting board), floor and ceiling; identical
panelled doors with a handle on both sides and at the corridor ends (18 default, 10 small);
distinct, procedurally generated high-contrast posters (10 default, 6 small; about A1 size) on
some doors, at eye height: one on each corridor-end door, which the camera sees head-on while it
approaches a corner, the others on side doors chosen to fill the largest gaps along the loop
(at most ~9 m apart), so that one is in view most of the time.  The lighting (gain 0.9-1.1 and
a gradient of up to 8 %) varies slowly over time.

Odometry model (wheel odometry)
-------------------------------
For the true increment between frames, forward distance ``d`` and heading change ``dtheta``,
the measured increments are::

    d_meas      = d * (1 + odo_scale_bias) + N(0, odo_sigma_d**2 * d)
    dtheta_meas = dtheta * (1 + odo_yaw_scale_bias) + N(0, odo_sigma_theta**2 * d) + odo_yaw_drift * d

integrated from the true first pose (midpoint rule: each step moves along the heading plus half
the measured turn, so noise-free odometry is the ground truth).  Defaults: no distance scale
error, 1 % yaw scale, 0.002 rad/m yaw drift, 0.01 m/sqrt(m) and 0.003 rad/sqrt(m) noise: heading
drift, the failure of real wheel odometry that loop closing repairs.  A systematic distance
scale error (``odo_scale_bias``) scales the whole map; no loop closure can observe it (only
absolute information such as the wall model can), so the default leaves it at zero and the
option is there to study it.  Measured on the default hallway, seed 0: the odometry position is
1.76 m off at the end of lap 1 (1.82 m at most during it) and 3.52 m off at the end of lap 2
(3.62 m at most); seeds 0-4 end lap 2 2.7-3.5 m off.  On the small hallway (seeds 0-4) it ends
lap 1 0.4-0.5 m and lap 2 0.8-1.1 m off.  All random draws come from ``seed`` alone: the
resolution never changes the trajectory, the odometry or the textures.

Sizes and speed: the default sequence has 1076 frames (537 + 539), the small one 560.
Rendering all of the default sequence at 320x240 takes about 4.3 s (3.3 ms a frame, plus
~0.7 s to build the textures once); at 640x480 about 10.4 s (9.4 ms a frame).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from geometry.camera import PinholeCamera
from geometry.raycast import Scene, TexturedWall, render
from geometry.se3 import body_T_camera, planar_pose
from geometry.walls import Wall, WallModel
from slam.io.sequence import Frame, Sequence, with_depth_noise
from slam.sim.textures import DOOR_HEIGHT, DOOR_WIDTH, door_texture, plain_texture, poster_texture

SIZES: dict[str, dict[str, float]] = {
    "default": {"length": 18.0, "width": 8.0, "posters": 10},
    "small": {"length": 8.0, "width": 5.0, "posters": 6},
}
FRAME_RATE = 10.0


@dataclass(frozen=True)
class HallwayConfig:
    """Options of the rendered hallway; the defaults give the embedded default sequence.

    Attributes
    ----------
    seed : int
        Seeds everything random (layout jitter, posters, path offsets, odometry, lighting).
    laps : int
        Laps driven (>= 2, so that every place is revisited).
    first_lap : int
        Frames start on this lap (0-based): ``laps=3&first_lap=2`` is the third lap alone, the
        same building and path as the first two, for a second session or relocalization.  Its
        odometry then starts at the identity, in a frame of its own.
    depth_noise : float
        Gaussian noise on the rendered depth, as a fraction of the range (an RGB-D sensor's 1 %:
        0.01); the rendered depth is exact otherwise.  Frame ``i``'s noise is seeded by
        ``(seed, i)`` (:func:`slam.io.sequence.with_depth_noise`).
    resolution : (int, int)
        Image width and height in pixels (320x240; 640x480 works too).
    size : str
        ``"default"`` (18 m x 8 m centreline, ~51 m per lap) or ``"small"`` (8 m x 5 m, ~25 m).
    hfov_deg : float
        Horizontal field of view of the camera.
    camera_height : float
        Height of the camera above the floor (metres).
    step : float
        Distance between frames on straights (metres; 1 m/s at 10 Hz).
    max_turn_deg : float
        Heading change per frame at most (the robot slows down in the corners).
    corner_radius : float
        Radius of the corner arcs of the centreline (metres).
    corridor_width, wall_height : float
        Corridor cross-section (metres).
    lateral_offset_std, lateral_offset_max : float
        Smooth lateral offset of the path from the centreline: its typical size and its bound.
    odo_scale_bias, odo_yaw_scale_bias : float
        Relative scale errors of the odometry distance and heading increments.
    odo_sigma_d : float
        Distance noise in m / sqrt(m) travelled.
    odo_sigma_theta : float
        Heading noise in rad / sqrt(m) travelled.
    odo_yaw_drift : float
        Constant heading drift in rad per metre travelled.
    texels_per_metre : float
        Texture resolution on the walls.
    """

    seed: int = 0
    laps: int = 2
    first_lap: int = 0
    depth_noise: float = 0.0
    resolution: tuple[int, int] = (320, 240)
    size: str = "default"
    hfov_deg: float = 70.0
    camera_height: float = 1.2
    step: float = 0.1
    max_turn_deg: float = 6.0
    corner_radius: float = 0.6
    corridor_width: float = 2.2
    wall_height: float = 2.6
    lateral_offset_std: float = 0.08
    lateral_offset_max: float = 0.18
    odo_scale_bias: float = 0.0
    odo_yaw_scale_bias: float = 0.01
    odo_sigma_d: float = 0.01
    odo_sigma_theta: float = 0.003
    odo_yaw_drift: float = 0.002
    texels_per_metre: float = 200.0

    def __post_init__(self) -> None:
        res, r = self.resolution, self.corner_radius
        checks = (
            (
                isinstance(self.seed, int) and self.seed >= 0,
                f"seed must be an integer >= 0, got {self.seed!r}",
            ),
            (
                isinstance(self.laps, int) and self.laps >= 2,
                f"laps must be an integer >= 2 (every place is revisited), got {self.laps!r}",
            ),
            (
                isinstance(self.first_lap, int) and 0 <= self.first_lap < self.laps,
                f"first_lap must be an integer in [0, laps), got {self.first_lap!r}",
            ),
            (0.0 <= self.depth_noise < 0.5, f"depth_noise must be in [0, 0.5), got {self.depth_noise!r}"),
            (self.size in SIZES, f"size must be one of {', '.join(map(repr, SIZES))}, got {self.size!r}"),
            (
                len(res) == 2 and all(isinstance(v, int) and 16 <= v <= 4096 for v in res),
                f"resolution must be two integers (width, height) in 16..4096, got {res!r}",
            ),
            (10.0 <= self.hfov_deg <= 150.0, f"hfov_deg must be in [10, 150], got {self.hfov_deg!r}"),
            (
                0.1 <= self.camera_height < self.wall_height,
                f"camera_height must be in [0.1, wall_height), got {self.camera_height!r}",
            ),
            (0.0 < r < self.corridor_width / 2, f"corner_radius must be in (0, corridor_width/2), got {r!r}"),
            (
                0.0 <= self.lateral_offset_max < r,
                f"lateral_offset_max must be in [0, corner_radius), got {self.lateral_offset_max!r}",
            ),
            *(
                (getattr(self, k) > 0, f"{k} must be > 0, got {getattr(self, k)!r}")
                for k in ("step", "max_turn_deg", "texels_per_metre")
            ),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    @property
    def source(self) -> str:
        """The source string that :func:`parse_synthetic_source` turns back into this config."""
        w, h = self.resolution
        parts = [f"seed={self.seed}", f"laps={self.laps}", f"size={self.size}", f"resolution={w}x{h}"]
        for f in dataclasses.fields(self):
            if f.name not in ("seed", "laps", "size", "resolution") and getattr(self, f.name) != f.default:
                parts.append(f"{f.name}={getattr(self, f.name)!r}")
        return "synthetic:hallway?" + "&".join(parts)


def parse_synthetic_source(text: str) -> HallwayConfig:
    """Parse ``synthetic:hallway[?key=value&...]`` into a :class:`HallwayConfig`.

    Keys are the config's field names (``seed``, ``laps``, ``size``, ``resolution`` as ``WxH``,
    ``hfov_deg``, ...).  Raises ValueError naming the bad key or value.
    """
    prefix = "synthetic:"
    if not text.startswith(prefix):
        raise ValueError(f"not a synthetic source: {text!r} (expected 'synthetic:hallway?key=value&...')")
    name, _, query = text[len(prefix) :].partition("?")
    if name != "hallway":
        raise ValueError(f"unknown synthetic sequence {name!r}; known: 'hallway'")
    defaults = {f.name: f.default for f in dataclasses.fields(HallwayConfig)}
    kwargs: dict[str, object] = {}
    for part in filter(None, query.split("&")):
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise ValueError(f"expected key=value in the query, got {part!r}")
        if key not in defaults:
            raise ValueError(f"unknown key {key!r}; known keys: {', '.join(defaults)}")
        if key in kwargs:
            raise ValueError(f"key {key!r} given twice")
        kind = type(defaults[key])
        try:
            if key == "resolution":
                w, x, h = value.lower().partition("x")
                if not x:
                    raise ValueError
                kwargs[key] = (int(w), int(h))
            else:
                kwargs[key] = kind(value)
                if kind is float and not np.isfinite(kwargs[key]):
                    raise ValueError
        except ValueError:
            expected = {"resolution": "WIDTHxHEIGHT, e.g. 640x480", "int": "an integer", "float": "a number"}
            what = expected.get(key, expected.get(kind.__name__, kind.__name__))
            raise ValueError(f"bad value {value!r} for {key!r}: expected {what}") from None
    return HallwayConfig(**kwargs)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- geometry


def corridor_walls(config: HallwayConfig) -> WallModel:
    """The 8 walls: outer rectangle counter-clockwise, inner block clockwise (normals into the corridor)."""
    L, Wd = SIZES[config.size]["length"], SIZES[config.size]["width"]
    h, H = config.corridor_width / 2, config.wall_height
    outer = [(-h, -h), (L + h, -h), (L + h, Wd + h), (-h, Wd + h)]
    inner = [(L - h, h), (h, h), (h, Wd - h), (L - h, Wd - h)]
    rings = (("outer", outer, "south east north west"), ("inner", inner, "south west north east"))
    return WallModel(
        [
            Wall(pts[k], pts[(k + 1) % 4], H, f"{prefix}-{side}")
            for prefix, pts, names in rings
            for k, side in enumerate(names.split())
        ]
    )


class _Centreline:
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


def _streams(seed: int) -> dict[str, np.random.Generator]:
    names = ("layout", "posters", "path", "odometry", "lighting", "textures")
    return {k: np.random.default_rng(np.random.SeedSequence([seed, i])) for i, k in enumerate(names)}


def hallway_trajectory(config: HallwayConfig) -> HallwayTrajectory:
    """Ground-truth path, odometry and lighting of the hallway sequence, without rendering."""
    rng = _streams(config.seed)
    cl = _Centreline(config)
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


# ---------------------------------------------------------------------------------- the scene


@dataclass
class HallwayScene:
    """The textured hallway: what :func:`make_hallway` renders, with its layout.

    ``doors`` and ``posters`` are JSON-able dicts (see :func:`hallway_layout`).
    """

    scene: Scene
    wall_model: WallModel
    doors: list[dict]
    posters: list[dict]  # poster ``i`` has texture ``poster_textures[i]``
    door_texture: np.ndarray
    poster_textures: list[np.ndarray]


def hallway_layout(config: HallwayConfig) -> tuple[WallModel, list[dict], list[dict]]:
    """Walls, doors and posters of the hallway (no textures).

    Each door: ``id``, ``wall`` (name), ``wall_index``, ``along`` (centre, metres from the wall
    start), ``width``, ``height``, ``center`` (x, y), ``side`` (``inner``, ``outer`` or ``end``),
    ``path_s`` (centreline arc length where it is passed) and ``poster`` (id or None).  Each
    poster: ``id``, ``door``, ``wall``, ``wall_index``, ``along``, ``width``, ``height``,
    ``bottom`` (z), ``center`` (x, y, z), ``corners`` (4 x [x, y, z]: bottom-start, bottom-end,
    top-end, top-start, as :meth:`Wall.corners`) and ``path_s``; posters are numbered in driving
    order.
    """
    rng = _streams(config.seed)["layout"]
    model, cl, h = corridor_walls(config), _Centreline(config), config.corridor_width / 2
    spots = []  # (centre xy, side, path_s)
    for k in range(4):
        u = np.array([np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)])
        n = np.array([-u[1], u[0]])
        lo, usable = h + 0.8, cl.sides[k] - 2 * h - 1.6
        count = max(1, round(usable / 2.6))
        for j in range(count):
            a = lo + (j + 0.5) * usable / count + rng.uniform(-0.15, 0.15) * min(1.0, usable / count)
            side = "inner" if (j + k) % 2 else "outer"
            xy = cl.corners[k] + a * u + (h if side == "inner" else -h) * n
            spots.append((xy, side, cl.straight_start(k) + a - cl.r))
        spots.append((cl.corners[(k + 1) % 4] + h * u, "end", cl.straight_start(k) + cl.sides[k] - 2 * cl.r))
    doors = []
    for xy, side, s in spots:
        wi = next(
            i
            for i, w in enumerate(model.walls)
            if abs(np.dot(xy - w.start, w.normal)) < 1e-6 and 0 < np.dot(xy - w.start, w.direction) < w.length
        )
        along = float(np.dot(xy - model.walls[wi].start, model.walls[wi].direction))
        doors.append(
            {
                "id": len(doors),
                "wall": model.walls[wi].name,
                "wall_index": wi,
                "along": along,
                "width": DOOR_WIDTH,
                "height": DOOR_HEIGHT,
                "center": [float(xy[0]), float(xy[1])],
                "side": side,
                "path_s": float(s),
                "poster": None,
            }
        )
    # Posters: one on each corridor-end door (seen head-on along the whole approach), the rest
    # on side doors spread evenly along the loop; numbered in driving order.
    n_posters, lap = int(SIZES[config.size]["posters"]), cl.lap_length
    chosen: list[dict] = [d for d in doors if d["side"] == "end"][:n_posters]

    def gap(d: dict) -> float:  # path distance (around the loop) to the nearest chosen poster
        return min(abs((d["path_s"] - c["path_s"] + lap / 2) % lap - lap / 2) for c in chosen)

    while len(chosen) < n_posters:
        free = [d for d in doors if d not in chosen and d["side"] != "end"]
        # Farthest point first, ties broken by the seed: fills the largest gap between posters.
        chosen.append(max(free, key=lambda d: gap(d) + 1e-3 * rng.uniform()))
    prng, posters = _streams(config.seed)["posters"], []
    for j, door in enumerate(sorted(chosen, key=lambda d: d["path_s"])):
        door["poster"] = j
        width, height, bottom = prng.uniform(0.6, 0.75), prng.uniform(0.7, 0.85), 1.0 + prng.uniform(0, 0.05)
        wall = model.walls[door["wall_index"]]
        base = np.array(wall.start) + door["along"] * wall.direction
        corners = [
            [*(base + sa * width / 2 * wall.direction), z]
            for sa, z in ((-1, bottom), (1, bottom), (1, bottom + height), (-1, bottom + height))
        ]
        posters.append(
            {
                "id": j,
                "door": door["id"],
                "wall": wall.name,
                "wall_index": door["wall_index"],
                "along": door["along"],
                "width": width,
                "height": height,
                "bottom": bottom,
                "center": [float(base[0]), float(base[1]), bottom + height / 2],
                "corners": [[float(v) for v in p] for p in corners],
                "path_s": door["path_s"],
            }
        )
    return model, doors, posters


def build_hallway_scene(config: HallwayConfig) -> HallwayScene:
    """Textures of the hallway: plain walls with the door pasted at every door and a poster on some.

    Textures are pasted mirrored (``fliplr``) since walls are seen from their normal side, where
    texture columns run from right to left; so every door is the same texture block and posters
    read the right way round.
    """
    model, doors, posters = hallway_layout(config)
    rng = _streams(config.seed)
    tpm = config.texels_per_metre
    door = door_texture(tpm)
    poster_tex = [
        poster_texture(np.random.default_rng([config.seed, 100, p["id"]]), p["width"], p["height"], tpm)
        for p in posters
    ]
    rows = round(config.wall_height * tpm)
    walls = []
    for wi, w in enumerate(model.walls):
        tex = plain_texture(rng["textures"], (rows, round(w.length * tpm)), 0.7, 0.01, 0.004)
        tex[rows - round(0.1 * tpm) :] = 0.55 + 0.3 * (tex[rows - round(0.1 * tpm) :] - 0.7)  # skirting board
        tex[rows - round(0.1 * tpm)] = 0.62
        for d in doors:
            if d["wall_index"] != wi:
                continue
            c0 = round(d["along"] * tpm - door.shape[1] / 2)
            tex[rows - door.shape[0] :, c0 : c0 + door.shape[1]] = door[:, ::-1]
            if d["poster"] is not None:
                p = poster_tex[d["poster"]]
                r0 = rows - round(posters[d["poster"]]["bottom"] * tpm) - p.shape[0]
                c1 = round(d["along"] * tpm - p.shape[1] / 2)
                tex[r0 : r0 + p.shape[0], c1 : c1 + p.shape[1]] = p[:, ::-1]
        walls.append(TexturedWall(w, np.clip(tex, 0, 1), tpm))
    floor = plain_texture(rng["textures"], (512, 512), 0.42, 0.02, 0.01, wrap=True)
    ceiling = plain_texture(rng["textures"], (256, 256), 0.8, 0.008, 0.004, wrap=True)
    scene = Scene(walls, np.clip(floor, 0, 1), np.clip(ceiling, 0, 1), 100.0, config.wall_height)
    return HallwayScene(scene, model, doors, posters, door, poster_tex)


def make_hallway(config: HallwayConfig | None = None) -> Sequence:
    """The rendered hallway as a :class:`~slam.io.sequence.Sequence` (frames rendered lazily).

    Frames carry the image, the depth, the odometry pose (drifting, from the true first pose)
    and the ground-truth pose, at 10 Hz.  ``metadata`` holds per-frame ``lap`` indices,
    ``doors`` and ``posters`` (see :func:`hallway_layout`), ``lap_length``, the odometry model
    and the per-lap odometry drift.
    """
    config = config or HallwayConfig()
    traj = hallway_trajectory(config)
    model, doors, posters = hallway_layout(config)
    camera = PinholeCamera.from_fov(*config.resolution, config.hfov_deg)
    cache: dict[str, HallwayScene] = {}
    kept = np.flatnonzero(traj.lap >= config.first_lap)
    # A run that starts on a later lap is a robot switched on somewhere it does not know: its
    # odometry starts at the identity, not at the true first pose (another session's map must
    # tell it where it is).
    origin = np.eye(4) if config.first_lap == 0 else np.linalg.inv(traj.odometry_poses[kept[0]])

    def frames() -> Iterator[Frame]:
        if "scene" not in cache:
            cache["scene"] = build_hallway_scene(config)
        scene = cache["scene"].scene
        for n, i in enumerate(kept):
            image, depth = render(scene, camera, traj.gt_poses[i], traj.gain[i], tuple(traj.gradient[i]))
            yield Frame(
                index=n,
                timestamp=float(traj.timestamps[i]),
                image=image,
                camera=camera,
                depth=depth,
                odometry_pose=origin @ traj.odometry_poses[i],
                gt_pose=traj.gt_poses[i].copy(),
            )

    odo = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.name.startswith("odo_")}
    metadata = {
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()},
        "lap": traj.lap[kept].tolist(),
        "lap_length": traj.lap_length,
        "path_s": [round(float(v), 4) for v in traj.path_s[kept]],
        "doors": doors,
        "posters": posters,
        "odometry_model": odo,
        "odometry_drift": traj.drift_per_lap(),
        "frame_rate": FRAME_RATE,
    }
    sequence = Sequence(
        name="hallway",
        source=config.source,
        camera=camera,
        num_frames=len(kept),
        frames=frames,
        wall_model=model,
        metadata=metadata,
    )
    return with_depth_noise(sequence, config.depth_noise, config.seed) if config.depth_noise else sequence
