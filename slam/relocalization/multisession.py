"""Multi-session mapping: a new run relocalized in an old map, both optimized in one frame.

``slam run SEQUENCE --map old.db --out new.db``:

1. the new run's front end runs as usual (its own odometry, landmarks and loop closures), and
   every ``relocalize_every``-th keyframe is relocalized against the old map's location database
   (:class:`slam.relocalization.relocalizer.Relocalizer`: verified patches, PnP against the old landmarks' 3D
   points, in the old map's optimized frame);
2. the joint factor graph, on one page:

   - variables: the old keyframes ``x_0 .. x_{N-1}`` and the new ones ``x_N .. x_{N+M-1}``;
   - the old map's prior (its gauge), odometry and kept loop closures, as stored;
   - the new run's odometry and loop closures, without its prior: where the new run is, only the
     relocalizations say;
   - one ``BetweenFactorPose3`` per relocalization (kind ``"relocalization"``) from the old
     keyframe whose landmarks the PnP used to the new keyframe, with the PnP covariance and the
     loop closures' robust kernel; the same outlier gate as loop closures applies to them;
   - initial estimate: the old optimum, and the new odometry moved by the best relocalization;
   - Levenberg-Marquardt (:func:`slam.backend.graph.optimize`);
3. one map file with both sessions' keyframes (``session`` 0 and 1), landmarks, hypotheses and
   factors, the optimized poses of both, and a summary with the joined trajectory's ATE when the
   sequences have ground truth.

A run with fewer than two relocalizations that agree on where its odometry frame lies in the map
is not joined (one can be a look-alike place): it is written as a second session with its own
prior (nothing computed is lost) and the summary says so.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry.se3 import invert, pose_distance
from slam.backend.graph import optimize
from slam.config import RunConfig
from slam.evaluation.trajectory import ate_rmse
from slam.frontend import Frontend, FrontendResult
from slam.frontend.placement import landmark_point_source
from slam.io.sequence import Sequence
from slam.map.store import MapData, MapWriter, load_map
from slam.pipeline import graph_factors, loops_in_graph, map_keyframes, summarize, with_odometry_model
from slam.relocalization.relocalizer import RelocalizeConfig, Relocalizer
from slam.types import Factor, KeyframeObservation


@dataclass(frozen=True)
class JoinConfig:
    """How a new run is tied to an old map.

    Attributes
    ----------
    relocalize_every : int
        Every n-th keyframe of the new run is relocalized against the old map (each costs a
        location-database query, patch verification and PnP).
    min_links : int
        Mutually consistent relocalizations the join needs; fewer and the new run stays a
        separate session.  One is never enough: a look-alike place of another building (or of
        this one) can pass every check of a single relocalization.
    agree_m, agree_deg : float
        Two relocalizations agree when they put the new run's odometry frame in the map within
        this distance (plus the odometry drift over the path between them, the loop closures'
        ``odometry_drift_fraction``) and angle (plus ``drift_deg_per_m`` per metre travelled);
        the largest agreeing set is kept.
    relocalize : RelocalizeConfig
        Thresholds of the relocalization decision.
    """

    relocalize_every: int = 3
    min_links: int = 2
    agree_m: float = 0.3
    agree_deg: float = 5.0
    drift_deg_per_m: float = 0.5
    relocalize: RelocalizeConfig = field(default_factory=RelocalizeConfig)


@dataclass
class Link:
    """A relocalization of new keyframe ``new`` (session-local id) against old keyframe ``old``
    (the one whose landmarks the PnP used): ``world_T_camera`` in the old map's frame."""

    old: int
    new: int
    world_T_camera: np.ndarray
    covariance: np.ndarray
    inliers: int
    rmse_px: float


def check_compatible(old: MapData, config: RunConfig, camera, old_path: Path) -> None:
    """The new run must describe regions as the old map did, with the same camera size."""
    old_cfg = RunConfig.from_dict(old.config, source=str(old_path)) if old.config else RunConfig()
    for key in ("detector", "descriptor"):
        a, b = getattr(old_cfg.frontend, key), getattr(config.frontend, key)
        if a != b:
            raise ValueError(f"{old_path}: the map's {key} is {a!r}, the new run's {b!r}; they must match")
    if (old.camera.width, old.camera.height) != (camera.width, camera.height):
        raise ValueError(
            f"{old_path}: the map's camera is {old.camera.width}x{old.camera.height}, the new run's "
            f"{camera.width}x{camera.height}"
        )
    if old.optimized_poses is None:
        raise ValueError(f"{old_path}: the map has no optimized poses (an interrupted run?)")
    if not old.landmarks:
        raise ValueError(f"{old_path}: the map has no landmarks to relocalize against")


