"""Loop hypotheses from the location database, their verification and relative pose.

For a query keyframe:

1. tentative matches of its regions against landmarks learned far enough back along the path
   (seed 001's T_A on the NCC of low-resolution patches); regions that resemble two places or a
   landmark known to repeat (a door) are dropped as ambiguous;
2. places (runs of anchor keyframes) ranked by the similarity of their tentative matches; the
   best few are verified region by region with iterative homography refinement, then, guided by
   a first pose, the place's other landmarks are looked for where that pose puts them;
3. the verified interior points, triangulated when their landmarks were learned, give 2D-3D
   correspondences, and PnP (RANSAC, then Levenberg-Marquardt) the query camera in the old
   keyframe's frame, with a covariance from the fit;
4. the closure links the query to the nearest old keyframe, and is rejected when it would move
   the query further than odometry can have drifted (a look-alike place).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import gtsam
import numpy as np

from geometry.camera import PinholeCamera
from geometry.se3 import invert, make_pose, pose_distance
from landmarks import Landmark, LocationDatabase, Patch, TentativeMatch, verify_match
from landmarks.threads import map_in_threads
from slam.config import LoopConfig
from slam.types import LoopHypothesis


def pnp_covariance(
    points: np.ndarray, camera_T_ref: np.ndarray, camera: PinholeCamera, sigma_px: float
) -> np.ndarray:
    """Covariance of ``ref_T_camera`` from the reprojection Jacobian, in gtsam Pose3 tangent order."""
    ref_T_cam = gtsam.Pose3(invert(camera_T_ref))

    def project(pose: gtsam.Pose3) -> np.ndarray:
        cam_T_ref = invert(pose.matrix())
        pc = points @ cam_T_ref[:3, :3].T + cam_T_ref[:3, 3]
        uv, _ = camera.project(pc)
        return uv.ravel()

    base = project(ref_T_cam)
    eps = 1e-6
    J = np.empty((base.size, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        J[:, k] = (project(ref_T_cam.retract(d)) - base) / eps
    return sigma_px**2 * np.linalg.inv(J.T @ J + 1e-9 * np.eye(6))


def _solve_pnp(points: np.ndarray, pixels: np.ndarray, camera: PinholeCamera, cfg: LoopConfig):
    """RANSAC PnP then Levenberg-Marquardt; None when the points are too few or degenerate."""
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            points,
            pixels,
            camera.K,
            None,
            reprojectionError=cfg.ransac_px,
            iterationsCount=300,
            confidence=0.999,
            flags=cv2.SOLVEPNP_SQPNP,
        )
    except cv2.error:  # degenerate configurations (e.g. nearly coincident points) assert inside
        return None
    if not ok or inliers is None or len(inliers) < 6:
        return None
    idx = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(points[idx], pixels[idx], camera.K, None, rvec, tvec)
    cam_T_ref = make_pose(cv2.Rodrigues(rvec)[0], tvec.ravel())
    proj, _ = camera.project(points @ cam_T_ref[:3, :3].T + cam_T_ref[:3, 3])
    err = np.linalg.norm(proj - pixels, axis=1)
    inl = err <= cfg.ransac_px
    return cam_T_ref, inl, float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else float("inf")


@dataclass
class LoopContext:
    """What one query shares across the places it verifies."""

    query_id: int
    image: np.ndarray
    database: LocationDatabase
    keyframe_poses: list[np.ndarray]
    keyframe_path: list[float]
    camera: PinholeCamera
    cfg: LoopConfig
    out_of_view: Callable[[int], bool] | None = None  # keyframe -> looked away from before the query

    @property
    def here(self) -> float:
        return self.keyframe_path[self.query_id]

    def is_old(self, keyframe: int) -> bool:
        """Far enough back to be a loop candidate: along the path, or out of view since
        (:mod:`slam.loops.revisits`)."""
        if self.here - self.keyframe_path[keyframe] >= self.cfg.min_separation_m:
            return True
        return self.out_of_view is not None and keyframe < self.query_id and self.out_of_view(keyframe)

    def points_in(self, ref: int, lm: Landmark, indices: np.ndarray) -> np.ndarray:
        """Landmark points (anchor frame) moved into keyframe ``ref``'s frame by local odometry."""
        ref_T_anchor = invert(self.keyframe_poses[ref]) @ self.keyframe_poses[lm.keyframe]
        return lm.points_3d[indices] @ ref_T_anchor[:3, :3].T + ref_T_anchor[:3, 3]


