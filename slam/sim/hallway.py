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

integrated from the true first pose (midpoint rule: each step moves along the heading plus half the
measured turn, so noise-free odometry is the ground truth).  Defaults: no distance scale error, 1 %
yaw scale, 0.002 rad/m yaw drift, 0.01 m/sqrt(m) and 0.003 rad/sqrt(m) noise: heading drift, the
failure of real wheel odometry that loop closing repairs.  A systematic distance scale error
(``odo_scale_bias``) scales the whole map; no loop closure can observe it (only absolute information
such as the wall model can), so the default leaves it at zero and the option is there to study it.
The defaults leave the odometry metres off by the end of a lap of the default hallway (less on the
small one), and further off with every lap; each sequence's own drift per lap is in its metadata
(``odometry_drift``).  All random draws come from ``seed``
alone: the resolution never changes the trajectory, the odometry or the textures.

Sizes: the default sequence has 1076 frames (537 + 539), the small one 560.  Frames are
rendered as they are read (:mod:`geometry.raycast`; its speed: docs/benchmarks.md), the textures
once per sequence.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from geometry.camera import PinholeCamera
from geometry.raycast import Scene, TexturedWall, render
from geometry.walls import WallModel
from slam.io.sequence import Frame, Sequence, with_depth_noise
from slam.sim.config import FRAME_RATE, SIZES, HallwayConfig, corridor_walls, parse_synthetic_source
from slam.sim.textures import DOOR_HEIGHT, DOOR_WIDTH, door_texture, plain_texture, poster_texture
from slam.sim.trajectory import Centreline, HallwayTrajectory, hallway_trajectory, random_streams

# named here as before the split into config, trajectory and scene
__all__ = [
    "FRAME_RATE", "SIZES", "HallwayConfig", "HallwayScene", "HallwayTrajectory", "build_hallway_scene",
    "corridor_walls", "hallway_layout", "hallway_trajectory", "make_hallway", "parse_synthetic_source",
]  # fmt: skip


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
    rng = random_streams(config.seed)["layout"]
    model, cl, h = corridor_walls(config), Centreline(config), config.corridor_width / 2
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
    prng, posters = random_streams(config.seed)["posters"], []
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
    rng = random_streams(config.seed)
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
