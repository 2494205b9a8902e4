"""Multi-session mapping: a new run relocalised in an old map, both optimised in one frame.

``slam run SEQUENCE --map old.db --out new.db``:

1. the new run's front end runs as usual (its own odometry, landmarks and loop closures), and
   every ``relocalize_every``-th keyframe is relocalised against the old map's location database
   (:class:`slam.relocalize.Relocalizer`: verified patches, PnP against the old landmarks' 3D
   points, in the old map's optimised frame);
2. the joint factor graph, on one page:

   - variables: the old keyframes ``x_0 .. x_{N-1}`` and the new ones ``x_N .. x_{N+M-1}``;
   - the old map's prior (its gauge), odometry and kept loop closures, as stored;
   - the new run's odometry and loop closures, without its prior: where the new run is, only the
     relocalisations say;
   - one ``BetweenFactorPose3`` per relocalisation (kind ``"relocalization"``) from the old
     keyframe nearest to the solved pose to the new keyframe, with the PnP covariance and the
     loop closures' robust kernel; the same outlier gate as loop closures applies to them;
   - initial estimate: the old optimum, and the new odometry moved by the best relocalisation;
   - Levenberg-Marquardt (:func:`slam.graph.optimise`);
3. one map file with both sessions' keyframes (``session`` 0 and 1), landmarks, hypotheses and
   factors, the optimised poses of both, and a summary with the joined trajectory's ATE when the
   sequences have ground truth.

A run with fewer than two relocalisations that agree on where its odometry frame lies in the map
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
from slam.config import RunConfig
from slam.evaluate import ate_rmse
from slam.frontend import Frontend, FrontendResult
from slam.graph import Factor, make_factors, optimise
from slam.mapstore import MapData, load_map, save_map
from slam.pipeline import loops_in_graph, summarise
from slam.relocalize import RelocalizeConfig, Relocalizer
from slam.sequence import Sequence


@dataclass(frozen=True)
class JoinConfig:
    """How a new run is tied to an old map.

    Attributes
    ----------
    relocalize_every : int
        Every n-th keyframe of the new run is relocalised against the old map (each costs a
        location-database query, patch verification and PnP).
    min_links : int
        Mutually consistent relocalisations the join needs; fewer and the new run stays a
        separate session.  One is never enough: a look-alike place of another building (or of
        this one) can pass every check of a single relocalisation.
    agree_m, agree_deg : float
        Two relocalisations agree when they put the new run's odometry frame in the map within
        this distance (plus the odometry drift over the path between them, the loop closures'
        ``odometry_drift_fraction``) and angle (plus ``drift_deg_per_m`` per metre travelled);
        the largest agreeing set is kept.
    relocalize : RelocalizeConfig
        Thresholds of the relocalisation decision.
    """

    relocalize_every: int = 3
    min_links: int = 2
    agree_m: float = 0.3
    agree_deg: float = 5.0
    drift_deg_per_m: float = 0.5
    relocalize: RelocalizeConfig = field(default_factory=RelocalizeConfig)


@dataclass
class Link:
    """A relocalisation of new keyframe ``new`` (session-local id) against old keyframe ``old``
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
        raise ValueError(f"{old_path}: the map has no optimised poses (an interrupted run?)")
    if not old.landmarks:
        raise ValueError(f"{old_path}: the map has no landmarks to relocalise against")