def _places(anchors: list[int], gap: int) -> dict[int, int]:
    """Place index of each anchor keyframe: runs of anchors at most ``gap`` keyframes apart."""
    place_of, place = {}, 0
    ordered = sorted(set(anchors))
    for a, b in zip(ordered, [*ordered[1:], None], strict=True):
        place_of[a] = place
        if b is None or b - a > gap:
            place += 1
    return place_of


def detect_loop(
    query_id: int,
    image: np.ndarray,
    patches: list[Patch],
    descriptors: np.ndarray,
    database: LocationDatabase,
    keyframe_poses: list[np.ndarray],
    keyframe_path: list[float],
    camera: PinholeCamera,
    cfg: LoopConfig,
    out_of_view: Callable[[int], bool] | None = None,
    near: Callable[[int], bool] | None = None,
) -> LoopHypothesis | None:
    """Find, verify and solve the best loop closure of keyframe ``query_id``; None if no candidate.

    ``keyframe_poses`` are the current (odometry) estimates ``world_T_camera`` of keyframes
    0..query_id and ``keyframe_path`` their odometry path length; both are used only locally,
    to move landmark points between nearby old keyframes, and to bound the drift.
    ``out_of_view(k)``: whether the camera looked away from keyframe ``k`` since (a keyframe
    is a candidate when it is ``min_separation_m`` back along the path, or out of view since).
    ``near(k)``: whether keyframe ``k`` is near the place the walk decision named
    (``[loops] walk_decision``): after the places the tentative matches rank best, when none was
    accepted nor found to be a look-alike (whose landmarks then repeat: the order keeps finding
    them), that place is verified too.
    """
    if not len(database) or not len(descriptors):
        return None
    ctx = LoopContext(query_id, image, database, keyframe_poses, keyframe_path, camera, cfg, out_of_view)
    old = np.array([ctx.is_old(lm.keyframe) for lm in database.landmarks])
    if not old.any():
        return None
    ranked = ranked_places(database, descriptors, cfg, old)
    best: LoopHypothesis | None = None
    for score, candidates in ranked:
        best = _better(best, _verify_place(ctx, patches, candidates, score))
        if best.accepted or best.look_alike:
            return best
    if near is not None:  # the walk decision's place, unless the ranking held it already
        there = old & np.array([near(lm.keyframe) for lm in database.landmarks])
        tried = [{m.landmark_index for m in c} for _, c in ranked]
        for score, candidates in ranked_places(database, descriptors, cfg, there)[:1] if there.any() else []:
            if {m.landmark_index for m in candidates} not in tried:
                best = _better(best, _verify_place(ctx, patches, candidates, score))
    return best


def _better(best: LoopHypothesis | None, hyp: LoopHypothesis) -> LoopHypothesis:
    """The hypothesis to keep: accepted first, then more PnP inliers (the earlier on a tie)."""
    if best is None or (hyp.accepted, hyp.num_inliers) > (best.accepted, best.num_inliers):
        return hyp
    return best


def ranked_places(
    database: LocationDatabase,
    descriptors: np.ndarray,
    cfg: LoopConfig,
    allowed: np.ndarray | None,
    canonical: Callable[[int], int] | None = None,
) -> list[tuple[float, list[TentativeMatch]]]:
    """The best ``cfg.max_places`` places of the tentative matches: (score, their matches), best first.

    Places are runs of the matched landmarks' anchor keyframes, or of ``canonical(anchor)`` (e.g.
    the first keyframe at the same spot, so that one place seen on several laps is one place); a
    place's score is the summed similarity of its unambiguous tentative matches.
    """
    tentative = database.query(
        descriptors, min_similarity=cfg.min_similarity, top_k=cfg.top_k, allowed=allowed
    )
    if not tentative:
        return []
    key = canonical or (lambda k: k)
    place_of = _places(
        [key(database.landmarks[m.landmark_index].keyframe) for m in tentative], cfg.link_search_keyframes
    )

    def place(m: TentativeMatch) -> int:
        return place_of[key(database.landmarks[m.landmark_index].keyframe)]

    # A query region is evidence only if all its look-alikes are distinctive and at one place:
    # a region that resembles two places, or a landmark known to repeat (a door), proves nothing.
    places_of_query: dict[int, set[int]] = defaultdict(set)
    ambiguous: set[int] = set()
    for m in tentative:
        places_of_query[m.query_index].add(place(m))
        if not database.landmarks[m.landmark_index].distinctive:
            ambiguous.add(m.query_index)
    ambiguous |= {q for q, p in places_of_query.items() if len(p) > 1}
    tentative = [m for m in tentative if m.query_index not in ambiguous]
    score: dict[int, float] = defaultdict(float)
    for m in tentative:
        score[place(m)] += m.similarity
    ranked = sorted(score, key=score.get, reverse=True)[: cfg.max_places]
    return [(score[p], [m for m in tentative if place(m) == p]) for p in ranked]


