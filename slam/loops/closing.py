"""Loop closing as a stage of the pipeline: one query of the location database per keyframe.

The stage runs after the front end has described a keyframe and before that keyframe's landmarks
are learned, so that a keyframe never matches landmarks it taught the database itself.  It keeps
every hypothesis it made, accepted or not, with the reason; the pipeline writes them to the map.
"""

from __future__ import annotations

import numpy as np

from geometry.camera import PinholeCamera
from landmarks import LocationDatabase
from landmarks.recognition.place import PlaceAnswer
from landmarks.recognition.walk import WalkDecision, WalkDecisionConfig
from slam.config import LoopConfig
from slam.loops.detection import LoopContext, detect_loop
from slam.loops.revisits import LookAway, look_away_angle_deg
from slam.types import Keyframe, KeyframeObservation, LoopHypothesis


class LoopCloser:
    """Loop hypotheses of the keyframes of one run, in the order they were made.

    Parameters
    ----------
    camera : PinholeCamera
        The run's camera (PnP of the verified points).
    config : LoopConfig
        Thresholds of the method (:func:`slam.loops.detection.detect_loop`); ``enabled = False``
        makes the stage answer nothing.
    """

    def __init__(self, camera: PinholeCamera, config: LoopConfig) -> None:
        self.camera = camera
        self.config = config
        self.hypotheses: list[LoopHypothesis] = []
        self.look_away = LookAway(look_away_angle_deg(camera, config.look_away_fov_fraction))
        self.walk: WalkDecision | None = None
        self._regions: list[np.ndarray] = []  # per keyframe: its regions' descriptors
        if config.walk_decision:
            try:  # "recent" is the path and look-away rules' business, not a count of keyframes
                self.walk = WalkDecision(WalkDecisionConfig(sequence=config.walk_sequence, exclude=0))
            except ValueError as exc:
                raise ValueError(f"[loops] walk_sequence: {exc}") from None

    def query(
        self, obs: KeyframeObservation, database: LocationDatabase, keyframes: list[Keyframe]
    ) -> LoopHypothesis | None:
        """The keyframe's best loop candidate against the landmarks learned so far, or None.

        ``keyframes`` are the run's keyframes up to and including ``obs.keyframe`` (their
        odometry poses and path lengths decide which landmarks are far enough back).
        """
        if not self.config.enabled:
            return None
        for k in keyframes[len(self.look_away.first) :]:
            self.look_away.add(k.odometry_pose)
        query = obs.keyframe.id
        poses = [k.odometry_pose for k in keyframes]
        paths = [k.path_length for k in keyframes]

        def out_of_view(k: int) -> bool:
            return self.look_away.out_of_view(k, query)

        near = None
        if self.walk is not None:
            ctx = LoopContext(query, obs.image, database, poses, paths, self.camera, self.config, out_of_view)
            answer = self._walk_answer(obs, ctx)
            if answer.place is not None:
                place, reach = int(answer.place), self.config.link_search_keyframes

                def near(k: int) -> bool:
                    return abs(k - place) <= reach

        hyp = detect_loop(query, obs.image, obs.patches, obs.descriptors, database, poses, paths, self.camera,
                          self.config, out_of_view, near)  # fmt: skip
        if hyp is not None:
            self.hypotheses.append(hyp)
        return hyp

    def _walk_answer(self, obs: KeyframeObservation, ctx: LoopContext) -> PlaceAnswer:
        """The walk decision of keyframe ``ctx.query_id`` among the keyframes far enough back."""
        assert self.walk is not None
        dims = obs.descriptors.shape[1:] if obs.descriptors.ndim == 2 else (0,)
        while len(self._regions) < ctx.query_id:  # a keyframe that asked nothing: no regions to compare
            self._regions.append(np.zeros((0, *dims)))
            self.walk.decide(np.zeros(len(self.walk)))
        old = np.array([ctx.is_old(k) for k in range(ctx.query_id)], dtype=bool)
        db = ctx.database
        profile = region_profile(obs.descriptors, self._regions, self.config.min_similarity, db.descriptor,
                                 db.alphas)  # fmt: skip
        self._regions.append(np.asarray(obs.descriptors, dtype=float))
        return self.walk.decide(profile, old)


def region_profile(
    query: np.ndarray,
    keyframes: list[np.ndarray],
    min_similarity: float,
    descriptor: str = "patch",
    alphas: np.ndarray | None = None,
) -> np.ndarray:
    """Per earlier keyframe, how far the query's regions are alike: for each query region, its
    best similarity (:func:`landmarks.classify.descriptor_similarities` of the run's descriptor,
    the NCC scale) to that keyframe's regions above ``min_similarity`` (T_A), summed.  The walk
    decision's profile: every region of every keyframe counts, learned or not, so that the
    keyframes just walked are in it too."""
    from landmarks.classify import descriptor_similarities

    out = np.zeros(len(keyframes))
    sizes = np.array([len(d) for d in keyframes], dtype=int)
    if not len(query) or not sizes.sum():
        return out
    stacked = np.concatenate([d for d in keyframes if len(d)])
    sim = descriptor_similarities(np.asarray(query, dtype=float), stacked, descriptor, alphas)
    starts = np.concatenate([[0], np.cumsum(sizes[sizes > 0])[:-1]])
    best = np.maximum.reduceat(sim, starts, axis=1)  # (query regions, keyframes with regions)
    out[sizes > 0] = np.clip(best - min_similarity, 0.0, None).sum(axis=0)
    return out
