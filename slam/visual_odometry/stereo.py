"""``--odometry stereo``: feature-based stereo odometry (KLT corners, stereo depth, PnP RANSAC).

The 3D points of a VO keyframe's corners come from the stereo pair: the pair is rectified
(Bouguet, ``cv2.stereoRectify`` + ``cv2.initUndistortRectifyMap``; KITTI's images are rectified
already), each corner is moved into the rectified left image, matched along its row in the
rectified right image (:func:`geometry.stereo.row_disparities`) and placed at depth
``z = f b / d``; the point is then rotated back into the frames' own camera (rectification is a
pure rotation ``R1`` of the left camera), so the tracker
(:class:`slam.visual_odometry.tracking.KeyframeTracker`) works on the frames as the front end
sees them (undistorted, not rectified) and the poses are the frames' camera's.  The right image is
read only at VO keyframes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from geometry.camera import PinholeCamera
from geometry.stereo import rectify, row_disparities
from slam.io.sequence import Frame, StereoRig
from slam.visual_odometry.tracking import KeyframeTracker, TrackerConfig


class StereoPoints:
    """3D points of pixels of a frame from its stereo pair (the tracker's ``points_3d``).

    Parameters
    ----------
    rig : StereoRig
        The second camera, as the reader gives it.
    camera : PinholeCamera
        The frames' (undistorted, unrectified) camera.
    config : TrackerConfig
        The tracker's settings.
    """

    def __init__(self, rig: StereoRig, camera: PinholeCamera, config: TrackerConfig):
        import cv2

        self.rig, self.camera, self.config = rig, camera, config
        size = (camera.width, camera.height)
        if rig.rectified:
            self.R1 = np.eye(3)
            self.K = camera.K
            self.baseline = rig.baseline
            self.maps = None
        else:
            rect = rectify(rig.left_K, rig.left_distortion, rig.right_K, rig.right_distortion, rig.size,
                           rig.left_T_right)  # fmt: skip
            self.R1, self.K, self.baseline = rect.R1, rect.K, rect.baseline
            # the left image is the frame's (already undistorted to `camera`); the right one as read
            left = cv2.initUndistortRectifyMap(camera.K, None, rect.R1, rect.P1, size, cv2.CV_16SC2)
            right = cv2.initUndistortRectifyMap(np.asarray(rig.right_K, float),
                                                np.asarray(rig.right_distortion, float), rect.R2, rect.P2,
                                                size, cv2.CV_16SC2)  # fmt: skip
            self.maps = (left, right)
        K = self.K
        self.rectified = PinholeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], camera.width, camera.height)

    def rectified_pair(self, frame: Frame) -> tuple[np.ndarray, np.ndarray] | None:
        """The rectified left and right images of ``frame``, or ``None`` without a right image."""
        import cv2

        right = self.rig.right_image(frame)
        if right is None:
            return None
        if self.maps is None:
            return frame.image, right
        (l1, l2), (r1, r2) = self.maps
        return cv2.remap(frame.image, l1, l2, cv2.INTER_LINEAR), cv2.remap(right, r1, r2, cv2.INTER_LINEAR)

    def __call__(self, frame: Frame, pixels: np.ndarray) -> np.ndarray:
        import cv2

        out = np.full((len(pixels), 3), np.nan)
        pair = self.rectified_pair(frame)
        if pair is None or not len(pixels):
            return out
        if self.maps is None:
            rect = np.asarray(pixels, float).reshape(-1, 2)
        else:
            rect = cv2.undistortPoints(np.asarray(pixels, np.float64).reshape(-1, 1, 2), self.camera.K, None,
                                       R=self.R1, P=self.K).reshape(-1, 2)  # fmt: skip
        d = row_disparities(*pair, rect)
        ok = np.isfinite(d)
        X = self.rectified.backproject(rect[ok], self.rectified.fx * self.baseline / d[ok])
        out[ok] = X @ self.R1  # rectified left -> the frame's camera: R1^T x
        return out


def stereo_frames(
    frames: Iterator[Frame], rig: StereoRig, config: TrackerConfig, stats: dict | None = None
) -> Iterator[Frame]:
    """``frames`` with ``odometry_pose`` from feature-based stereo odometry.

    ``stats``, if given, receives the tracker's counters and seconds at the end.
    """
    tracker = None
    for f in frames:
        if tracker is None:
            tracker = KeyframeTracker(f.camera, StereoPoints(rig, f.camera, config), config, "stereo")
        yield dataclasses.replace(f, odometry_pose=tracker.track(f))
    if stats is not None and tracker is not None:
        stats.update(tracker.stats)
