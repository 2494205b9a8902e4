"""The rendered hallway's settings: :class:`HallwayConfig` and the ``synthetic:hallway?...``
query string that sets its fields (the building, the drive, the odometry model and the camera are
described in :mod:`slam.sim.hallway`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from geometry.walls import Wall, WallModel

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
