"""The front end: keyframes and salient-patch landmarks, one keyframe at a time.

For each keyframe (:meth:`Frontend.observe`): detect and normalize regions, drop flat and twin
(ambiguous) ones.  Then, after loop closing has queried the database (:mod:`slam.loops`),
:meth:`Frontend.learn` extends the tracks of landmark candidates from the previous keyframe and
learns the candidates seen in ``min_views`` consecutive keyframes: their verified interior points
are triangulated with the local odometry and the landmark enters the database unless a look-alike
of it was learned elsewhere (both are then marked non-distinctive).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geometry.camera import PinholeCamera
from geometry.se3 import invert, pose_distance
from geometry.wall_lines import detect_segments
from geometry.wall_planes import PlaneParams, segment_planes
from landmarks import (
    DESCRIPTORS,
    DETECTORS,
    Landmark,
    LocationDatabase,
    MatchResult,
    Patch,
    Region,
    describe_regions,
    detect_regions,
    extract_patches,
    verify_match,
)
from landmarks.classify import descriptor_similarities
from landmarks.gabor import fit_alphas
from landmarks.patch_descriptor import describe_patches, patch_contrast
from landmarks.trifocal_check import TrifocalCheckParams, check_views
from landmarks.verify import corner_strength, patch_corners
from slam.config import CHOICES, RunConfig
from slam.frontend.following import Candidate, match_among_regions, match_by_flow, predicted_corners
from slam.frontend.placement import PointSource, depth_placed, triangulated
from slam.frontend.point_tracks import FrameTracks
from slam.io.sequence import Frame
from slam.types import Keyframe, KeyframeObservation, LoopHypothesis


@dataclass
class _Track:
    """A landmark candidate followed through consecutive keyframes."""

    anchor: int
    region: Region
    patch: Patch
    corners: np.ndarray  # (m, 2) in anchor-patch coordinates
    descriptor: np.ndarray  # of the latest view, to find the next one
    views: dict[int, np.ndarray] = field(default_factory=dict)  # keyframe -> (m, 2) pixels, NaN if lost
    descriptors: list[np.ndarray] = field(default_factory=list)  # of views matched through a region
    view_transforms: list[np.ndarray] = field(default_factory=list)  # anchor patch -> that region's patch
    anchor_points: np.ndarray | None = None  # (m, 3) anchor-camera points from depth, NaN without


@dataclass
class FrontendResult:
    keyframes: list[Keyframe]
    landmarks: list[Landmark]
    hypotheses: list[LoopHypothesis]
    num_frames: int
    seconds: float
    stats: dict = field(default_factory=dict)
    descriptor_alphas: np.ndarray | None = None
    trifocal_rejections: list[dict] = field(default_factory=list)


def select_keyframe(last: np.ndarray | None, pose: np.ndarray, cfg, visual: bool = False) -> bool:
    """A keyframe when the odometry moved ``min_distance_m`` or turned ``min_rotation_deg``
    (``min_rotation_deg_visual`` for odometry from the cameras, ``visual``)."""
    if last is None:
        return True
    dist, angle = pose_distance(last, pose)
    turn = cfg.min_rotation_deg_visual if visual else cfg.min_rotation_deg
    return dist >= cfg.min_distance_m or angle >= turn


def _twins(
    descriptors: np.ndarray, threshold: float, method: str = "patch", alphas: np.ndarray | None = None
) -> np.ndarray:
    """Rows that have a look-alike among the other rows (seed 000's distinctiveness test)."""
    if len(descriptors) < 2:
        return np.zeros(len(descriptors), bool)
    sim = descriptor_similarities(descriptors, descriptors, method, alphas)
    np.fill_diagonal(sim, -np.inf)
    return sim.max(axis=1) >= threshold


TRIFOCAL_MODES = CHOICES[("frontend", "trifocal")]  # "off", "poses", "tracks"
WALL_SOURCES = CHOICES[("walls", "source")]  # "floorplan", "depth"


class Frontend:
    """Stateful front end; feed it frames in order: :meth:`observe` each, and :meth:`learn` each
    keyframe observation after loop closing has queried :attr:`database`
    (:func:`slam.pipeline.map_keyframes`), or :meth:`process` for the front end alone."""

    def __init__(
        self, camera: PinholeCamera, config: RunConfig, points_3d: PointSource | None = None
    ) -> None:
        if config.frontend.detector not in DETECTORS:
            raise ValueError(
                f"unknown detector {config.frontend.detector!r}; choose one of {sorted(DETECTORS)}"
            )
        if config.frontend.descriptor not in DESCRIPTORS:
            raise ValueError(
                f"unknown descriptor {config.frontend.descriptor!r}; choose one of {list(DESCRIPTORS)}"
            )
        if config.frontend.trifocal not in TRIFOCAL_MODES:
            raise ValueError(
                f"unknown trifocal check {config.frontend.trifocal!r}; choose one of {TRIFOCAL_MODES}"
            )
        if config.walls.source not in WALL_SOURCES:
            raise ValueError(f"unknown [walls] source {config.walls.source!r}; choose one of {WALL_SOURCES}")
        self.camera = camera
        self.cfg = config
        # Depth or stereo of the keyframes, to place landmark points without a baseline
        # (slam.frontend.placement); None: triangulate.
        self.points_3d = points_3d
        self._keyframe_frame: Frame | None = None
        w = config.walls
        self._plane_params = PlaneParams(
            distance_threshold_m=w.plane_distance_m, min_inliers=w.plane_min_inliers,
            max_tilt_deg=w.plane_max_tilt_deg, depth_sigma_fraction=w.plane_depth_sigma,
        )  # fmt: skip
        self.database = LocationDatabase(config.frontend.descriptor)
        self.trifocal_rejections: list[dict] = []
        self.keyframes: list[Keyframe] = []
        self._tracks: list[_Track] = []
        self._last_pose: np.ndarray | None = None
        self._path = 0.0
        self._prev_odometry: np.ndarray | None = None
        self._prev_image: np.ndarray | None = None
        # Mode "tracks": point tracks through the frames, every candidate track that had a view in
        # the last keyframes (also those already learned or lost), and the tensor of each
        # keyframe triple, computed once.
        self._flow = FrameTracks() if config.frontend.trifocal == "tracks" else None
        self._recent: list[_Track] = []
        self._tensors: dict[tuple[int, ...], np.ndarray] = {}
        self.stats = {
            "regions": 0,
            "twins_dropped": 0,
            "flat_dropped": 0,
            "candidates": 0,
            "weak_corners_dropped": 0,
            "track_extensions": 0,
            "triangulation_failed": 0,
            "look_alikes": 0,
            "look_alike_places": 0,
            "trifocal_rejected": 0,
            "placed_from_depth": 0,
            "depth_misfit_rejected": 0,
        }

    def observe(self, frame: Frame) -> KeyframeObservation | None:
        """Take the next frame; when it is a keyframe, describe it and return what it shows.

        The keyframe's landmark candidates are followed and learned by :meth:`learn`, after loop
        closing has queried the database as it stood before this keyframe.
        """
        if frame.odometry_pose is None:
            raise ValueError(f"frame {frame.index} has no odometry pose; this pipeline needs odometry")
        if self._prev_odometry is not None:
            self._path += float(np.linalg.norm(frame.odometry_pose[:3, 3] - self._prev_odometry[:3, 3]))
        self._prev_odometry = frame.odometry_pose
        if self._flow is not None:
            self._flow.frame(frame.image)
        visual = self.cfg.graph.odometry_model == "visual"
        if not select_keyframe(self._last_pose, frame.odometry_pose, self.cfg.keyframes, visual):
            return None
        self._last_pose = frame.odometry_pose
        kf = Keyframe(
            id=len(self.keyframes),
            frame_index=frame.index,
            timestamp=frame.timestamp,
            odometry_pose=frame.odometry_pose,
            gt_pose=frame.gt_pose,
            path_length=self._path,
        )
        self.keyframes.append(kf)
        self._keyframe_frame = frame
        if self._flow is not None:
            self._flow.keyframe(kf.id, frame.image)
        walls = self.cfg.walls
        if walls.enabled and walls.source == "floorplan":
            kf.segments = detect_segments(frame.image, walls.min_segment_px)
        elif walls.enabled:
            if frame.depth is None:
                raise ValueError(
                    f"frame {frame.index} has no depth image: [walls] source = 'depth' needs an RGB-D "
                    "sequence (use source = 'floorplan' with a wall model otherwise)"
                )
            kf.planes = segment_planes(frame.depth, self.camera, self._plane_params)
        regions, patches, descriptors = self.describe(frame.image)
        kf.num_regions = len(regions)
        return KeyframeObservation(kf, frame.image, regions, patches, descriptors)

    def process(self, frame: Frame) -> Keyframe | None:
        """:meth:`observe` then :meth:`learn`: the front end alone, without loop closing."""
        obs = self.observe(frame)
        if obs is None:
            return None
        self.learn(obs)
        return obs.keyframe

    def learn(self, obs: KeyframeObservation) -> None:
        """Follow the landmark candidates into this keyframe; learn those seen often enough."""
        self._track(obs.keyframe, obs.image, obs.regions, obs.patches, obs.descriptors)

    def mark_look_alike_place(self, landmark_ids: list[int]) -> None:
        """Loop closing verified these landmarks at a place odometry rules out: they repeat
        (a door), so they are not distinctive from now on."""
        for lm_id in landmark_ids:
            self.database.landmarks[lm_id].distinctive = False
        self.stats["look_alike_places"] += 1

    def result(self, num_frames: int, seconds: float, hypotheses: list[LoopHypothesis]) -> FrontendResult:
        """What the run learned: keyframes, landmarks, and loop closing's hypotheses beside them."""
        db = self.database
        return FrontendResult(
            self.keyframes, db.landmarks, hypotheses, num_frames, seconds, self.stats, db.alphas,
            self.trifocal_rejections,
        )  # fmt: skip

    def describe(self, image: np.ndarray) -> tuple[list[Region], list[Patch], np.ndarray]:
        """Regions, normalized patches and descriptors of an image as this front end learns them:
        flat patches and in-image twins dropped (relocalization describes its queries with it)."""
        cfg = self.cfg.frontend
        regions = detect_regions(image, cfg.detector)
        patches = extract_patches(image, regions)
        keep = [i for i, p in enumerate(patches) if patch_contrast(p.pixels) >= cfg.min_patch_contrast]
        self.stats["flat_dropped"] += len(regions) - len(keep)
        regions = [regions[i] for i in keep]
        patches = [patches[i] for i in keep]
        if cfg.descriptor == "gabor":
            descriptors = describe_regions(image, regions, "gabor")
            if self.database.alphas is None:
                # Seed 000's distance needs per-component scales from a reference set: the first
                # keyframe with enough regions; fixed from then on and stored with the map.
                if len(descriptors) < 10:
                    return [], [], np.zeros((0, descriptors.shape[1]))
                self.database.alphas = fit_alphas(descriptors)
        else:
            descriptors = describe_patches([p.pixels for p in patches], cfg.descriptor)
        twins = _twins(descriptors, cfg.twin_similarity, cfg.descriptor, self.database.alphas)
        self.stats["twins_dropped"] += int(twins.sum())
        self.stats["regions"] += int((~twins).sum())
        regions = [r for r, t in zip(regions, twins, strict=True) if not t]
        patches = [p for p, t in zip(patches, twins, strict=True) if not t]
        return regions, patches, descriptors[~twins]

    def _track(
        self,
        kf: Keyframe,
        image: np.ndarray,
        regions: list[Region],
        patches: list[Patch],
        descriptors: np.ndarray,
    ) -> None:
        cfg = self.cfg.frontend
        taken: set[int] = set()
        survivors: list[_Track] = []
        # Learned after every track has its view in this keyframe, in the same order: mode
        # "tracks" estimates the tensor of a keyframe triple from all candidates through it.
        to_learn: list[_Track] = []
        followed = self._follow(kf, image, patches, descriptors, taken)
        for track, (res, j) in zip(self._tracks, followed, strict=True):
            if res is None:
                if len(track.views) >= cfg.min_views:
                    to_learn.append(track)
                continue
            if j is not None:  # already in ``taken``
                track.descriptor = descriptors[j]
                track.descriptors.append(descriptors[j])
                track.view_transforms.append(np.linalg.inv(patches[j].image_T_patch) @ res.homography)
            self.stats["track_extensions"] += 1
            pts = np.full_like(track.corners, np.nan)
            pts[res.point_indices] = res.points_image
            track.views[kf.id] = pts
            if len(track.views) >= cfg.max_views:
                to_learn.append(track)
            else:
                survivors.append(track)
        for j, (region, patch) in enumerate(zip(regions, patches, strict=True)):
            if j in taken:
                continue
            corners = patch_corners(patch.pixels)
            if len(corners) < cfg.min_landmark_points:
                continue
            strong = int((corner_strength(patch.pixels, corners) >= cfg.min_corner_strength).sum())
            if strong < cfg.min_landmark_points:
                self.stats["weak_corners_dropped"] += 1
                continue
            survivors.append(
                _Track(
                    kf.id,
                    region,
                    patch,
                    corners,
                    descriptors[j],
                    {kf.id: patch.to_image(corners)},
                    [descriptors[j]],
                    [np.eye(3)],
                )
            )
            self.stats["candidates"] += 1
        frame = self._keyframe_frame
        if self.points_3d is not None and frame is not None and frame.index == kf.frame_index:
            new = [t for t in survivors if t.anchor == kf.id]
            if new:
                pixels = np.concatenate([t.views[kf.id] for t in new])
                points = self.points_3d(frame, pixels)
                ends = np.cumsum([len(t.corners) for t in new])[:-1]
                for t, part in zip(new, np.split(points, ends), strict=True):
                    t.anchor_points = part
        if cfg.trifocal == "tracks":
            self._remember(kf.id, survivors)
        for track in to_learn:
            self._learn(track)
        self._tracks = survivors
        self._prev_image = image

    def _remember(self, kf_id: int, tracks: list[_Track]) -> None:
        """Keep what mode "tracks" needs of the last ``max_views`` keyframes."""
        oldest = kf_id - self.cfg.frontend.max_views
        known = {id(t) for t in self._recent}
        self._recent = [t for t in self._recent if max(t.views) >= oldest]
        self._recent += [t for t in tracks if id(t) not in known]
        assert self._flow is not None
        self._flow.forget(oldest)
        for key in [key for key in self._tensors if key[0] < oldest]:
            del self._tensors[key]

    def _track_triplets(self, views: list[int]) -> list[np.ndarray]:
        """Mode "tracks": point tracks of the candidate's keyframes, the same rows in each.

        For every consecutive triple, the frame-by-frame Lucas-Kanade tracks of Shi-Tomasi corners
        of its first keyframe (:class:`FrameTracks`; rows NaN outside the triple), and the
        verified corners of every candidate with views in them (rows NaN where the candidate was
        not seen): the tensor of a triple comes from the rows seen in all three of its views.
        """
        assert self._flow is not None
        n = len(views)
        rows: list[np.ndarray] = []  # each (n, r, 2)
        for s in range(n - 2):
            flow = self._flow.triplets.get(tuple(views[s : s + 3]))
            if flow is not None:
                klt = np.full((n, len(flow[0]), 2), np.nan)
                klt[s : s + 3] = np.stack(flow)
                rows.append(klt)
        for t in self._recent:
            if any(k in t.views for k in views):
                nan = np.full_like(t.corners, np.nan)
                rows.append(np.stack([t.views.get(k, nan) for k in views]))
        x = np.concatenate(rows, axis=1)
        return list(x)

    def _follow(
        self,
        kf: Keyframe,
        image: np.ndarray,
        patches: list[Patch],
        descriptors: np.ndarray,
        taken: set[int],
    ) -> list[tuple[MatchResult | None, int | None]]:
        """Re-find every candidate in the new keyframe (:mod:`slam.frontend.following`): among
        its regions, else by optical flow; ``taken`` receives the regions that matched."""
        cfg = self.cfg.frontend
        grey = np.asarray(image, dtype=np.float32)  # once per keyframe, not per verification
        found: list[tuple[MatchResult | None, int | None]] = [(None, None)] * len(self._tracks)
        in_view: list[int] = []
        guesses: list[np.ndarray | None] = []
        cands = []
        for i, track in enumerate(self._tracks):
            cand = Candidate(
                track.patch.pixels, track.corners, track.descriptor, track.views[max(track.views)]
            )
            kf_T_anchor = invert(kf.odometry_pose) @ self.keyframes[track.anchor].odometry_pose
            guess = predicted_corners(track.anchor_points, kf_T_anchor, self.camera, cand.last)
            if guess is not None and not self.camera.contains(guess).any():
                continue  # predicted out of view: not followed
            in_view.append(i)
            cands.append(cand)
            guesses.append(guess)
        among = match_among_regions(
            cands, guesses, grey, patches, descriptors, taken, cfg, self.camera.K[0, 0], self.database.alphas
        )
        lost = [k for k, (res, _) in enumerate(among) if res is None]
        for i, match in zip(in_view, among, strict=True):
            found[i] = match
        if lost and self._prev_image is not None:
            flowed = match_by_flow(
                [cands[k] for k in lost], [guesses[k] for k in lost], self._prev_image, image, grey,
                cfg.min_landmark_points,
            )  # fmt: skip
            for k, res in zip(lost, flowed, strict=True):
                if res is not None:
                    found[in_view[k]] = (res, None)
        return found

    def finish(self) -> None:
        """Learn the candidates still being tracked when the sequence ends."""
        for track in self._tracks:
            if len(track.views) >= self.cfg.frontend.min_views:
                self._learn(track)
        self._tracks = []

    def _learn(self, track: _Track) -> None:
        """Place a candidate's points (depth, else triangulation); add it to the database if enough hold."""
        cfg = self.cfg.frontend
        views = sorted(track.views)
        from_depth = track.anchor_points is not None and bool(np.isfinite(track.anchor_points[:, 2]).any())
        if cfg.trifocal != "off" and not from_depth:
            # Every three consecutive views must agree with the trifocal tensor of those views
            # (seed 000's future work): a track that slid along an edge or jumped to a look-alike
            # fails by tens to hundreds of pixels.  Mode "poses": the tensor of the odometry poses;
            # mode "tracks": estimated (RANSAC) from the keyframes' point tracks, for when the
            # poses are not to be trusted.
            # Too few points in some triple to judge (or, in mode "tracks", too few triplets for a
            # tensor): triangulation decides alone.
            params = TrifocalCheckParams(
                mode=cfg.trifocal, threshold_px=cfg.trifocal_threshold_px, accept_unverifiable=True
            )
            if cfg.trifocal == "poses":
                kw = {"K": self.camera.K, "poses": [self.keyframes[k].odometry_pose for k in views]}
            else:
                kw = {"tracks": self._track_triplets(views), "keyframes": views, "cache": self._tensors}
            check = check_views([track.views[k] for k in views], params, **kw)
            if not check.accepted:
                self.stats["trifocal_rejected"] += 1
                self.trifocal_rejections.append(
                    {"keyframe": track.anchor, "views": views, "median_px": check.median_error,
                     "reason": check.reason, "mode": cfg.trifocal}
                )  # fmt: skip
                return
        obs = np.stack([track.views[k] for k in views])  # (n_views, m, 2)
        anchor_T_world = invert(self.keyframes[track.anchor].odometry_pose)
        anchor_T_view = [anchor_T_world @ self.keyframes[k].odometry_pose for k in views]
        if from_depth:
            assert track.anchor_points is not None
            X, good, misfit = depth_placed(
                track.anchor_points, anchor_T_view, obs, self.camera, cfg.max_reprojection_px,
                cfg.max_depth_misfit_deg, cfg.min_views,
            )  # fmt: skip
            self.stats["placed_from_depth"] += 1
            if misfit > cfg.max_depth_misfit_deg:
                self.stats["depth_misfit_rejected"] += 1
                self.trifocal_rejections.append(
                    {"keyframe": track.anchor, "views": views, "misfit_deg": misfit,
                     "reason": f"depth: the odometry misplaces it by {misfit:.1f} deg", "mode": "depth"}
                )  # fmt: skip
                return
        else:
            X, good = triangulated(
                anchor_T_view, obs, self.camera, cfg.max_reprojection_px, cfg.min_parallax_deg, cfg.min_views
            )
        if good.sum() < cfg.min_landmark_points:
            self.stats["triangulation_failed"] += 1
            return
        lm = Landmark(
            id=len(self.database),
            keyframe=track.anchor,
            region=track.region,
            patch=track.patch,
            descriptors=np.stack(track.descriptors),
            view_transforms=np.stack(track.view_transforms),
            observations={k: np.nanmean(track.views[k], axis=0) for k in views},
            points_patch=track.corners[good],
            points_3d=X[good],
        )
        self._mark_look_alikes(lm)
        self.database.add(lm)

    def _world_centre(self, lm: Landmark) -> np.ndarray:
        T = self.keyframes[lm.keyframe].odometry_pose
        return T[:3, :3] @ lm.points_3d.mean(axis=0) + T[:3, 3]

    def _mark_look_alikes(self, lm: Landmark) -> None:
        """Seed 000's distinctiveness, across the database: look-alikes elsewhere are ambiguous.

        Two verified look-alikes are at different places when their odometry positions differ by
        more than odometry could have drifted between them; otherwise (the same poster seen again
        after a loop, or a door across the building) nothing is concluded here, and the query-time
        test of :func:`slam.loops.detect_loop` (a region resembling two places) takes over.
        """
        if not len(self.database):
            return
        cfg = self.cfg.loops
        here = self.keyframes[lm.keyframe].path_length
        centre = self._world_centre(lm)
        sim = self.database.similarities(lm.descriptors).max(axis=0)
        for j in np.flatnonzero(sim >= cfg.look_alike_similarity):
            other = self.database.landmarks[j]
            separation = here - self.keyframes[other.keyframe].path_length
            apart = float(np.linalg.norm(self._world_centre(other) - centre))
            if apart <= max(cfg.look_alike_min_distance_m, cfg.odometry_drift_fraction * separation):
                continue
            if not verify_match(lm.patch.pixels, other.patch.pixels, np.eye(3)).verified:
                continue
            lm.distinctive = False
            other.distinctive = False
            self.stats["look_alikes"] += 1