@dataclass
class _Solved:
    """The PnP solution of a verified place, in its reference keyframe ``ref``'s frame."""

    query_T_ref: np.ndarray
    points: np.ndarray  # (n, 3) verified points in the reference frame
    inliers: np.ndarray  # (n,) bool
    rmse_px: float


def verify_geometry(
    ctx: LoopContext, patches: list[Patch], candidates: list[TentativeMatch], score: float
) -> tuple[LoopHypothesis, _Solved | None]:
    """Verify a place's tentative matches, look for its other landmarks, solve PnP in its frame.

    Returns the hypothesis (``match`` = the reference keyframe, counts, and the reason when it
    fails a threshold) and the solution when it passed ``min_landmarks``, ``min_inliers`` and
    ``max_rmse_px``; nothing about odometry is used beyond moving landmarks near the reference.
    """
    cfg, db = ctx.cfg, ctx.database
    ref = db.landmarks[candidates[0].landmark_index].keyframe
    hyp = LoopHypothesis(query=ctx.query_id, match=ref, num_tentative=len(candidates), score=float(score))

    # Verify each tentative pair; at most one verified match per landmark and per query region.
    used_queries: set[int] = set()
    used: set[int] = set()
    pts3d, pix = [], []
    # The verifications are independent: all run first, on two threads, and are taken in order
    # (the result of verifying one after another; the few a sequential pass would skip, of a
    # landmark or region already matched, cost less than the wait).
    tried = [m for m in candidates if len(db.landmarks[m.landmark_index].points_3d)]
    jobs = []
    for m in tried:
        lm = db.landmarks[m.landmark_index]
        guess = patches[m.query_index].image_T_patch @ lm.view_transforms[m.view]
        jobs.append((lm.patch.pixels, ctx.image, guess, None, lm.points_patch))
    for m, res in zip(tried, map_in_threads(verify_match, jobs), strict=True):
        lm = db.landmarks[m.landmark_index]
        if m.query_index in used_queries or lm.id in used:
            continue
        if res.verified:
            used_queries.add(m.query_index)
            used.add(lm.id)
            pts3d.append(ctx.points_in(ref, lm, res.point_indices))
            pix.append(res.points_image)

    # Guided verification: the place is known, so its other landmarks (repeated structure such
    # as doors included, now at a predicted position) are looked for where a first pose puts them.
    first = _solve_pnp(np.concatenate(pts3d), np.concatenate(pix), ctx.camera, cfg) if pts3d else None
    if first is not None:
        guided: list[tuple[Landmark, np.ndarray]] = []
        for lm in db.landmarks:
            if lm.id in used or not len(lm.points_3d) or abs(lm.keyframe - ref) > cfg.link_search_keyframes:
                continue
            if not ctx.is_old(lm.keyframe):
                continue
            uv, z = ctx.camera.project(
                ctx.points_in(ref, lm, slice(None)) @ first[0][:3, :3].T + first[0][:3, 3]
            )
            inside = (z > 0.1) & ctx.camera.contains(uv, margin=8)
            if inside.sum() < 6:
                continue
            G, _ = cv2.findHomography(lm.points_patch[inside], uv[inside], 0)
            if G is not None:
                guided.append((lm, G))
        found = map_in_threads(
            verify_match, [(lm.patch.pixels, ctx.image, G, None, lm.points_patch) for lm, G in guided]
        )
        for (lm, _), res in zip(guided, found, strict=True):
            if res.verified:
                used.add(lm.id)
                pts3d.append(ctx.points_in(ref, lm, res.point_indices))
                pix.append(res.points_image)
    hyp.landmark_ids = sorted(used)
    hyp.num_verified_landmarks = len(used)
    if hyp.num_verified_landmarks < cfg.min_landmarks:
        hyp.reason = f"{hyp.num_verified_landmarks} verified landmark(s), need {cfg.min_landmarks}"
        return hyp, None
    points = np.concatenate(pts3d)
    hyp.num_points = len(points)
    solved = _solve_pnp(points, np.concatenate(pix), ctx.camera, cfg)
    if solved is None:
        hyp.reason = "PnP failed"
        return hyp, None
    query_T_ref, inliers, rmse = solved
    hyp.num_inliers, hyp.rmse_px = int(inliers.sum()), rmse
    if hyp.num_inliers < cfg.min_inliers:
        hyp.reason = f"{hyp.num_inliers} PnP inliers, need {cfg.min_inliers}"
        return hyp, None
    if rmse > cfg.max_rmse_px:
        hyp.reason = f"reprojection RMSE {rmse:.2f} px > {cfg.max_rmse_px}"
        return hyp, None
    return hyp, _Solved(query_T_ref, points, inliers, rmse)


