"""``--odometry rgbd``: feature-based RGB-D odometry (KLT corners, depth, PnP RANSAC).

The 3D points of a VO keyframe's corners are back-projected from its depth image; the tracking
is :class:`slam.visual_odometry.tracking.KeyframeTracker`.  Open3D's dense odometry stays available as
``--odometry rgbd-dense`` (:class:`slam.io.odometry.RgbdOdometry`): this one is 20-35 times
faster at 640x480 and no less accurate on TUM RGB-D (``docs/benchmarks.md``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from slam.io.sequence import Frame
from slam.visual_odometry.tracking import KeyframeTracker, TrackerConfig

#: Largest depth step (fraction of the depth) inside a corner's 3x3 neighbourhood: a corner on an
#: object's silhouette has no single depth, and the sensor's value there belongs to either side.
DEPTH_STEP = 0.03


def depth_points(frame: Frame, pixels: np.ndarray) -> np.ndarray:
    """Camera-frame points of ``pixels`` from ``frame.depth``; NaN without a sound depth.

    A pixel's depth is refused when it is missing (0), or when its 3x3 neighbourhood spans more
    than :data:`DEPTH_STEP` of it (a depth edge).
    """
    out = np.full((len(pixels), 3), np.nan)
    if frame.depth is None or not len(pixels):
        return out
    h, w = frame.depth.shape
    u = np.clip(np.rint(pixels[:, 0]).astype(int), 1, w - 2)
    v = np.clip(np.rint(pixels[:, 1]).astype(int), 1, h - 2)
    around = np.stack([frame.depth[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=1)
    z = around[:, 4].astype(float)
    sound = (around.min(axis=1) > 0) & (around.max(axis=1) - around.min(axis=1) <= DEPTH_STEP * z)
    out[sound] = frame.camera.backproject(pixels[sound], z[sound])
    return out


def rgbd_frames(frames: Iterator[Frame], config: TrackerConfig, stats: dict | None = None) -> Iterator[Frame]:
    """``frames`` with ``odometry_pose`` from feature-based RGB-D odometry.

    Frames without depth are tracked too (their depth is only needed to make a VO keyframe).
    ``stats``, if given, receives the tracker's counters and seconds at the end.
    """
    tracker = None
    for f in frames:
        if tracker is None:
            tracker = KeyframeTracker(f.camera, depth_points, config, "RGB-D", use_depth=True)
        yield dataclasses.replace(f, odometry_pose=tracker.track(f))
    if stats is not None and tracker is not None:
        stats.update(tracker.stats)
