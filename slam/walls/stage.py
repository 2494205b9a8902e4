"""The walls as extra factors of a run's graph, as the pipeline adds them.

- ``source = "floorplan"``: the floorplan's 3D lines tracked in every keyframe
  (:mod:`slam.walls.tracking`), one wall-line factor per match;
- ``source = "depth"``: vertical planes segmented in the keyframes' depth, walls as
  ``OrientedPlane3`` variables (:mod:`slam.walls.planes`).

Each function returns what the graph needs and the figures of the run's summary; the ``stored_*``
functions give the factors as the map file keeps them, with their chi-square at the optimum.
"""

from __future__ import annotations

import numpy as np

from slam.backend.graph import OptimizationResult
from slam.config import RunConfig
from slam.frontend import FrontendResult
from slam.io.sequence import Sequence
from slam.types import WallLineFactor, WallPlaneFactor


def run_doors(walls, metadata: dict) -> list[dict]:
    """The doors whose lines the wall-line factors use: the sequence's (the rendered hallway keeps
    them in its metadata, which the map file stores), else the floorplan's.  With the map's walls
    and metadata, ``geometry.wall_lines.model_lines(walls, run_doors(walls, metadata))`` gives the
    lines that ``WallLineFactor.line`` indexes."""
    return metadata.get("doors") or walls.doors


def wall_line_factors(sequence: Sequence, fe: FrontendResult, factors: list, config: RunConfig):
    """Wall-line factors of the keyframes (tracked against the model), the tracked poses, figures."""
    from gtsam.symbol_shorthand import X

    from geometry.wall_lines import model_lines
    from slam.walls.tracking import track_walls, wall_line_graph

    if sequence.wall_model is None:
        raise ValueError(
            f"{sequence.source}: wall lines need a wall model (floorplan); the sequence has none"
        )
    lines = model_lines(sequence.wall_model, run_doors(sequence.wall_model, sequence.metadata))
    steps = [np.eye(6)] + [f.covariance for f in factors if f.kind == "odometry"]
    observations, tracked = track_walls(
        [k.segments for k in fe.keyframes], [k.odometry_pose for k in fe.keyframes], steps,
        sequence.camera, sequence.wall_model, lines, config.walls,
    )  # fmt: skip
    figures = {
        "wall_line_factors": len(observations),
        "wall_line_keyframes": len({o.keyframe for o in observations}),
        "model_lines": len(lines),
    }
    return wall_line_graph(observations, sequence.camera, config.walls, X), tracked, figures, observations


def stored_wall_lines(observations: list, poses: list[np.ndarray], camera, config: RunConfig) -> list:
    """The wall-line factors as the map file keeps them, with their chi-square at ``poses``."""
    import gtsam

    from slam.walls.line_factors import image_line, line_residuals

    sigma, huber = config.walls.sigma_px, config.walls.huber_px
    out = []
    for o in observations:
        r = line_residuals(gtsam.Pose3(poses[o.keyframe]), camera.K, o.points3d, image_line(o.segment))
        ends, segment = np.asarray(o.points3d, float), np.asarray(o.segment, float)
        out.append(WallLineFactor(o.keyframe, o.line, ends, segment, sigma, huber, float(o.residual_px),
                                  float(r @ r) / sigma**2))  # fmt: skip
    return out


def optimize_with_wall_planes(
    fe: FrontendResult, factors: list, config: RunConfig
) -> tuple[OptimizationResult, dict, tuple]:
    """Walls from the keyframes' depth planes as OrientedPlane3 variables; the optimized result,
    the figures, and (walls, factors) as the map file keeps them."""
    from slam.walls.planes import optimize_with_walls, track_planes, wall_plane_graph, wall_values

    if any(k.planes is None for k in fe.keyframes):
        raise ValueError(
            "walls from depth need the keyframes' planes (run the front end with source 'depth')"
        )
    steps = [np.eye(6)] + [f.covariance for f in factors if f.kind == "odometry"]
    observations, walls, tracked = track_planes(
        [k.planes for k in fe.keyframes], [k.odometry_pose for k in fe.keyframes], steps, config.walls
    )
    be, planes = optimize_with_walls(
        factors, config.graph, wall_plane_graph(observations), tracked, wall_values(walls)
    )
    figures = {
        "wall_planes": len(walls),
        "wall_plane_factors": len(observations),
        "wall_plane_keyframes": len({o.keyframe for o in observations}),
        "wall_plane_observations": [sum(o.wall == j for o in observations) for j in range(len(walls))],
        "wall_planes_estimated": [[round(float(v), 5) for v in p] for p in planes],
    }
    return be, figures, (planes, stored_wall_planes(observations, be.poses, planes))


def stored_wall_planes(observations: list, poses: list[np.ndarray], planes: list[np.ndarray]) -> list:
    """The plane factors as the map file keeps them, with their chi-square at ``poses`` and ``planes``."""
    import gtsam
    from gtsam.symbol_shorthand import L, X

    from slam.walls.planes import plane_factor

    out = []
    for o in observations:
        values = gtsam.Values()
        values.insert(X(o.keyframe), gtsam.Pose3(poses[o.keyframe]))
        values.insert(L(o.wall), gtsam.OrientedPlane3(planes[o.wall]))
        chi2 = 2.0 * plane_factor(X(o.keyframe), L(o.wall), o).error(values)
        measured, sigmas = np.asarray(o.plane, float), np.asarray(o.sigmas, float)
        out.append(WallPlaneFactor(o.keyframe, o.wall, measured, sigmas, chi2))
    return out
