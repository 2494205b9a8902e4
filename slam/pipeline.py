"""Offline SLAM on one sequence, stage by stage, each stage written to the map as it finishes.

::

    sequence ──> 1. front end ──> 2. loop closing ──> 3. graph ──> 4. optimize ──> 5. summary
    (slam.io)    keyframes,       location-database   prior,       LM / GNC /       figures, ATE
                 landmarks        queries, verified   odometry,    iSAM2 with the   against ground
                 (slam.frontend)  hypotheses          loops, walls  outlier gate    truth
                                  (slam.loops)        (slam.backend, slam.walls)

Stages 1 and 2 run keyframe by keyframe (:func:`map_keyframes`): loop closing queries the location
database as it stood before the keyframe, then the front end learns the keyframe's landmarks.  The
map file holds, after each stage, everything computed so far (:class:`slam.map.store.MapWriter`):
run info, then keyframes, landmarks and hypotheses, then factors and optimized poses, then the
summary.  Multi-session runs (:mod:`slam.relocalization.multisession`) reuse these stages.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry.camera import PinholeCamera
from geometry.compat import renamed_attributes
from slam.backend.graph import OptimizationResult, make_factors, odometry_model_for, optimize
from slam.config import RunConfig
from slam.evaluation.trajectory import LoopTruth, ate_rmse, revisited_stretches
from slam.frontend import Frontend, FrontendResult
from slam.frontend.placement import landmark_point_source
from slam.io.prefetch import prefetched
from slam.io.sequence import Sequence
from slam.loops import LoopCloser
from slam.loops.revisits import look_away_angle_deg
from slam.map.store import MapWriter
from slam.types import Factor, KeyframeObservation, LoopHypothesis
from slam.walls.stage import optimize_with_wall_planes, stored_wall_lines, wall_line_factors

log = logging.getLogger("slam.pipeline")

Progress = Callable[[int, int], None]


@dataclass
class RunResult:
    frontend: FrontendResult
    backend: OptimizationResult
    summary: dict


def run_sequence(
    sequence: Sequence, out: str | Path, config: RunConfig | None = None, progress: Progress | None = None
) -> RunResult:
    """Run offline SLAM on ``sequence`` and write the map file ``out``."""
    config = with_odometry_model(config or RunConfig(), sequence)
    start = time.perf_counter()
    with MapWriter(out) as writer:
        writer.write_run_info(
            sequence.source, sequence.camera, config.to_dict(), sequence.wall_model, sequence.metadata
        )

        # 1-2. front end and loop closing, keyframe by keyframe
        fe = map_keyframes(sequence, config, progress)
        writer.write_frontend(
            sequence.source, fe.keyframes, fe.landmarks, fe.hypotheses, fe.descriptor_alphas,
            fe.trifocal_rejections,
        )  # fmt: skip

        # 3. the graph: a prior, odometry between consecutive keyframes, the accepted loop closures
        factors = graph_factors(fe, config)

        # 4. optimize, with the walls as extra factors when asked
        t0 = time.perf_counter()
        log.info(
            "optimizing: %d keyframes, %d loop closures%s", len(fe.keyframes),
            sum(f.kind == "loop" for f in factors),
            f", walls from the {config.walls.source}" if config.walls.enabled else "",
        )  # fmt: skip
        odometry = [k.odometry_pose for k in fe.keyframes]
        wall_figures: dict = {}
        stored_lines: list = []
        planes: tuple[list, list] = ([], [])
        if config.walls.enabled and config.walls.source == "depth":
            be, wall_figures, planes = optimize_with_wall_planes(fe, factors, config)
        elif config.walls.enabled:
            extra, tracked, wall_figures, observations = wall_line_factors(sequence, fe, factors, config)
            be = optimize(factors, odometry, config.graph, extra, tracked)
            stored_lines = stored_wall_lines(observations, be.poses, sequence.camera, config)
        else:
            be = optimize(factors, odometry, config.graph)
        log.info(
            "optimized in %.1f s (%d iterations, %d closures gated)", time.perf_counter() - t0,
            be.iterations, len(be.rejected_loops),
        )  # fmt: skip
        in_graph = loops_in_graph(fe.hypotheses, be.factors)
        writer.write_backend(be.factors, be.poses, in_graph, stored_lines, *planes)

        # 5. the run's figures, against ground truth when the sequence has it
        summary = summarize(fe, be, in_graph, config, sequence.camera)
        summary["odometry"] = sequence.metadata.get("odometry", "sequence")  # the --odometry source that ran
        summary["odometry_model"] = config.graph.odometry_model
        summary.update(wall_figures)
        summary["seconds"] = time.perf_counter() - start
        summary["frontend_seconds"] = fe.seconds
        writer.write_summary(summary)
    return RunResult(fe, be, summary)


def with_odometry_model(config: RunConfig, sequence: Sequence) -> RunConfig:
    """``config`` with ``[graph] odometry_model = "auto"`` resolved by the sequence's odometry
    source (the map's stored config then says which model the graph had)."""
    model = odometry_model_for(config.graph, sequence.metadata.get("odometry", "sequence"))
    return dataclasses.replace(config, graph=dataclasses.replace(config.graph, odometry_model=model))


def map_keyframes(
    sequence: Sequence,
    config: RunConfig,
    progress: Progress | None = None,
    frontend: Frontend | None = None,
    each_keyframe: Callable[[KeyframeObservation], None] | None = None,
) -> FrontendResult:
    """Stages 1 and 2 over the whole sequence: keyframes, their loop hypotheses, the landmarks.

    ``frontend``: a front end set up by the caller (multi-session gives it the old map's
    descriptor scales); ``each_keyframe``: called with every keyframe's observation after loop
    closing and learning (multi-session relocalizes some of them in the old map).
    """
    start = time.perf_counter()
    if frontend is None:
        depth = landmark_point_source(sequence, config.frontend.landmark_depth)
        frontend = Frontend(sequence.camera, config, depth)
    closer = LoopCloser(sequence.camera, config.loops)
    n = 0
    # reading and odometry run ahead in a thread (slam.io.prefetch): the same frames, in order
    for frame in prefetched(sequence):
        obs = frontend.observe(frame)
        if obs is not None:
            hyp = closer.query(obs, frontend.database, frontend.keyframes)
            if hyp is not None and hyp.look_alike:
                frontend.mark_look_alike_place(hyp.landmark_ids)
            frontend.learn(obs)
            if each_keyframe is not None:
                each_keyframe(obs)
        n += 1
        if progress is not None:
            progress(n, len(sequence))
    frontend.finish()
    return frontend.result(n, time.perf_counter() - start, closer.hypotheses)


def graph_factors(fe: FrontendResult, config: RunConfig) -> list[Factor]:
    """Prior, odometry and one loop factor per accepted hypothesis, which it names."""
    accepted = [(i, h) for i, h in enumerate(fe.hypotheses) if h.accepted]
    return make_factors(
        [k.odometry_pose for k in fe.keyframes],
        [k.path_length for k in fe.keyframes],
        [(h.match, h.query, h.relative_pose, h.covariance) for _, h in accepted],
        config.graph,
        hypotheses=[i for i, _ in accepted],
    )


def loops_in_graph(hypotheses: list[LoopHypothesis], factors: list[Factor], first: int = 0) -> list[bool]:
    """Per hypothesis, whether its loop factor is in the optimized graph (kept by the gate).

    ``first``: the index the hypotheses' own numbering starts at in ``factors`` (multi-session:
    the new session's hypotheses come after the old map's).
    """
    kept = {f.hypothesis for f in factors if f.kind == "loop" and f.active and f.hypothesis is not None}
    return [first + i in kept for i in range(len(hypotheses))]


def summarize(
    frontend: FrontendResult,
    backend: OptimizationResult,
    loops_in_graph: list[bool],
    config: RunConfig,
    camera: PinholeCamera | None = None,
) -> dict:
    """The figures of a run; ground-truth figures only when the sequence has ground truth.

    ``camera``: the run's, whose field of view says when the camera looked away from a place
    (revisited stretches count those revisits too; without it, only the path rule).
    """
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
        away = 0.0 if camera is None else look_away_angle_deg(camera, config.loops.look_away_fov_fraction)
        stretches = revisited_stretches(
            gt, [k.path_length for k in kfs], config.loops.min_separation_m, look_away_deg=away
        )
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


# names of the earlier layout, for outside scripts
__getattr__ = renamed_attributes(
    __name__,
    {
        "summarise": "summarize",
        "run_frontend": "map_keyframes",
        "run_doors": "slam.walls.stage:run_doors",
        "stored_wall_lines": "slam.walls.stage:stored_wall_lines",
        "stored_wall_planes": "slam.walls.stage:stored_wall_planes",
    },
)
