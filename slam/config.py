"""Run configuration: one dataclass per pipeline stage, with documented defaults.

A config file (TOML) holds one table per stage, e.g.::

    [keyframes]
    min_distance_m = 0.3

    [loops]
    min_similarity = 0.85
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class KeyframeConfig:
    """Keyframe selection from odometry.

    Attributes
    ----------
    min_distance_m : float
        A new keyframe once the robot has travelled this far since the last one.
    min_rotation_deg : float
        ... or has turned this much (a ground robot's camera, wheel odometry).
    min_rotation_deg_visual : float
        ... this much when the odometry comes from the cameras (``[graph] odometry_model`` resolved
        to "visual": a hand-held camera or a drone).  Such a camera turns about every axis and
        its motion blur changes between keyframes, so consecutive keyframes must share more of
        their view for a patch to be verified in both: on TUM RGB-D 12 degrees lost most tracks
        (10 landmarks, 58 at 6 degrees); on the rendered hallway 6 degrees made the map's
        absolute error worse (``docs/results/depth-landmarks.md``).
    """

    min_distance_m: float = 0.3
    min_rotation_deg: float = 12.0
    min_rotation_deg_visual: float = 6.0


@dataclass
class FrontendConfig:
    """Landmark detection, tracking over consecutive keyframes and learning.

    Attributes
    ----------
    detector, descriptor : str
        Methods of :func:`landmarks.detect_regions` and :func:`landmarks.describe_regions`.
    min_patch_contrast : float
        Patches whose grey-level standard deviation is lower carry too little texture for NCC.
    twin_similarity : float
        Distinctiveness within one image (seed 000): a region whose descriptor is this similar to
        another region of the same image is dropped, both being ambiguous.
    track_similarity : float
        Descriptor similarity for a tentative match between consecutive keyframes.
    min_views : int
        A landmark is learned only once seen in this many consecutive keyframes (3 in seed 000).
    max_views : int
        Candidates are followed for up to this many keyframes before they are triangulated: a
        longer baseline gives better depth.
    max_reprojection_px : float
        Triangulated landmark points must reproject within this error in every view.
    min_parallax_deg : float
        Points triangulated from less parallax are too uncertain in depth and are dropped.
    min_landmark_points : int
        Landmarks need this many triangulated interior points.
    min_corner_strength : float
        A region becomes a landmark candidate only if ``min_landmark_points`` of its patch's Harris
        corners are localizable (:func:`landmarks.verify.corner_strength`, grey levels squared):
        verification wants each corner within 1 px (``VerifyParams.max_residual``), which at three
        standard deviations of a match with noise sigma in both views needs the corner's smaller
        structure-tensor eigenvalue ``lambda >= 18 sigma^2``; sigma = 3 grey levels gives 162.
        Regions of a blurred frame or small regions upsampled into the 60x60 patch have Harris
        corners all the same, but their candidates were seldom verified in the next keyframe and
        their verifications were most of tracking's time.
    trifocal : str
        "poses": a candidate is learned only if its points in every three consecutive views
        satisfy the trifocal tensor of those views' odometry poses
        (:func:`landmarks.trifocal_check.check_views`); "tracks": the same check with the tensor
        of each keyframe triple estimated by RANSAC from the keyframes' point tracks (Lucas-Kanade
        tracks of Shi-Tomasi corners pooled with the verified corners of every candidate through
        the triple), independent of the poses; "off": no check.
    landmark_depth : str
        Where learned landmark points get their depth (:mod:`slam.frontend.placement`): "depth"
        from the anchor keyframe's depth image or stereo pair (no baseline needed; the points must
        still reproject within ``max_reprojection_px`` in every view), "triangulate" from the
        views' odometry (``min_parallax_deg`` of baseline), or "auto": depth when the sequence
        measures it, triangulation otherwise.  Depth-placed landmarks are checked by depth
        instead of the trifocal tensor (the same three-view constraint with the depth known).
    max_depth_misfit_deg : float
        A depth-placed candidate is refused when the odometry misplaces its patch by more than
        this angle in some view (the median residual of its points): a track that jumped to a
        look-alike, or a failed odometry step.  One degree is a few times the relative rotation
        error of RGB-D and stereo odometry over the few keyframes of a track
        (``docs/results/depth-landmarks.md``), and far below the tens of degrees of a jump.
    track_gate_deg : float
        With depth, a candidate is looked for only near where its anchor points, moved by the
        odometry, fall: a region whose frame puts the candidate's corners farther than this angle
        (at the camera) from there is not verified, and a candidate predicted wholly out of view
        is not followed.  Such a match would be refused at learning anyway (its view's misfit
        would exceed ``max_depth_misfit_deg``); three times that bound leaves the region's frame
        room to be off before refinement (verification's coarse search moves it by up to a third
        of the patch).  Most failed verifications of a hand-held camera were of such regions.
    trifocal_threshold_px : float
        Largest median transfer error of an accepted candidate: correct tracks stay well under
        a pixel, wrong ones (a slide along an edge, a jump to a look-alike) err by pixels to
        hundreds of pixels; the bound also tolerates a few tenths of a degree of relative rotation
        error of the poses over two keyframe steps (docs/results/trifocal.md, "Why 3 px").

    With ``detector = "kadir-brady"`` and ``descriptor = "gabor"`` (seed 000) similarities are
    ``1 - d / 55`` of the Gabor distance ``d``: seed 000's match bound ``d <= 20`` is 0.636, the
    value to give ``twin_similarity``, ``track_similarity`` and the loop thresholds.
    """

    detector: str = "mst-laf"
    descriptor: str = "patch"
    min_patch_contrast: float = 10.0
    twin_similarity: float = 0.9
    track_similarity: float = 0.7
    min_views: int = 3
    max_views: int = 6
    max_reprojection_px: float = 2.0
    min_parallax_deg: float = 3.0
    min_landmark_points: int = 6
    min_corner_strength: float = 162.0
    trifocal: str = "poses"
    trifocal_threshold_px: float = 3.0
    landmark_depth: str = "auto"
    max_depth_misfit_deg: float = 1.0
    track_gate_deg: float = 3.0


@dataclass
class LoopConfig:
    """Loop hypotheses from the location database, their verification and relative pose.

    Attributes
    ----------
    enabled : bool
        Search for loop closures at all.
    min_similarity : float
        T_A, descriptor similarity (NCC of low-resolution patches) of a tentative match.
    top_k : int
        Landmarks considered per query region.
    min_separation_m : float
        Landmarks learned within this odometry path length of the query are not loop candidates
        ...
    look_away_fov_fraction : float
        ... unless the camera looked away from them since: its optical axis turned by this
        fraction of the horizontal field of view, so that the views before and after share at
        most this fraction of the image (:mod:`slam.loops.revisits`; a hand-held camera revisits
        after a turn in place).  0 leaves only the path rule.
    look_alike_similarity : float
        When learned, a landmark this similar to (and verified against) one learned elsewhere
        makes both non-distinctive: they are the repeated structure (doors) the seeds warn about.
    look_alike_min_distance_m : float
        "Elsewhere" means at least this far apart by odometry ...
    odometry_drift_fraction : float
        ... and further than odometry may have drifted over the path between them (metres per
        metre travelled; a bound, not a sigma).
    max_places : int
        Candidate places verified per query, best first (the right place is not always the one
        with the most similar regions).
    min_landmarks : int
        Distinct verified landmarks an accepted closure needs.
    min_inliers : int
        PnP inliers an accepted closure needs.
    ransac_px : float
        PnP RANSAC reprojection threshold.
    max_rmse_px : float
        Largest inlier reprojection RMSE of an accepted closure.
    max_sigma_m, max_sigma_deg : float
        A closure whose PnP covariance leaves the pose less certain than this in its worst
        direction is degenerate (nearly collinear or distant points) and is rejected.
    max_link_distance_m, max_link_angle_deg : float
        A closure links the query to the nearest old keyframe; it is rejected when even that one
        is further than this (the views are then too different to trust the local odometry that
        moves landmarks between keyframes).
    link_search_keyframes : int
        Old keyframes on each side of the landmarks' anchor searched for the nearest one.
    walk_decision : bool
        When none of the ``max_places`` places the tentative matches rank best is accepted nor a
        look-alike, also verify the place the one-walk decision of
        :mod:`landmarks.recognition.walk` names among the keyframes far enough back (the
        keyframe's likeness to every earlier keyframe, normalized, in islands, against the
        keyframes walked since, ``walk_sequence`` keyframes agreeing on one offset).  The likeness
        is :func:`slam.loops.closing.region_profile` of the keyframes' own regions (every region,
        not only the learned landmarks).
    walk_sequence : int
        Keyframes whose contrasts the decision averages along one offset.
    """

    enabled: bool = True
    min_similarity: float = 0.8
    top_k: int = 3
    min_separation_m: float = 8.0
    look_away_fov_fraction: float = 0.5
    look_alike_similarity: float = 0.7
    look_alike_min_distance_m: float = 1.0
    odometry_drift_fraction: float = 0.1
    max_places: int = 3
    min_landmarks: int = 2
    min_inliers: int = 12
    ransac_px: float = 2.0
    max_rmse_px: float = 1.5
    max_sigma_m: float = 0.2
    max_sigma_deg: float = 5.0
    max_link_distance_m: float = 0.45
    max_link_angle_deg: float = 30.0
    link_search_keyframes: int = 6
    walk_decision: bool = True
    walk_sequence: int = 8


@dataclass
class GraphConfig:
    """Factor graph noise models and optimizer.

    Attributes
    ----------
    odometry_sigma_forward, odometry_sigma_lateral : float
        Odometry translation noise, metres per sqrt(metre) travelled.
    odometry_sigma_yaw : float
        Odometry heading noise, radians per sqrt(metre) travelled.
    odometry_sigma_planar : float
        Noise of the motion components a ground robot does not have (height, roll, pitch); small.
    odometry_sigma_floor : float
        Smallest translation sigma of an odometry factor, metres (and radians / 10 for rotation).
    odometry_model : str
        "ground": the sigmas above, a wheeled robot's camera (height, roll and pitch nearly fixed);
        "visual": odometry estimated from the images (``--odometry rgbd``, ``rgbd-dense``,
        ``stereo``) errs in all six degrees of freedom; "auto": "visual" for those sources,
        "ground" otherwise (:func:`slam.backend.graph.odometry_model_for`; the summary's
        ``odometry_model`` says which).
    odometry_sigma_visual : float
        "visual": the sigma of every rotation and translation component, as a fraction of the
        step's rotation angle and length.  Measured on the TUM RGB-D piece with ``rgbd``: the
        rotation error of a keyframe step is a median 7.7 % of its angle (0.53 deg of 7 deg).
    odometry_visual_floor_m : float
        "visual": the least translation sigma of a step; on the same piece the error of a
        keyframe step's translation is a median 7 mm whatever its length (ground truth's own
        error included), so short steps are not made more certain than that allows.
    prior_sigma : float
        Sigma of the prior that anchors the first pose.
    robust_kernel : str
        The treatment of loop closures (:mod:`slam.backend.robust`, shared with ``slam optimize
        --robust``): "huber", "cauchy" or "none" on loop-closure factors; "gnc": graduated
        non-convexity (truncated least squares) decides which closures are inliers before the
        gate; "pcm": pairwise consistency maximization keeps the largest set of closures that
        agree pairwise with the odometry between them, before the gate, and those it left out
        come back when their innovation at the optimum is within ``outlier_chi2``.  "gnc" and
        "pcm" need the batch optimizer.  "auto": "pcm" with the batch optimizer, "huber" with
        iSAM2 (:func:`slam.backend.graph.run_kernel`), the choice ``slam optimize --robust auto``
        makes for a pose graph.
    robust_parameter : float
        Kernel width, in whitened units.
    loop_covariance_scale : float
        Inflation of the PnP fit covariance (model error beyond pixel noise).
    outlier_chi2 : float
        A closure whose Mahalanobis error after optimization exceeds this (chi-square, 6 dof,
        99.9 %) is rejected and the graph re-optimized without it.
    max_iterations : int
        Levenberg-Marquardt iterations.
    init : str
        Initial estimate of the batch optimizer: "chordal" (``gtsam.InitializePose3`` over the
        prior, odometry and loop closures: rotations first, so heading drift is spread over the
        loops before LM starts), "odometry", or "auto": chordal, unless it fails or starts worse
        (higher graph error) than odometry.  The summary says which was used.
    optimizer : str
        "batch" (Levenberg-Marquardt over the whole graph) or "isam2": keyframe by keyframe with
        ``gtsam.ISAM2``, each loop closure gated by the same chi-square bound when it arrives, for
        runs processed in order; it ends close to the batch solution, which stays the reference
        (figures: ``docs/benchmarks.md`` section 5).
    """

    odometry_sigma_forward: float = 0.02
    odometry_sigma_lateral: float = 0.01
    odometry_sigma_yaw: float = 0.01
    odometry_sigma_planar: float = 0.001
    odometry_sigma_floor: float = 0.002
    odometry_model: str = "auto"
    odometry_sigma_visual: float = 0.1
    odometry_visual_floor_m: float = 0.005
    prior_sigma: float = 1e-3
    robust_kernel: str = "huber"
    robust_parameter: float = 1.345
    loop_covariance_scale: float = 4.0
    outlier_chi2: float = 22.46
    max_iterations: int = 100
    init: str = "auto"
    optimizer: str = "batch"


@dataclass
class WallConfig:
    """Walls in the factor graph: lines of a given floorplan, or planes estimated from depth.

    Attributes
    ----------
    enabled : bool
        Use walls at all.
    source : str
        "floorplan": detect line segments (LSD) in every keyframe, track the pose against the
        sequence's wall model's lines and add one wall-line factor per association
        (``slam.walls.tracking``).  "depth" (RGB-D sequences): segment vertical planes in every
        keyframe's depth image (Open3D RANSAC, ``geometry.wall_planes``), associate them with
        walls that are variables of the graph (``gtsam.OrientedPlane3``) and add one
        ``gtsam.OrientedPlane3Factor`` per observation (``slam.walls.planes``).
    max_angle_deg, predict_distance_px, max_distance_px : float
        Association gates: from the predicted pose, then from the refined one.
    sigma_px, huber_px : float
        Noise of an end-point distance to the observed line, and its Huber threshold.
    min_matches : int
        A keyframe with fewer associations gets no wall-line factors.
    min_segment_px : float
        Shortest LSD segment used.
    plane_distance_m : float
        Source "depth": Open3D's RANSAC inlier distance.
    plane_min_inliers : int
        Fewest back-projected points (every 4th pixel in both directions) of a plane.
    plane_max_tilt_deg : float
        A wall's normal is within this angle of the horizontal (the camera is level: up is -y).
    plane_depth_sigma : float
        Depth noise assumed, as a fraction of the range (weights of the plane refit).
    plane_max_angle_deg, plane_max_offset_m : float
        A keyframe's plane is the observation of a wall when their normals (in the world frame,
        by the tracked pose) differ by at most this angle and their offsets by this much;
        otherwise it starts a new wall.
    plane_sigma_scale : float
        Inflation of the fit's standard deviations, which assume independent points: neighbouring
        depth errors are not independent, and the model errs near corners, so the fits err by
        several times their sigmas (figures: ``docs/results/wall_planes.md``).
    plane_min_sigma_deg, plane_min_sigma_m : float
        Floors of a plane observation's sigmas (normal, offset).
    """

    enabled: bool = False
    source: str = "floorplan"
    max_angle_deg: float = 3.0
    predict_distance_px: float = 10.0
    max_distance_px: float = 4.0
    sigma_px: float = 1.5
    huber_px: float = 3.0
    min_matches: int = 4
    min_segment_px: float = 15.0
    plane_distance_m: float = 0.05
    plane_min_inliers: int = 150
    plane_max_tilt_deg: float = 5.0
    plane_depth_sigma: float = 0.01
    plane_max_angle_deg: float = 10.0
    plane_max_offset_m: float = 0.3
    plane_sigma_scale: float = 3.0
    plane_min_sigma_deg: float = 0.2
    plane_min_sigma_m: float = 0.01


@dataclass
class RunConfig:
    """Everything that configures one run; stored in the map file."""

    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    loops: LoopConfig = field(default_factory=LoopConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    walls: WallConfig = field(default_factory=WallConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> RunConfig:
        """The defaults with ``data``'s values set, ``{section: {key: value}}``.

        Raises
        ------
        ValueError
            Naming ``source`` and the key: an unknown section or key, a section that is not a
            table, a value of another type than the default's (true/false, a whole number, a
            finite number, text).
        """
        cfg = cls()
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected tables of settings, got {type(data).__name__}")
        for section, values in data.items():
            if section not in {f.name for f in dataclasses.fields(cls)}:
                raise ValueError(f"{source}: unknown section [{section}]")
            if not isinstance(values, dict):
                raise ValueError(f"{source}: {section} must be a table ([{section}]), got {_shown(values)}")
            target = getattr(cfg, section)
            known = {f.name: f for f in dataclasses.fields(target)}
            for key, value in values.items():
                if key not in known:
                    raise ValueError(f"{source}: unknown key {key!r} in [{section}]")
                value = _checked(value, getattr(target, key), f"{source}: [{section}] {key}")
                least = MINIMUM.get((section, key))
                if least is not None and value < least:
                    raise ValueError(f"{source}: [{section}] {key} must be >= {least}, got {_shown(value)}")
                allowed = CHOICES.get((section, key))
                if allowed is not None and value not in allowed:
                    choices = ", ".join(allowed)
                    raise ValueError(
                        f"{source}: [{section}] {key} must be one of {choices}, got {_shown(value)}"
                    )
                setattr(target, key, value)
        return cfg

    @classmethod
    def load(cls, path: str | Path) -> RunConfig:
        """A TOML config file; :class:`ValueError` naming the file (and key) when it cannot be used."""
        path = Path(path)
        return cls.from_dict(read_toml(path, "config"), source=str(path))


#: The settings that name a method, and the methods: the stages take their tuples from here
#: (``slam.frontend.TRIFOCAL_MODES``, ...; ``slam.backend.robust.KERNELS`` keeps a copy, tested equal,
#: so that ``slam optimize`` stays light), so that a config file's typo is refused where the file is
#: read, naming it.
CHOICES: dict[tuple[str, str], tuple[str, ...]] = {
    ("frontend", "trifocal"): ("off", "poses", "tracks"),
    ("frontend", "landmark_depth"): ("auto", "depth", "triangulate"),
    ("graph", "odometry_model"): ("auto", "ground", "visual"),
    ("graph", "robust_kernel"): ("none", "huber", "cauchy", "gnc", "pcm", "auto"),
    ("graph", "init"): ("auto", "chordal", "odometry"),
    ("graph", "optimizer"): ("batch", "isam2"),
    ("walls", "source"): ("floorplan", "depth"),
}


#: Settings with a least value, checked where the file is read.
MINIMUM: dict[tuple[str, str], int | float] = {
    ("loops", "walk_sequence"): 1,
}


def read_toml(path: str | Path, what: str = "file") -> dict[str, Any]:
    """A TOML file's tables; :class:`ValueError` naming the file when it cannot be read or parsed
    (``what`` says what it was meant to be: "cannot read config")."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read {what}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not valid TOML: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path}: not valid TOML: nested too deeply") from None
    except ValueError as exc:  # an integer of more digits than int() converts
        raise ValueError(f"{path}: not valid TOML: {exc}") from None


def _shown(value: Any) -> str:
    """A value as an error message quotes it, cut short."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _checked(value: Any, default: Any, where: str) -> Any:
    """``value`` as the type of ``default``: bools stay bools, whole numbers whole and below 2^31
    (an integral float such as ``3.0`` is taken), numbers finite floats, text text."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {_shown(value)}")
        return value
    if isinstance(default, int | float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where} must be a number, got {_shown(value)}")
        try:
            number = float(value)
        except OverflowError:  # a TOML integer beyond the float range
            raise ValueError(f"{where} must be a finite number, got {_shown(value)}") from None
        if not math.isfinite(number):
            raise ValueError(f"{where} must be a finite number, got {_shown(value)}")
        if isinstance(default, int):
            if number != int(number) or abs(number) >= 2**31:  # counts, handed on to C++ as int
                raise ValueError(f"{where} must be a whole number below 2^31, got {_shown(value)}")
            return int(value)
        return number
    if isinstance(default, str) and not isinstance(value, str):
        raise ValueError(f"{where} must be text (a quoted string), got {_shown(value)}")
    return value
