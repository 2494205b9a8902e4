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
    n = len(poses)
    out = np.full(n, n, dtype=int)
    if n == 0 or angle_deg <= 0:
        return out
    axes = np.array([np.asarray(T)[:3, 2] for T in poses], dtype=float)
    cos_limit = np.cos(np.radians(angle_deg))
    for j in range(n - 1):
        away = np.flatnonzero(axes[j + 1 :] @ axes[j] <= cos_limit)
        if len(away):
            out[j] = j + 1 + away[0]
    return out


class LookAway:
    """:func:`first_look_away` kept up to date keyframe by keyframe (loop closing's online form).

    Each new keyframe is compared only with the keyframes that have not yet been looked away
    from, so a run costs one dot product per such keyframe and step.
    """

    def __init__(self, angle_deg: float) -> None:
        self.cos_limit = np.cos(np.radians(angle_deg)) if angle_deg > 0 else None
        self.first: list[int | None] = []  # per keyframe: the first keyframe that looked away
        self._axes: list[np.ndarray] = []
        self._open: list[int] = []

    def add(self, pose: np.ndarray) -> None:
        """The next keyframe's ``world_T_camera``."""
        k = len(self.first)
        axis = np.asarray(pose, dtype=float)[:3, 2]
        if self.cos_limit is not None and self._open:
            open_ = np.array(self._open)
            away = np.stack([self._axes[j] for j in open_]) @ axis <= self.cos_limit
            for j in open_[away]:
                self.first[j] = k
            self._open = open_[~away].tolist()
        self.first.append(None)
        self._axes.append(axis)
        self._open.append(k)

    def out_of_view(self, keyframe: int, query: int) -> bool:
        """Whether the camera looked away from ``keyframe`` before ``query``."""
        first = self.first[keyframe]
        return first is not None and first <= query
