"""Offline SLAM on one sequence: front end, factor graph, optimisation, map file, evaluation."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.config import RunConfig
from slam.evaluate import LoopTruth, ate_rmse, revisited_stretches
from slam.frontend import FrontendResult, run_frontend
from slam.graph import OptimisationResult, make_factors, optimise
from slam.mapstore import MapWriter
from slam.sequence import Sequence

log = logging.getLogger("slam.pipeline")


@dataclass
class RunResult:
    frontend: FrontendResult
    backend: OptimisationResult
    summary: dict


def loops_in_graph(hypotheses: list, factors: list, first_key: int = 0) -> list[bool]:
    """Per hypothesis, whether its loop factor is in the optimised graph (kept by the gate).

    The accepted hypotheses' loop factors are the ``"loop"`` factors on keys ``>= first_key``, in
    the same order (:func:`slam.graph.make_factors`).
    """
    kept = iter([f.active for f in factors if f.kind == "loop" and f.keys[0] >= first_key])
    return [next(kept) if h.accepted else False for h in hypotheses]


def summarise(
    frontend: FrontendResult, backend: OptimisationResult, loops_in_graph: list[bool], config: RunConfig
) -> dict:
    """The figures of a run; ground-truth figures only when the sequence has ground truth."""
    kfs = frontend.keyframes
    accepted = [h for h, kept in zip(frontend.hypotheses, loops_in_graph, strict=True) if kept]
    summary: dict = {
        "frames": frontend.num_frames,
        "keyframes": len(kfs),
        "landmarks": len(frontend.landmarks),
        "distinctive_landmarks": sum(lm.distinctive for lm in frontend.landmarks),
        "loop_hypotheses": len(frontend.hypotheses),
        "loop_closures_verified": sum(h.accepted for h in frontend.hypotheses),
        "loop_closures_accepted": len(accepted),
        "loop_closures_rejected_by_gate": len(backend.rejected_loops),
        "graph_error_initial": backend.initial_error,
        "graph_error_final": backend.final_error,
        "graph_init": backend.init,
        "graph_optimizer": backend.optimizer,
        "trifocal": config.frontend.trifocal,
        "wall_lines": config.walls.enabled and config.walls.source == "floorplan",
        "walls_source": config.walls.source if config.walls.enabled else None,
        "loop_closing": config.loops.enabled,
        "detector": config.frontend.detector,
        "descriptor": config.frontend.descriptor,
        "frontend_stats": frontend.stats,
    }
    if kfs and all(k.gt_pose is not None for k in kfs):
        gt = [k.gt_pose for k in kfs]
        ts = [k.timestamp for k in kfs]
        truth = LoopTruth()
        true = [truth.is_true(kfs[h.query].gt_pose, kfs[h.match].gt_pose) for h in accepted]
        stretches = revisited_stretches(gt, [k.path_length for k in kfs], config.loops.min_separation_m)
        closed = [any(h.query in s for h in accepted) for s in stretches]
        summary.update(
            {
                "loop_closures_true": int(sum(true)),
                "loop_precision": float(np.mean(true)) if true else None,
                "revisited_stretches": len(stretches),
                "revisited_stretches_closed": int(sum(closed)),
                "ate_odometry_m": ate_rmse(gt, [k.odometry_pose for k in kfs], ts),
                "ate_optimized_m": ate_rmse(gt, backend.poses, ts),
            }
        )
    return summary


def run_sequence(
    sequence: Sequence,
    out: str | Path,
    config: RunConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run offline SLAM on ``sequence`` and write the map file ``out``."""
    config = config or RunConfig()
    start = time.perf_counter()
    with MapWriter(out) as writer:
        writer.write_run_info(
            sequence.source, sequence.camera, config.to_dict(), sequence.wall_model, sequence.metadata
        )
        fe = run_frontend(sequence, config, progress)
        writer.write_frontend(
            sequence.source, fe.keyframes, fe.landmarks, fe.hypotheses, fe.descriptor_alphas,
            fe.trifocal_rejections,
        )  # fmt: skip

        accepted = [h for h in fe.hypotheses if h.accepted]
        loops = [(h.match, h.query, h.relative_pose, h.covariance) for h in accepted]
        factors = make_factors(
            [k.odometry_pose for k in fe.keyframes],
            [k.path_length for k in fe.keyframes],
            loops,
            config.graph,
        )
        odometry = [k.odometry_pose for k in fe.keyframes]
        extra, tracked, walls, observations, planes = None, None, {}, [], ([], [])
        t0 = time.perf_counter()
        log.info(
            "optimising: %d keyframes, %d loop closures%s", len(fe.keyframes), len(loops),
            f", walls from the {config.walls.source}" if config.walls.enabled else "",
        )  # fmt: skip
        if config.walls.enabled and config.walls.source == "depth":
            be, walls, planes = _wall_planes(fe, factors, config)
        else:
            if config.walls.enabled:
                extra, tracked, walls, observations = _wall_lines(sequence, fe, factors, config)
            be = optimise(factors, odometry, config.graph, extra, tracked)
        log.info(
            "optimised in %.1f s (%d iterations, %d closures gated)", time.perf_counter() - t0,
            be.iterations, len(be.rejected_loops),
        )  # fmt: skip
        in_graph = loops_in_graph(fe.hypotheses, be.factors)
        lines = stored_wall_lines(observations, be.poses, sequence.camera, config)
        writer.write_backend(be.factors, be.poses, in_graph, lines, *planes)

        summary = summarise(fe, be, in_graph, config)
        summary.update(walls)
        summary["seconds"] = time.perf_counter() - start
        summary["frontend_seconds"] = fe.seconds
        writer.write_summary(summary)
    return RunResult(fe, be, summary)