def run_joined(
    sequence: Sequence,
    old_map: str | Path,
    out: str | Path,
    config: RunConfig | None = None,
    join: JoinConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run ``sequence``, relocalise it in ``old_map``, optimise both, write ``out``; the summary."""
    config = config or RunConfig()
    join = join or JoinConfig()
    old_path = Path(old_map)
    start = time.perf_counter()
    old = load_map(old_path)
    check_compatible(old, config, sequence.camera, old_path)
    relocalizer = Relocalizer(old, join.relocalize)

    fe, candidates = _frontend_with_relocalisation(sequence, config, relocalizer, join, progress)
    links = consistent_links(candidates, fe, config, join)
    n_old = len(old.keyframes)
    factors, initial = _joint_graph(old, fe, links, config, join)
    # the initial estimate is built here; the relocalisation factors join keys of two sessions,
    # which the keyframe-by-keyframe iSAM2 schedule does not handle: batch
    be = optimise(factors, initial, dataclasses.replace(config.graph, init="odometry", optimizer="batch"))
    summary = _summary(old, fe, be, candidates, links, initial, config, join)
    summary["seconds"] = time.perf_counter() - start
    save_map(out, _merged_map(old, sequence, fe, be, config, summary, n_old))
    return summary


def _frontend_with_relocalisation(sequence, config, relocalizer, join, progress):
    """The new run's front end; every ``relocalize_every``-th keyframe relocalised on the way."""
    t0 = time.perf_counter()
    frontend = Frontend(sequence.camera, config)
    if relocalizer.database.alphas is not None:
        frontend.database.alphas = relocalizer.database.alphas
    links: list[Link] = []
    n = 0
    for frame in sequence:
        kf = frontend.process(frame)
        n += 1
        if kf is not None and kf.id % join.relocalize_every == 0:
            r = relocalizer.relocalize(frame.image)
            if r.recognised and r.pose is not None and r.covariance is not None:
                ref = r.reference_keyframe
                links.append(Link(ref, kf.id, r.pose, r.covariance, r.num_inliers, r.rmse_px))
        if progress is not None:
            progress(n, len(sequence))
    frontend.finish()
    fe = FrontendResult(
        frontend.keyframes, frontend.database.landmarks, frontend.hypotheses, n, time.perf_counter() - t0,
        frontend.stats, frontend.database.alphas, frontend.trifocal_rejections,
    )  # fmt: skip
    return fe, links


def consistent_links(
    links: list[Link], fe: FrontendResult, config: RunConfig, join: JoinConfig
) -> list[Link]:
    """The largest set of relocalisations that agree on where the new run's odometry frame is.

    Each relocalisation ``i`` implies ``map_T_odometry = world_T_camera_i @ inv(odometry_i)``; two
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


def _joint_graph(old: MapData, fe: FrontendResult, links: list[Link], config: RunConfig, join: JoinConfig):
    n_old = len(old.keyframes)
    factors = [dataclasses.replace(f) for f in old.factors]
    accepted = [h for h in fe.hypotheses if h.accepted]
    new = make_factors(
        [k.odometry_pose for k in fe.keyframes],
        [k.path_length for k in fe.keyframes],
        [(h.match, h.query, h.relative_pose, h.covariance) for h in accepted],
        config.graph,
    )
    joined = len(links) >= join.min_links
    for f in new:
        if f.kind == "prior" and joined:
            continue  # the relocalisations place the new run
        factors.append(dataclasses.replace(f, keys=tuple(k + n_old for k in f.keys)))
    old_poses = list(old.optimized_poses)
    for link in links if joined else []:
        rel = invert(old_poses[link.old]) @ link.world_T_camera
        cov = link.covariance * config.graph.loop_covariance_scale
        factors.append(Factor("relocalization", (link.old, n_old + link.new), rel, cov,
                              robust=config.graph.robust_kernel))  # fmt: skip
    odometry = [k.odometry_pose for k in fe.keyframes]
    if joined:
        best = max(links, key=lambda lk: lk.inliers)
        world_T_odo = best.world_T_camera @ invert(odometry[best.new])
        odometry = [world_T_odo @ T for T in odometry]
    return factors, old_poses + odometry


def _summary(old, fe, be, candidates, links, initial, config, join) -> dict:
    n_old = len(old.keyframes)
    kept = [f for f in be.factors if f.kind == "relocalization"]
    rejected = [k for k in be.rejected_loops if be.factors[k].kind == "loop"]
    session = summarise(
        fe, dataclasses.replace(be, poses=be.poses[n_old:], rejected_loops=rejected),
        loops_in_graph(fe.hypotheses, be.factors, n_old), config,
    )  # fmt: skip
    summary: dict = {
        "sessions": 2,
        "joined": bool(kept),
        "keyframes_old": n_old,
        "keyframes_new": len(fe.keyframes),
        "relocalisations_tried": sum(1 for k in fe.keyframes if k.id % join.relocalize_every == 0),
        "relocalisations": len(candidates),
        "relocalisations_consistent": len(links),
        "relocalisation_factors_kept": sum(f.active for f in kept),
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
            # the baseline: the new run placed by its best relocalisation alone, nothing optimised
            ate_joined_placed_by_one_relocalisation_m=ate_rmse(gts, initial, ts),
            ate_old_session_m=ate_rmse(gts[:n_old], be.poses[:n_old], ts[:n_old]),
            ate_new_session_m=ate_rmse(gts[n_old:], be.poses[n_old:], ts[n_old:]),
            relocalisation_errors_m=[round(e, 3) for e in right],
        )
    return summary


def _link_error(link: Link, gt_new: np.ndarray, old: MapData) -> float:
    """Position error of a relocalisation against the truth, in the old map's frame: the old
    keyframe's optimised pose carries the map's own error, so the truth is moved by it."""
    k = old.keyframes[link.old]
    map_T_true = old.optimized_poses[link.old] @ invert(k.gt_pose)
    return float(np.linalg.norm((map_T_true @ gt_new)[:3, 3] - link.world_T_camera[:3, 3]))


def _merged_map(old, sequence, fe, be, config, summary, n_old) -> MapData:
    new_kfs = [dataclasses.replace(k, id=k.id + n_old) for k in fe.keyframes]
    first_lm = len(old.landmarks)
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
    in_graph = list(old.loops_in_graph) + loops_in_graph(fe.hypotheses, be.factors, n_old)
    sessions = [
        *(old.sessions or [{"source": old.source, "first_keyframe": 0, "keyframes": n_old}]),
        {"source": sequence.source, "first_keyframe": n_old, "keyframes": len(fe.keyframes),
         "joined": summary["joined"]},
    ]  # fmt: skip
    return dataclasses.replace(
        old,
        config=config.to_dict(),
        keyframes=list(old.keyframes) + new_kfs,
        optimized_poses=be.poses,
        landmarks=list(old.landmarks) + new_lms,
        factors=be.factors,
        # the joint graph has no walls (--wall-lines is refused with --map): the old session's wall
        # factors were not in this optimisation, and their chi-square was of the old poses
        wall_line_factors=[],
        wall_planes=[],
        wall_plane_factors=[],
        hypotheses=list(old.hypotheses) + new_hyps,
        loops_in_graph=in_graph,
        summary=summary,
        sessions=sessions,
    )
