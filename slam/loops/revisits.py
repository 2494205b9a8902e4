"""When an earlier keyframe is "far enough back" to be a loop candidate.

A loop closure says "I have been here before" after having been elsewhere.  Elsewhere is either
far along the path (``[loops] min_separation_m``: a robot in a corridor must not match its last
metres, which it still sees), or out of view: since the old keyframe, the camera's optical axis
turned away by ``look_away_fov_fraction`` of the horizontal field of view, so that the views
before and after the turn share at most that fraction of the image.  A hand-held camera that pans
across a desk and back, or a robot that turns in place, revisits after a path of centimetres; a
robot driving straight never looks away, and the path rule alone applies to it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from geometry.camera import PinholeCamera


def look_away_angle_deg(camera: PinholeCamera, fov_fraction: float) -> float:
    """The turn of the optical axis that takes ``fov_fraction`` of the horizontal field of view."""
    hfov = 2.0 * np.degrees(np.arctan(0.5 * camera.width / camera.fx))
    return float(fov_fraction * hfov)


def first_look_away(poses: Sequence[np.ndarray], angle_deg: float) -> np.ndarray:
    """For each keyframe, the first later keyframe whose optical axis is ``angle_deg`` from its
    own (``len(poses)`` when none is): keyframe ``j`` is out of view from keyframe ``i`` on when
    ``first_look_away(...)[j] <= i``.  ``angle_deg <= 0`` answers "never"."""
    look = LookAway(angle_deg)
    for T in poses:
        look.add(T)
    return np.array([len(poses) if k is None else k for k in look.first], dtype=int)


class LookAway:
    """:func:`first_look_away` kept up to date keyframe by keyframe (loop closing's online form).

    Each new keyframe is compared only with the keyframes that have not yet been looked away
    from (one matrix-vector product a step).
    """

    def __init__(self, angle_deg: float) -> None:
        self.cos_limit = np.cos(np.radians(angle_deg)) if angle_deg > 0 else None
        self.first: list[int | None] = []  # per keyframe: the first keyframe that looked away
        self._open = np.zeros(0, dtype=int)  # keyframes not yet looked away from
        self._open_axes = np.zeros((0, 3))  # their optical axes

    def add(self, pose: np.ndarray) -> None:
        """The next keyframe's ``world_T_camera``."""
        k = len(self.first)
        axis = np.asarray(pose, dtype=float)[:3, 2]
        self.first.append(None)
        if self.cos_limit is None:
            return
        away = self._open_axes @ axis <= self.cos_limit
        for j in self._open[away]:
            self.first[j] = k
        self._open = np.append(self._open[~away], k)
        self._open_axes = np.vstack([self._open_axes[~away], axis])

    def out_of_view(self, keyframe: int, query: int) -> bool:
        """Whether the camera looked away from ``keyframe`` before ``query``."""
        first = self.first[keyframe]
        return first is not None and first <= query
