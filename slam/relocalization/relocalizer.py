"""Global relocalization against a saved map: which place an image shows, and the camera pose there.

The kidnapped robot: no odometry, no prior pose, every landmark of the map is a candidate.  For
one image:

1. its regions are detected and described exactly as the map's front end did (the map's stored
   configuration, and for the "gabor" descriptor of seed 000 (Kadir–Brady salient regions with
   Gabor descriptors) the map's stored alphas);
2. the location database of the map's landmarks is queried; places (runs of anchor keyframes)
   are ranked by the summed similarity of their unambiguous tentative matches, as loop closing
   ranks them (:func:`slam.loops.ranked_places`);
3. the best ``max_places`` places are verified region by region with the patch matcher, their
   other landmarks looked for where a first pose puts them, and PnP (RANSAC, then
   Levenberg-Marquardt) solved on the verified points, all by loop closing's own code
   (:func:`slam.loops.verify_geometry`); the points are moved into the world frame by the
   map's *optimized* pose of the place's reference keyframe, so the answer is ``world_T_camera``;
4. the best verified place (most PnP inliers) is the answer when it passes the thresholds and
   no other place, with a pose more than ``same_place_m`` away, fits nearly as well.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.camera import PinholeCamera
from geometry.se3 import invert, pose_distance
from geometry.wall_lines import ModelLines, detect_segments
from geometry.walls import WallModel
from slam.config import RunConfig, WallConfig
from slam.frontend import Frontend
from slam.loops import LoopContext, pnp_covariance, ranked_places, verify_geometry
from slam.map.store import MapData, location_database
from slam.walls.tracking import observe_lines, refine_pose


@dataclass
class RelocalizeConfig:
    """Thresholds of the relocalization decision.

    Attributes
    ----------
    max_places : int
        Candidate places verified, best tentative evidence first.  More than loop closing's 3:
        without odometry the right place competes with the whole map.
    min_similarity : float or None
        T_A of the tentative matches; None takes the map's ``[loops] min_similarity``.
    min_landmarks : int
        Distinct verified landmarks a recognized place needs.
    min_inliers : int
        PnP inliers a recognized place needs.
    max_rmse_px : float
        Largest inlier reprojection RMSE of a recognized place.
    min_distinctive_points : int
        Interior points (as stored) of the verified landmarks not known to repeat that a
        recognized place needs.  Guided verification also finds repeated structure (door
        panels, handles) wherever the first pose puts it, so only landmarks not known to repeat
        single out a place; a false answer rests on a few such points, a right one on many.
        Set from the one false answer seen without it (docs/results/relocalization.md).
    max_sigma_m, max_sigma_deg : float
        A pose whose PnP covariance (at ``max(rmse, 0.3)`` px) is less certain than this in its
        worst direction is degenerate (nearly collinear or distant points): not recognized.
    canonical_m, canonical_deg : float
        Keyframes of different laps this close (optimized poses) are one place when tentative
        matches are grouped into places: a poster learned on both laps is then evidence for one
        place, not an ambiguity between two.
    same_place_m : float
        Two verified places whose poses are closer than this are the same answer (the map
        holds every place once per lap).
    ambiguity_ratio : float
        Not recognized when a different answer has at least this fraction of the best one's
        inliers: the image fits two places of the map.
    """

    max_places: int = 5
    min_similarity: float | None = None
    min_landmarks: int = 2
    min_inliers: int = 12
    max_rmse_px: float = 1.5
    min_distinctive_points: int = 12
    max_sigma_m: float = 0.2
    max_sigma_deg: float = 5.0
    canonical_m: float = 0.5
    canonical_deg: float = 30.0
    same_place_m: float = 1.0
    ambiguity_ratio: float = 0.8


@dataclass
class Candidate:
    """One verified candidate place and its evidence.

    ``keyframe`` is the place's reference keyframe (anchor of its best tentative match); ``pose``
    the solved ``world_T_camera`` when the place passed the inlier and RMSE thresholds.
    """

    keyframe: int
    num_tentative: int
    tentative_score: float
    num_landmarks: int
    num_inliers: int
    rmse_px: float
    reason: str
    num_matched: int = 0  # verified landmarks among the tentative matches (the rest found guided)
    pose: np.ndarray | None = None
    landmark_ids: list[int] = field(default_factory=list)
    covariance: np.ndarray | None = None  # of ``pose`` (local, gtsam Pose3 order), from the PnP fit

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["pose"] = None if self.pose is None else self.pose.tolist()
        d["covariance"] = None if self.covariance is None else self.covariance.tolist()
        d["rmse_px"] = None if not np.isfinite(self.rmse_px) else self.rmse_px
        return d


@dataclass
class Relocalization:
    """The answer for one image.

    Attributes
    ----------
    recognized : bool
    keyframe : int or None
        The map keyframe nearest to the solved pose (position, among those looking the same
        way within 45 deg when there are any).
    place : str or int or None
        The verified landmarks' place label when the map has labels, else the place's
        reference keyframe.
    pose : ndarray, shape (4, 4), or None
        ``world_T_camera`` in the map's (optimized) world frame.
    score : float
        PnP inliers of the answer (0 when not recognized).
    num_landmarks, num_inliers : int
    rmse_px : float
    reason : str
        "recognized", or why not.
    candidates : list of Candidate
        The verified places, best tentative evidence first.
    reference_keyframe : int or None
        The keyframe the pose was solved against (its landmarks' frame): a constraint between
        it and the camera is what the PnP measured.
    covariance : ndarray, shape (6, 6), or None
        Covariance of ``pose`` in its local frame (gtsam Pose3 order: rotation, translation).
    """

    recognized: bool
    keyframe: int | None = None
    place: str | int | None = None
    pose: np.ndarray | None = None
    score: float = 0.0
    num_landmarks: int = 0
    num_inliers: int = 0
    rmse_px: float = float("nan")
    reason: str = ""
    candidates: list[Candidate] = field(default_factory=list)
    reference_keyframe: int | None = None
    covariance: np.ndarray | None = None

    def to_dict(self) -> dict:
        """JSON-ready: pose as a 4x4 list plus position, yaw (deg) and quaternion (x, y, z, w);
        ``recognised`` repeats ``recognized`` under its name before the spellings were unified."""
        d = {
            "recognized": self.recognized,
            "recognised": self.recognized,
            "keyframe": self.keyframe,
            "place": self.place,
            "score": self.score,
            "num_landmarks": self.num_landmarks,
            "num_inliers": self.num_inliers,
            "rmse_px": None if not np.isfinite(self.rmse_px) else self.rmse_px,
            "reason": self.reason,
            "reference_keyframe": self.reference_keyframe,
            "pose": None,
            "position": None,
            "yaw_deg": None,
            "quaternion_xyzw": None,
            "candidates": [c.to_dict() for c in self.candidates],
        }
        if self.pose is not None:
            d["pose"] = self.pose.tolist()
            d["position"] = [float(v) for v in self.pose[:3, 3]]
            d["yaw_deg"] = camera_yaw_deg(self.pose)
            d["quaternion_xyzw"] = [float(v) for v in Rotation.from_matrix(self.pose[:3, :3]).as_quat()]
        return d


def camera_yaw_deg(world_T_camera: np.ndarray) -> float:
    """Heading of the camera's optical axis (its z) in the world's floor plane, degrees from +x."""
    z = world_T_camera[:3, 2]
    return float(np.degrees(np.arctan2(z[1], z[0])))


class Relocalizer:
    """A map's location database and describer, ready to relocalize many images.

    Parameters
    ----------
    data : MapData
        A loaded map (:func:`slam.map.store.load_map`); needs landmarks.
    config : RelocalizeConfig, optional
    """

    def __init__(self, data: MapData, config: RelocalizeConfig | None = None) -> None:
        self.config = config or RelocalizeConfig()
        if not data.landmarks:
            raise ValueError(f"{data.source or 'map'}: the map has no landmarks to relocalize against")
        run = RunConfig.from_dict(data.config, source="the map's config") if data.config else RunConfig()
        descriptor = run.frontend.descriptor
        if descriptor == "gabor" and data.descriptor_alphas is None:
            raise ValueError("the map's descriptor is 'gabor' but it stores no descriptor alphas")
        self.camera: PinholeCamera = data.camera
        self.data = data
        # The map's own front end describes the query, so regions, twins and descriptors are
        # computed exactly as they were for the landmarks.
        self.frontend = Frontend(data.camera, run)
        self.frontend.database.alphas = data.descriptor_alphas
        # the database the run searched: its descriptor, alphas and index parameters
        self.database = location_database(data, data.source or "map")
        # Optimized poses give the landmarks' world positions; a map whose run stopped before
        # optimization has only odometry.
        self.poses = list(data.optimized_poses if data.optimized_poses is not None else
                          [k.odometry_pose for k in data.keyframes])  # fmt: skip
        cfg = self.config
        self.canonical = _canonical_keyframes(self.poses, cfg.canonical_m, cfg.canonical_deg)
        self.loop_config = dataclasses.replace(
            run.loops,
            max_places=cfg.max_places,
            min_landmarks=cfg.min_landmarks,
            min_inliers=cfg.min_inliers,
            max_rmse_px=cfg.max_rmse_px,
            min_similarity=run.loops.min_similarity if cfg.min_similarity is None else cfg.min_similarity,
        )

    def relocalize(self, image: np.ndarray) -> Relocalization:
        """Relocalize one grey image (the map camera's size)."""
        cam = self.camera
        if image.ndim != 2 or image.shape != (cam.height, cam.width):
            raise ValueError(
                f"image is {image.shape[1] if image.ndim > 1 else '?'}x{image.shape[0]}"
                f"{'' if image.ndim == 2 else ' (not grey)'}, the map's camera is {cam.width}x{cam.height}"
            )
        _, patches, descriptors = self.frontend.describe(image)
        if not len(descriptors):
            return Relocalization(False, reason="no salient regions in the image")
        # A query "keyframe" after the whole map and infinitely far along the path: every
        # landmark is old enough to be a candidate, and no odometry constrains the answer.
        query = len(self.poses)
        ctx = LoopContext(
            query, image, self.database, [*self.poses, np.eye(4)],
            [*(k.path_length for k in self.data.keyframes), float("inf")], cam, self.loop_config,
        )  # fmt: skip
        ranked = ranked_places(self.database, descriptors, self.loop_config, None, self.canonical.__getitem__)
        if not ranked:
            return Relocalization(False, reason="no tentative match with a distinctive landmark")
        candidates = [self._verify(ctx, patches, score, matches) for score, matches in ranked]
        return self._decide(candidates)

    def _verify(self, ctx: LoopContext, patches, score: float, matches) -> Candidate:
        hyp, solved = verify_geometry(ctx, patches, matches, score)
        cand = Candidate(
            keyframe=hyp.match,
            num_tentative=hyp.num_tentative,
            tentative_score=float(score),
            num_landmarks=hyp.num_verified_landmarks,
            num_inliers=hyp.num_inliers,
            rmse_px=hyp.rmse_px,
            reason=hyp.reason,
            landmark_ids=hyp.landmark_ids,
            num_matched=len(set(hyp.landmark_ids) & {m.landmark_index for m in matches}),
        )
        if solved is None:
            return cand
        cfg = self.config
        # Guided verification also finds repeated structure (door panels and handles) wherever
        # the first pose puts it; what singles out the place is the distinctive landmarks alone.
        verified = [self.database.landmarks[i] for i in hyp.landmark_ids]
        points = sum(len(lm.points_3d) for lm in verified if lm.distinctive)
        if points < cfg.min_distinctive_points:
            cand.reason = (
                f"{points} points on distinctive landmarks, need {cfg.min_distinctive_points} "
                "(the rest may repeat)"
            )
            return cand
        cov = pnp_covariance(
            solved.points[solved.inliers], solved.query_T_ref, self.camera, max(solved.rmse_px, 0.3)
        )
        sigma_t = float(np.sqrt(np.linalg.eigvalsh(cov[3:, 3:])[-1]))
        sigma_r = float(np.degrees(np.sqrt(np.linalg.eigvalsh(cov[:3, :3])[-1])))
        if sigma_t > cfg.max_sigma_m or sigma_r > cfg.max_sigma_deg:
            cand.reason = f"degenerate geometry: pose sigma {sigma_t:.2f} m / {sigma_r:.1f} deg"
            return cand
        cand.pose = self.poses[hyp.match] @ invert(solved.query_T_ref)
        cand.covariance = cov
        cand.reason = "verified"
        return cand

    def _decide(self, candidates: list[Candidate]) -> Relocalization:
        cfg = self.config
        solved = sorted((c for c in candidates if c.pose is not None), key=lambda c: -c.num_inliers)
        if not solved:
            best = max(candidates, key=lambda c: (c.num_landmarks, c.num_inliers))
            return Relocalization(False, reason=f"not recognized: {best.reason}", candidates=candidates)
        best = solved[0]
        for other in solved[1:]:
            apart = float(np.linalg.norm(other.pose[:3, 3] - best.pose[:3, 3]))
            if apart > cfg.same_place_m and other.num_inliers >= cfg.ambiguity_ratio * best.num_inliers:
                return Relocalization(
                    False,
                    reason=(
                        f"not recognized: ambiguous, places at keyframes {best.keyframe} and "
                        f"{other.keyframe} ({apart:.1f} m apart) fit with {best.num_inliers} and "
                        f"{other.num_inliers} inliers"
                    ),
                    candidates=candidates,
                )
        labels = sorted({self.database.landmarks[i].place for i in best.landmark_ids} - {""})
        return Relocalization(
            True,
            keyframe=self.nearest_keyframe(best.pose),
            place=labels[0] if len(labels) == 1 else (", ".join(labels) if labels else best.keyframe),
            pose=best.pose,
            score=float(best.num_inliers),
            num_landmarks=best.num_landmarks,
            num_inliers=best.num_inliers,
            rmse_px=best.rmse_px,
            reason="recognized",
            candidates=candidates,
            reference_keyframe=best.keyframe,
            covariance=best.covariance,
        )

    def nearest_keyframe(self, world_T_camera: np.ndarray) -> int:
        """The keyframe nearest in position, among those looking the same way within 45 deg if any."""
        dist = np.array([pose_distance(T, world_T_camera) for T in self.poses])
        facing = dist[:, 1] <= 45.0
        d = np.where(facing, dist[:, 0], np.inf) if facing.any() else dist[:, 0]
        return int(np.argmin(d))


def _canonical_keyframes(poses: list[np.ndarray], radius_m: float, max_deg: float) -> list[int]:
    """Per keyframe, the first keyframe within ``radius_m`` and ``max_deg`` of it (itself if none)."""
    P = np.array([T[:3, 3] for T in poses])
    Z = np.array([T[:3, 2] for T in poses])  # optical axes
    near = np.linalg.norm(P[:, None] - P[None], axis=2) <= radius_m
    near &= Z @ Z.T >= np.cos(np.radians(max_deg))
    return [int(np.argmax(row)) for row in near]  # the diagonal is always true


def relocalize(
    data: MapData | Relocalizer, image: np.ndarray, config: RelocalizeConfig | None = None
) -> Relocalization:
    """Relocalize ``image`` against a map (a :class:`MapData`, or a :class:`Relocalizer` to reuse).

    The camera is the map's (the image must have its size); see the module docstring for the
    steps and :class:`RelocalizeConfig` for the thresholds.
    """
    relocalizer = data if isinstance(data, Relocalizer) else Relocalizer(data, config)
    return relocalizer.relocalize(image)


# ------------------------------------------------------------------------- by wall lines alone


@dataclass
class LinePose:
    """A pose fitted to the wall model's lines: associations at the tight gate and their RMS."""

    pose: np.ndarray
    num_matches: int
    rms_px: float


# Loose prior of a line fit around its starting pose (gtsam order: rotation rad, translation m):
# the lines, not the guess, decide the pose.
LINE_PRIOR_COV = np.diag([0.1**2] * 3 + [1.0**2] * 3)


def fit_lines(
    segments: np.ndarray,
    guess: np.ndarray,
    camera: PinholeCamera,
    walls: WallModel,
    lines: ModelLines,
    cfg: WallConfig | None = None,
    gates_px: tuple[float, ...] = (20.0, 10.0, 4.0, 4.0),
) -> LinePose | None:
    """Refine ``guess`` (``world_T_camera``) against the model lines seen as ``segments``.

    Associate at the first gate, refine (pose-only LM, :func:`slam.walls.tracking.refine_pose`),
    re-associate at the next, and so on; None when fewer than ``cfg.min_matches`` associations
    remain at some gate.
    """
    cfg = cfg or WallConfig()
    matches = observe_lines(0, guess, segments, camera, walls, lines, cfg, gates_px[0])
    pose = guess
    for gate in gates_px[1:]:
        if len(matches) < cfg.min_matches:
            return None
        pose = refine_pose(pose, LINE_PRIOR_COV, matches, camera, cfg)
        matches = observe_lines(0, pose, segments, camera, walls, lines, cfg, gate)
    if len(matches) < cfg.min_matches:
        return None
    return LinePose(pose, len(matches), float(np.sqrt(np.mean([m.residual_px**2 for m in matches]))))


def relocalize_lines(
    image: np.ndarray,
    guesses: list[np.ndarray],
    camera: PinholeCamera,
    walls: WallModel,
    lines: ModelLines,
    cfg: WallConfig | None = None,
    distinct_m: float = 0.25,
) -> list[LinePose]:
    """Global relocalization by wall lines alone: every guess refined, distinct answers best first.

    Answers closer than ``distinct_m`` are one (the better is kept); best = most associations,
    then lowest RMS.  Use :func:`equally_good` for the answers the lines cannot tell apart.
    """
    cfg = cfg or WallConfig()
    segments = detect_segments(image, cfg.min_segment_px)
    fits = [f for g in guesses if (f := fit_lines(segments, g, camera, walls, lines, cfg)) is not None]
    distinct: list[LinePose] = []
    for f in sorted(fits, key=lambda f: (-f.num_matches, f.rms_px)):
        if all(np.linalg.norm(f.pose[:3, 3] - d.pose[:3, 3]) > distinct_m for d in distinct):
            distinct.append(f)
    return distinct


def equally_good(
    answers: list[LinePose], match_ratio: float = 0.8, rms_ratio: float = 1.5, rms_floor_px: float = 0.3
) -> list[LinePose]:
    """The answers as good as the best: >= ``match_ratio`` of its associations, RMS within ``rms_ratio``."""
    if not answers:
        return []
    n = max(a.num_matches for a in answers)
    rms = max(min(a.rms_px for a in answers if a.num_matches >= match_ratio * n), rms_floor_px)
    return [a for a in answers if a.num_matches >= match_ratio * n and a.rms_px <= rms_ratio * rms]
