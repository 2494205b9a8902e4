"""Stage 1, the front end: keyframes and salient-patch landmarks, one frame at a time.

:class:`Frontend` selects keyframes by odometry, describes each keyframe's salient regions, follows
landmark candidates from keyframe to keyframe and learns those seen in ``min_views`` consecutive
keyframes into its :class:`landmarks.LocationDatabase`.  Loop closing is the next stage
(:mod:`slam.loops`); it reads the same keyframe observation and the database.
"""

from slam.frontend.tracker import (
    TRIFOCAL_MODES,
    WALL_SOURCES,
    Frontend,
    FrontendResult,
    KeyframeObservation,
    select_keyframe,
)
from slam.types import Keyframe

__all__ = [
    "TRIFOCAL_MODES",
    "WALL_SOURCES",
    "Frontend",
    "FrontendResult",
    "Keyframe",
    "KeyframeObservation",
    "select_keyframe",
]