def run_doors(walls, metadata: dict) -> list[dict]:
    """The doors whose lines the wall-line factors use: the sequence's (the rendered hallway keeps
    them in its metadata, which the map file stores), else the floorplan's.  With the map's walls
    and metadata, ``geometry.wall_lines.model_lines(walls, run_doors(walls, metadata))`` gives the
    lines that ``WallLineFactor.line`` indexes."""
    return metadata.get("doors") or walls.doors


def _wall_lines(sequence: Sequence, fe: FrontendResult, factors: list, config: RunConfig):
    """Wall-line factors of the keyframes (tracked against the model), the tracked poses, figures."""
    from gtsam.symbol_shorthand import X

    from geometry.wall_lines import model_lines
    from slam.wall_tracking import track_walls, wall_line_graph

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

    from slam.mapstore import WallLineFactor
    from slam.wall_factors import image_line, line_residuals

    sigma, huber = config.walls.sigma_px, config.walls.huber_px
    out = []
    for o in observations:
        r = line_residuals(gtsam.Pose3(poses[o.keyframe]), camera.K, o.points3d, image_line(o.segment))
        ends, segment = np.asarray(o.points3d, float), np.asarray(o.segment, float)
        out.append(WallLineFactor(o.keyframe, o.line, ends, segment, sigma, huber, float(o.residual_px),
                                  float(r @ r) / sigma**2))  # fmt: skip
    return out


def _wall_planes(
    fe: FrontendResult, factors: list, config: RunConfig
) -> tuple[OptimisationResult, dict, tuple]:
    """Walls from the keyframes' depth planes as OrientedPlane3 variables; the optimised result,
    the figures, and (walls, factors) as the map file keeps them."""
    from slam.wall_planes import optimise_with_walls, track_planes, wall_plane_graph, wall_values

    if any(k.planes is None for k in fe.keyframes):
        raise ValueError(
            "walls from depth need the keyframes' planes (run the front end with source 'depth')"
        )
    steps = [np.eye(6)] + [f.covariance for f in factors if f.kind == "odometry"]
    observations, walls, tracked = track_planes(
        [k.planes for k in fe.keyframes], [k.odometry_pose for k in fe.keyframes], steps, config.walls
    )
    be, planes = optimise_with_walls(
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

    from slam.mapstore import WallPlaneFactor
    from slam.wall_planes import plane_factor

    out = []
    for o in observations:
        values = gtsam.Values()
        values.insert(X(o.keyframe), gtsam.Pose3(poses[o.keyframe]))
        values.insert(L(o.wall), gtsam.OrientedPlane3(planes[o.wall]))
        chi2 = 2.0 * plane_factor(X(o.keyframe), L(o.wall), o).error(values)
        measured, sigmas = np.asarray(o.plane, float), np.asarray(o.sigmas, float)
        out.append(WallPlaneFactor(o.keyframe, o.wall, measured, sigmas, chi2))
    return out