def run_joined(
    sequence: Sequence,
    old_map: str | Path,
    out: str | Path,
    config: RunConfig | None = None,
    join: JoinConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run ``sequence``, relocalize it in ``old_map``, optimize both, write ``out``; the summary.

    The pipeline's stages (:mod:`slam.pipeline`), each written to ``out`` as it finishes: the old
    map and the new run's keyframes, landmarks and hypotheses; the joint graph's factors and
    optimized poses; the summary.
    """
    config = with_odometry_model(config or RunConfig(), sequence)
    join = join or JoinConfig()
    old_path = Path(old_map)
    if old_path.resolve() == Path(out).resolve():
        raise ValueError(f"{out}: the output must differ from the old map (which is read, never rewritten)")
    start = time.perf_counter()
    old = load_map(old_path)
    check_compatible(old, config, sequence.camera, old_path)
    relocalizer = Relocalizer(old, join.relocalize)
    with MapWriter(out) as writer:
        writer.write_run_info(old.source, old.camera, config.to_dict(), old.walls, old.metadata)

        # 1-2. the new run's front end and loop closing; every relocalize_every-th keyframe relocalized
        frontend = Frontend(
            sequence.camera, config, landmark_point_source(sequence, config.frontend.landmark_depth)
        )
        if relocalizer.database.alphas is not None:
            frontend.database.alphas = relocalizer.database.alphas
        candidates: list[Link] = []

        def relocalize(obs: KeyframeObservation) -> None:
            kf = obs.keyframe
            if kf.id % join.relocalize_every == 0:
                r = relocalizer.relocalize(obs.image)
                if r.recognized and r.pose is not None and r.covariance is not None:
                    candidates.append(Link(r.reference_keyframe, kf.id, r.pose, r.covariance, r.num_inliers,
                                           r.rmse_px))  # fmt: skip

        fe = map_keyframes(sequence, config, progress, frontend, relocalize)
        links = consistent_links(candidates, fe, config, join)
        joined = len(links) >= join.min_links
        merged = _merged_frontend(old, sequence, fe, joined)
        writer.write_frontend(
            merged.source, merged.keyframes, merged.landmarks, merged.hypotheses, merged.descriptor_alphas,
            merged.trifocal_rejections, merged.location_index, merged.sessions,
        )  # fmt: skip

        # 3-4. the joint graph: the initial estimate is built here; the relocalization factors join
        # keys of two sessions, which the keyframe-by-keyframe iSAM2 schedule does not handle: batch
        factors, initial = _joint_graph(old, fe, links if joined else [], config)
        be = optimize(factors, initial, dataclasses.replace(config.graph, init="odometry", optimizer="batch"))
        # the joint graph has no walls (--wall-lines is refused with --map): the old session's wall
        # factors were not in this optimization, and their chi-square was of the old poses
        writer.write_backend(be.factors, be.poses, loops_in_graph(merged.hypotheses, be.factors))

        # 5. the figures
        summary = _summary(old, fe, be, candidates, links, initial, config, join)
        summary["seconds"] = time.perf_counter() - start
        writer.write_summary(summary)
    return summary


def consistent_links(
    links: list[Link], fe: FrontendResult, config: RunConfig, join: JoinConfig
) -> list[Link]:
    """The largest set of relocalizations that agree on where the new run's odometry frame is.

    Each relocalization ``i`` implies ``map_T_odometry = world_T_camera_i @ inv(odometry_i)``; two
    agree when these are close, allowing for the odometry's drift between the two keyframes.
    """
    if not links:
        return []
    kfs = fe.keyframes
    frames = [lk.world_T_camera @ invert(kfs[lk.new].odometry_pose) for lk in links]

    def agree(i: int, j: int) -> bool:
        d, a = pose_distance(frames[i], frames[j])
        travelled = abs(kfs[links[i].new].path_length - kfs[links[j].new].path_length)
        drift = config.loops.odometry_drift_fraction * travelled
        return d <= join.agree_m + drift and a <= join.agree_deg + join.drift_deg_per_m * travelled

    support = [[j for j in range(len(links)) if agree(i, j)] for i in range(len(links))]
    best = max(range(len(links)), key=lambda i: (len(support[i]), links[i].inliers))
    return [links[j] for j in support[best]]


def _joint_graph(old: MapData, fe: FrontendResult, links: list[Link], config: RunConfig):
    """Factors and initial values of both sessions; ``links`` empty: the new run is not joined and
    keeps its own prior."""
    n_old, first_hyp = len(old.keyframes), len(old.hypotheses)
    factors = [dataclasses.replace(f) for f in old.factors]
    for f in graph_factors(fe, config):
        if f.kind == "prior" and links:
            continue  # the relocalizations place the new run
        hyp = None if f.hypothesis is None else f.hypothesis + first_hyp
        factors.append(dataclasses.replace(f, keys=tuple(k + n_old for k in f.keys), hypothesis=hyp))
    old_poses = list(old.optimized_poses)
    for link in links:
        rel = invert(old_poses[link.old]) @ link.world_T_camera
        cov = link.covariance * config.graph.loop_covariance_scale
        factors.append(Factor("relocalization", (link.old, n_old + link.new), rel, cov,
                              robust=config.graph.robust_kernel))  # fmt: skip
    odometry = [k.odometry_pose for k in fe.keyframes]
    if links:
        best = max(links, key=lambda lk: lk.inliers)
        world_T_odo = best.world_T_camera @ invert(odometry[best.new])
        odometry = [world_T_odo @ T for T in odometry]
    return factors, old_poses + odometry


def _summary(old, fe, be, candidates, links, initial, config, join) -> dict:
    n_old = len(old.keyframes)
    kept = [f for f in be.factors if f.kind == "relocalization"]
    rejected = [k for k in be.rejected_loops if be.factors[k].kind == "loop"]
    session = summarize(
        fe, dataclasses.replace(be, poses=be.poses[n_old:], rejected_loops=rejected),
        loops_in_graph(fe.hypotheses, be.factors, len(old.hypotheses)), config, old.camera,
    )  # fmt: skip
    summary: dict = {
        "sessions": 2,
        "joined": bool(kept),
        "keyframes_old": n_old,
        "keyframes_new": len(fe.keyframes),
        "relocalizations_tried": sum(1 for k in fe.keyframes if k.id % join.relocalize_every == 0),
        "relocalizations": len(candidates),
        "relocalizations_consistent": len(links),
        "relocalization_factors_kept": sum(f.active for f in kept),
        "graph_error_initial": be.initial_error,
        "graph_error_final": be.final_error,
        "new_session": {k: v for k, v in session.items() if not k.startswith("graph_")},
    }
    gts = [k.gt_pose for k in old.keyframes] + [k.gt_pose for k in fe.keyframes]
    if all(g is not None for g in gts) and kept:
        ts = [k.timestamp for k in old.keyframes] + [k.timestamp for k in fe.keyframes]
        right = [_link_error(lk, fe.keyframes[lk.new].gt_pose, old) for lk in links]
        summary.update(
            ate_joined_m=ate_rmse(gts, be.poses, ts),
            # the baseline: the new run placed by its best relocalization alone, nothing optimized
            ate_joined_placed_by_one_relocalization_m=ate_rmse(gts, initial, ts),
            ate_old_session_m=ate_rmse(gts[:n_old], be.poses[:n_old], ts[:n_old]),
            ate_new_session_m=ate_rmse(gts[n_old:], be.poses[n_old:], ts[n_old:]),
            relocalization_errors_m=[round(e, 3) for e in right],
        )
    return summary


def _link_error(link: Link, gt_new: np.ndarray, old: MapData) -> float:
    """Position error of a relocalization against the truth, in the old map's frame: the old
    keyframe's optimized pose carries the map's own error, so the truth is moved by it."""
    k = old.keyframes[link.old]
    map_T_true = old.optimized_poses[link.old] @ invert(k.gt_pose)
    return float(np.linalg.norm((map_T_true @ gt_new)[:3, 3] - link.world_T_camera[:3, 3]))


def _merged_frontend(old: MapData, sequence: Sequence, fe: FrontendResult, joined: bool) -> MapData:
    """Both sessions' keyframes, landmarks and hypotheses, the new ones renumbered after the old."""
    n_old, first_lm = len(old.keyframes), len(old.landmarks)
    new_kfs = [dataclasses.replace(k, id=k.id + n_old) for k in fe.keyframes]
    new_lms = [
        dataclasses.replace(
            lm, id=lm.id + first_lm, keyframe=lm.keyframe + n_old,
            observations={k + n_old: xy for k, xy in lm.observations.items()},
        )
        for lm in fe.landmarks
    ]  # fmt: skip
    new_hyps = [dataclasses.replace(h, query=h.query + n_old, match=h.match + n_old,
                                    landmark_ids=[i + first_lm for i in h.landmark_ids])
                for h in fe.hypotheses]  # fmt: skip
    sessions = [
        *(old.sessions or [{"source": old.source, "first_keyframe": 0, "keyframes": n_old}]),
        {"source": sequence.source, "first_keyframe": n_old, "keyframes": len(fe.keyframes),
         "joined": joined},
    ]  # fmt: skip
    return dataclasses.replace(
        old,
        keyframes=list(old.keyframes) + new_kfs,
        landmarks=list(old.landmarks) + new_lms,
        hypotheses=list(old.hypotheses) + new_hyps,
        sessions=sessions,
    )
