"""Odometry sources for sequences that lack one (``--odometry``).

The pipeline needs odometry: the front end chooses keyframes by it, triangulates with it and
bounds loop closures by it.  ``--odometry`` chooses where it comes from:

``sequence``
    the sequence's own (an odometry file or topic); the default.  An error listing the other
    choices when the sequence has none.
``FILE``
    a TUM trajectory file (``t tx ty tz qx qy qz qw`` of ``world_T_camera``), associated to the
    frames by timestamp as the TUM tools do.
``gt``
    the ground truth itself (an upper bound: no drift to correct).
``gt-noisy:SEED[?key=value&...]``
    the ground truth perturbed by :class:`DriftModel`, seeded: a drifting odometry with known
    truth, for loop-closing experiments on sequences that only have ground truth.
``rgbd[?key=value&...]``
    feature-based RGB-D odometry (:mod:`slam.visual_odometry.rgbd`: KLT corners tracked from a VO
    keyframe, 3D from its depth, PnP RANSAC), for sequences with depth images (TUM RGB-D, the
    rendered hallway); keys: :class:`slam.visual_odometry.tracking.TrackerConfig`'s fields.
``rgbd-dense[?key=value&...]``
    frame-to-frame dense RGB-D odometry through Open3D (:class:`RgbdOdometry`), the ``rgbd`` of
    earlier versions; 20-35 times slower.
``stereo[?key=value&...]``
    feature-based stereo odometry (:mod:`slam.visual_odometry.stereo`), for sequences with a
    second camera (EuRoC ``cam1``, KITTI ``image_1``).

Without ``--odometry`` (``choice`` ``None``) a sequence with no odometry of its own gets ``rgbd``
when it has depth, else ``stereo`` when it has a second camera; an explicit ``sequence`` takes
the sequence's own or stops.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry.se3 import invert
from slam.io.common import SequenceError, poses_at, read_tum_trajectory
from slam.io.sequence import Frame, Sequence

log = logging.getLogger("slam.io")

CHOICES = ("sequence", "FILE (TUM trajectory)", "gt", "gt-noisy:SEED", "rgbd", "rgbd-dense", "stereo")

#: Where a format's second camera would be, for the message when stereo odometry has none.
SECOND_CAMERA = {"euroc": "mav0/cam1", "kitti": "image_1 and a P1: line in calib.txt"}


@dataclass(frozen=True)
class DriftModel:
    """Ground truth turned into drifting odometry, one frame-to-frame step at a time.

    Each step's true relative motion ``prev_T_cur`` (translation ``t``, rotation angle ``a``,
    time ``dt``) is measured as ``Exp(w) R``, ``(1 + scale_bias) t + e`` with independent
    Gaussian noise per axis:

    - ``e ~ N(0, (sigma_d_frac |t| + sigma_d_min)^2)`` metres,
    - ``w ~ N(0, (sigma_theta_deg_per_m |t| + sigma_theta_frac a + sigma_theta_min_deg)^2)``,
      plus a constant bias rotation of ``yaw_drift_deg_per_s dt`` about the camera's y axis
      (image down: yaw for a forward-looking camera), the slow heading drift of real odometry;

    and the noisy steps are chained from the first frame's true pose, so the error grows with
    distance and time as a random walk plus a bias.  Defaults are a mediocre visual odometry:
    2 % of distance, about 1 deg of heading per metre, 0.2 deg/s of yaw drift.

    Attributes
    ----------
    sigma_d_frac, sigma_d_min : float
        Translation noise: fraction of the step length, and a floor per step (metres).
    sigma_theta_deg_per_m, sigma_theta_frac, sigma_theta_min_deg : float
        Rotation noise per metre moved, as a fraction of the step's rotation, and a floor (degrees).
    yaw_drift_deg_per_s : float
        Heading bias per second.
    scale_bias : float
        Systematic scale error of every translation.
    """

    sigma_d_frac: float = 0.02
    sigma_d_min: float = 0.0002
    sigma_theta_deg_per_m: float = 1.0
    sigma_theta_frac: float = 0.02
    sigma_theta_min_deg: float = 0.01
    yaw_drift_deg_per_s: float = 0.2
    scale_bias: float = 0.01

    def step(self, rel: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray:
        """The noisy measurement of one true relative motion ``rel`` (4x4) taking ``dt`` seconds."""
        from scipy.spatial.transform import Rotation

        t = rel[:3, 3]
        d = float(np.linalg.norm(t))
        angle = float(Rotation.from_matrix(rel[:3, :3]).magnitude())
        sigma_t = self.sigma_d_frac * d + self.sigma_d_min
        sigma_r = np.radians(self.sigma_theta_deg_per_m * d + self.sigma_theta_min_deg) + (
            self.sigma_theta_frac * angle
        )
        w = rng.normal(0.0, sigma_r, 3) + np.array([0.0, np.radians(self.yaw_drift_deg_per_s) * dt, 0.0])
        out = np.eye(4)
        out[:3, :3] = Rotation.from_rotvec(w).as_matrix() @ rel[:3, :3]
        out[:3, 3] = (1.0 + self.scale_bias) * t + rng.normal(0.0, sigma_t, 3)
        return out


@dataclass(frozen=True)
class RgbdOdometry:
    """Frame-to-frame dense RGB-D odometry (``--odometry rgbd-dense``): Open3D's
    ``compute_rgbd_odometry`` with the hybrid (photometric and geometric) Jacobian, each frame
    registered to the previous one.

    The steps are chained from the first frame's ground-truth pose when the sequence has one (so
    that the odometry is in the ground truth's frame, as ``gt-noisy`` is), else from the identity.
    Each registration starts from the previous step (constant velocity): the steps of a moving
    camera are alike, so that start lies closer to the answer than no motion does.  A registration
    Open3D reports as failed is replaced by the previous step, with a warning.

    Attributes
    ----------
    depth_min, depth_max : float
        Depth range used (metres); Open3D's default maximum (4 m) drops the far end of a hallway.
    depth_diff_max : float
        Largest depth difference (metres) of a correspondence.
    iterations : tuple of int
        Gauss-Newton iterations per pyramid level, coarse to fine (Open3D's default).
    """

    depth_min: float = 0.1
    depth_max: float = 8.0
    depth_diff_max: float = 0.07
    iterations: tuple[int, ...] = (20, 10, 5)

    def option(self):
        """The ``open3d.pipelines.odometry.OdometryOption`` of these settings."""
        import open3d as o3d

        return o3d.pipelines.odometry.OdometryOption(
            iteration_number_per_pyramid_level=o3d.utility.IntVector(list(self.iterations)),
            depth_diff_max=self.depth_diff_max, depth_min=self.depth_min, depth_max=self.depth_max,
        )  # fmt: skip


def _parse_parameters(text: str, query: str, cls, what: str) -> dict:
    """``key=value&...`` into keyword arguments of the dataclass ``cls`` (numbers only)."""
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for part in filter(None, query.split("&")):
        key, _, value = part.partition("=")
        if key not in fields:
            raise SequenceError(
                f"--odometry {text}: unknown {what} parameter {key!r}; known: {', '.join(sorted(fields))}"
            )
        try:
            kwargs[key] = float(value)
        except ValueError:
            raise SequenceError(f"--odometry {text}: {key} must be a number, got {value!r}") from None
    return kwargs


def parse_gt_noisy(text: str) -> tuple[int, DriftModel]:
    """``gt-noisy:SEED[?key=value&...]`` (keys: :class:`DriftModel`'s fields)."""
    body = text[len("gt-noisy:") :]
    seed_text, _, query = body.partition("?")
    try:
        seed = int(seed_text)
    except ValueError:
        raise SequenceError(f"--odometry {text}: expected gt-noisy:SEED with an integer seed") from None
    return seed, DriftModel(**_parse_parameters(text, query, DriftModel, "drift"))


def parse_rgbd(text: str) -> RgbdOdometry:
    """``rgbd-dense[?key=value&...]`` (keys: :class:`RgbdOdometry`'s depth settings)."""
    kwargs = _parse_parameters(text, text.partition("?")[2], RgbdOdometry, "RGB-D odometry")
    if "iterations" in kwargs:
        raise SequenceError(f"--odometry {text}: iterations cannot be set from the command line")
    return RgbdOdometry(**kwargs)


def parse_tracker(text: str, what: str):
    """``rgbd[?key=value&...]`` / ``stereo[?...]``: a
    :class:`slam.visual_odometry.tracking.TrackerConfig` (integer fields take integers).

    A setting of Open3D's dense odometry alone (``depth_diff_max``) names ``rgbd-dense``."""
    from slam.visual_odometry.tracking import TrackerConfig

    types = {f.name: type(f.default) for f in dataclasses.fields(TrackerConfig)}
    kwargs = {}
    for part in filter(None, text.partition("?")[2].split("&")):
        key, _, value = part.partition("=")
        if key not in types:
            dense = {f.name for f in dataclasses.fields(RgbdOdometry)} - set(types)
            hint = f" ({key} is a setting of rgbd-dense, Open3D's dense odometry)" if key in dense else ""
            raise SequenceError(
                f"--odometry {text}: unknown {what} parameter {key!r}{hint}; "
                f"known: {', '.join(sorted(types))}"
            )
        try:
            kwargs[key] = types[key](value)
        except ValueError:
            kind = "an integer" if types[key] is int else "a number"
            raise SequenceError(f"--odometry {text}: {key} must be {kind}, got {value!r}") from None
    return TrackerConfig(**kwargs)


def noisy_trajectory(
    gt: list[np.ndarray], stamps: list[float], seed: int, model: DriftModel
) -> list[np.ndarray]:
    """The drifting odometry of a ground-truth trajectory (starts at its first pose)."""
    rng = np.random.default_rng(seed)
    out = [np.asarray(gt[0], float).copy()]
    for k in range(1, len(gt)):
        rel = invert(gt[k - 1]) @ gt[k]
        out.append(out[-1] @ model.step(rel, stamps[k] - stamps[k - 1], rng))
    return out


def with_odometry(sequence: Sequence, choice: str | None) -> Sequence:
    """``sequence`` with its odometry taken from ``choice`` (see the module docstring)."""
    meta = sequence.metadata
    has_gt = meta.get("has_ground_truth", False)
    if choice is None and not meta.get("has_odometry", True):
        # the sequence's own cameras, when they can give odometry
        if meta.get("has_depth"):
            choice = "rgbd"
        elif sequence.stereo is not None:
            choice = "stereo"
        if choice is not None:
            log.info(
                "%s: no odometry of its own; --odometry %s (from its own cameras)", sequence.source, choice
            )
    choice = choice or "sequence"
    name = choice.partition("?")[0]
    if choice == "sequence":
        if not meta.get("has_odometry", True):
            raise SequenceError(
                f"{sequence.source}: this sequence has no odometry; choose a source with --odometry: "
                "FILE (a TUM trajectory), "
                + ("gt-noisy:SEED (its ground truth with drift), gt (its ground truth)" if has_gt else
                   "gt-noisy:SEED or gt (these need ground truth, which this sequence lacks too)")
                + "; rgbd needs depth images and stereo a second camera, which it lacks"
            )  # fmt: skip
        return sequence
    if choice == "gt" or choice.startswith("gt-noisy:"):
        if not has_gt:
            raise SequenceError(
                f"{sequence.source}: --odometry {choice} needs ground truth; the sequence has none"
            )
        seed, model = parse_gt_noisy(choice) if choice != "gt" else (0, None)
        return _derived(sequence, choice, lambda frames: _from_gt(frames, seed, model))
    if name in ("rgbd", "rgbd-dense"):
        if meta.get("has_depth") is False:
            raise SequenceError(
                f"{sequence.source}: --odometry {name} needs depth images; the sequence has none "
                f"(choose one of: {', '.join(c for c in CHOICES if not c.startswith('rgbd'))})"
            )
        if name == "rgbd-dense":
            params = parse_rgbd(choice)
            return _derived(sequence, choice, lambda frames: _from_rgbd(frames, params))
        config = parse_tracker(choice, "RGB-D odometry")

        def rgbd(frames):
            from slam.visual_odometry.rgbd import rgbd_frames

            return rgbd_frames(frames, config)

        return _derived(sequence, choice, rgbd)
    if name == "stereo":
        if sequence.stereo is None:
            where = SECOND_CAMERA.get(meta.get("format"), "a reader that gives one: EuRoC, KITTI")
            raise SequenceError(
                f"{sequence.source}: --odometry stereo needs a second camera ({where}); the sequence has "
                f"none (choose one of: {', '.join(c for c in CHOICES if c != 'stereo')})"
            )
        config = parse_tracker(choice, "stereo odometry")
        rig = sequence.stereo()  # the second camera's calibration and listing: errors now, not mid-run

        def stereo(frames):
            from slam.visual_odometry.stereo import stereo_frames

            return stereo_frames(frames, rig, config)

        return _derived(sequence, choice, stereo)
    path = Path(choice)
    if not path.is_file():
        raise SequenceError(f"--odometry {choice}: no such file; choose one of: {', '.join(CHOICES)}")
    traj = read_tum_trajectory(path)
    return _derived(sequence, choice, lambda frames: _from_file(frames, traj))


def _derived(sequence: Sequence, choice: str, transform) -> Sequence:
    meta = {**sequence.metadata, "odometry": choice, "has_odometry": True}
    source = sequence.source + ("&" if "?" in sequence.source else "?") + f"odometry={choice}"
    return dataclasses.replace(
        sequence, source=source, frames=lambda: transform(sequence.frames()), metadata=meta
    )


def _from_gt(frames: Iterator[Frame], seed: int, model: DriftModel | None) -> Iterator[Frame]:
    # Fresh generator per pass: every pass over the sequence yields the same odometry.
    rng = np.random.default_rng(seed)
    prev_gt, prev_t, odo = None, None, None
    for f in frames:
        if f.gt_pose is None:
            log.warning("frame %d (t=%.6f): no ground-truth pose to derive odometry from; frame skipped",
                        f.index, f.timestamp)  # fmt: skip
            continue
        if model is None:
            odo = f.gt_pose
        elif odo is None:
            odo = f.gt_pose.copy()
        else:
            odo = odo @ model.step(invert(prev_gt) @ f.gt_pose, f.timestamp - prev_t, rng)
        prev_gt, prev_t = f.gt_pose, f.timestamp
        yield dataclasses.replace(f, odometry_pose=odo)


def _from_file(frames: Iterator[Frame], traj) -> Iterator[Frame]:
    for f in frames:
        (pose,) = poses_at(np.array([f.timestamp]), traj)
        if pose is None:
            log.warning("frame %d (t=%.6f): no odometry pose in %s within 0.02 s; frame skipped",
                        f.index, f.timestamp, traj.path)  # fmt: skip
            continue
        yield dataclasses.replace(f, odometry_pose=pose)


def _rgbd_image(frame: Frame, params: RgbdOdometry):
    import open3d as o3d

    # grey 8-bit image and float depth in metres: Open3D scales the intensity to [0, 1] itself
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.image)),
        o3d.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32)),
        depth_scale=1.0, depth_trunc=params.depth_max, convert_rgb_to_intensity=True,
    )  # fmt: skip


def _from_rgbd(frames: Iterator[Frame], params: RgbdOdometry) -> Iterator[Frame]:
    import open3d as o3d

    option, jacobian = params.option(), o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    prev, pose, step, intrinsic = None, None, np.eye(4), None
    for f in frames:
        if f.depth is None:
            log.warning("frame %d (t=%.6f): no depth image for RGB-D odometry; frame skipped",
                        f.index, f.timestamp)  # fmt: skip
            continue
        cur = _rgbd_image(f, params)
        if prev is None:
            c = f.camera
            intrinsic = o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.fx, c.fy, c.cx, c.cy)
            pose = np.eye(4) if f.gt_pose is None else np.asarray(f.gt_pose, float).copy()
        else:
            # source = this frame, target = the previous one: the result is previous_T_current
            ok, found, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                cur, prev, intrinsic, step, jacobian, option
            )
            if ok:
                step = np.asarray(found)
            else:
                log.warning("frame %d (t=%.6f): RGB-D odometry failed; the previous motion is assumed",
                            f.index, f.timestamp)  # fmt: skip
            pose = pose @ step
        prev = cur
        yield dataclasses.replace(f, odometry_pose=pose.copy())