def _verify_place(
    ctx: LoopContext, patches: list[Patch], candidates: list[TentativeMatch], score: float
) -> LoopHypothesis:
    cfg = ctx.cfg
    hyp, solved = verify_geometry(ctx, patches, candidates, score)
    if solved is None:
        return hyp
    ref, query_T_ref, rmse = hyp.match, solved.query_T_ref, solved.rmse_px
    points, inliers = solved.points, solved.inliers

    # Link the query to the nearest old keyframe around the reference.
    poses = ctx.keyframe_poses
    world_T_query = poses[ref] @ invert(query_T_ref)
    lo, hi = max(0, ref - cfg.link_search_keyframes), min(len(poses), ref + cfg.link_search_keyframes + 1)
    link = min(
        (k for k in range(lo, hi) if ctx.is_old(k)), key=lambda k: pose_distance(poses[k], world_T_query)[0]
    )
    dist, angle = pose_distance(poses[link], world_T_query)
    hyp.match = link
    if dist > cfg.max_link_distance_m or angle > cfg.max_link_angle_deg:
        hyp.reason = f"nearest old keyframe {dist:.2f} m / {angle:.0f} deg away"
        return hyp
    # Odometry cannot have drifted arbitrarily: a closure that moves the query further than the
    # drift bound over the path since the old keyframe is a look-alike place.
    jump = float(np.linalg.norm(world_T_query[:3, 3] - poses[ctx.query_id][:3, 3]))
    bound = max(
        cfg.look_alike_min_distance_m, cfg.odometry_drift_fraction * (ctx.here - ctx.keyframe_path[link])
    )
    if jump > bound:
        hyp.reason = f"inconsistent with odometry: moves the query {jump:.1f} m (bound {bound:.1f} m)"
        hyp.look_alike = True
        return hyp
    link_T_ref = invert(poses[link]) @ poses[ref]
    points_link = points[inliers] @ link_T_ref[:3, :3].T + link_T_ref[:3, 3]
    query_T_link = query_T_ref @ invert(link_T_ref)
    hyp.relative_pose = invert(query_T_link)
    hyp.covariance = pnp_covariance(points_link, query_T_link, ctx.camera, max(rmse, 0.3))
    # Degenerate geometry (points nearly collinear, or all far away) leaves the pose poorly
    # constrained in some direction even when the reprojection fits.
    sigma_t = float(np.sqrt(np.linalg.eigvalsh(hyp.covariance[3:, 3:])[-1]))
    sigma_r = float(np.degrees(np.sqrt(np.linalg.eigvalsh(hyp.covariance[:3, :3])[-1])))
    if sigma_t > cfg.max_sigma_m or sigma_r > cfg.max_sigma_deg:
        hyp.reason = f"degenerate geometry: pose sigma {sigma_t:.2f} m / {sigma_r:.1f} deg"
        return hyp
    hyp.accepted = True
    hyp.reason = "verified"
    return hyp
