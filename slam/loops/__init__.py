"""Stage 2, loop closing: each keyframe's regions against the location database.

:mod:`slam.loops.detection` holds the method (tentative matches, places, verification, PnP);
:class:`slam.loops.closing.LoopCloser` is the stage the pipeline runs after the front end's view of
every keyframe, before that keyframe's landmarks are learned.
"""

from slam.loops.closing import LoopCloser
from slam.loops.detection import LoopContext, detect_loop, pnp_covariance, ranked_places, verify_geometry
from slam.types import LoopHypothesis

__all__ = [
    "LoopCloser",
    "LoopContext",
    "LoopHypothesis",
    "detect_loop",
    "pnp_covariance",
    "ranked_places",
    "verify_geometry",
]
