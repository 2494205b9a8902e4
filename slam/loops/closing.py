"""Loop closing as a stage of the pipeline: one query of the location database per keyframe.

The stage runs after the front end has described a keyframe and before that keyframe's landmarks
are learned, so that a keyframe never matches landmarks it taught the database itself.  It keeps
every hypothesis it made, accepted or not, with the reason; the pipeline writes them to the map.
"""

from __future__ import annotations

from geometry.camera import PinholeCamera
from landmarks import LocationDatabase
from slam.config import LoopConfig
from slam.loops.detection import detect_loop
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
        hyp = detect_loop(
            obs.keyframe.id,
            obs.image,
            obs.patches,
            obs.descriptors,
            database,
            [k.odometry_pose for k in keyframes],
            [k.path_length for k in keyframes],
            self.camera,
            self.config,
            lambda k: self.look_away.out_of_view(k, query),
        )
        if hyp is not None:
            self.hypotheses.append(hyp)
        return hyp
