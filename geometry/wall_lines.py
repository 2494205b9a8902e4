"""3D lines of a wall model, their visible projection into a camera, image segments and association.

Conventions: world frame of :mod:`geometry.walls` (x, y on the floor, z up); poses are
``world_T_camera`` with OpenCV camera axes (x right, y down, z forward); pixel centres at integer
coordinates, as :class:`geometry.camera.PinholeCamera`.  :func:`model_lines` lists the 3D
segments (wall-end / corner verticals, door frames, floor and ceiling boundaries);
:func:`project_lines` clips them exactly to the near plane and the image and drops the parts a
ray from the camera centre finds behind a wall; :func:`detect_segments` runs OpenCV's LSD;
:func:`associate` matches segments to projected lines by angle, end-point distance and overlap.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from geometry.camera import PinholeCamera
from geometry.se3 import invert
from geometry.walls import WallModel

KINDS = ("corner", "wall_end", "door", "door_top", "floor", "ceiling", "extra")


@dataclass(frozen=True)
class ModelLines:
    """3D line segments of a wall model.

    Attributes
    ----------
    points : np.ndarray
        (n, 2, 3) end points in the world frame (metres).
    kinds : np.ndarray
        (n,) labels from :data:`KINDS`: ``corner`` (vertical edge shared by walls), ``wall_end``
        (vertical edge of a free wall end), ``door`` (vertical door-frame edge), ``door_top``
        (door head), ``floor`` / ``ceiling`` (wall boundary at z = 0 / z = height), ``extra``.
    wall_index : np.ndarray
        (n,) index of the (first) wall the line lies on; -1 for extra lines.
    """

    points: np.ndarray
    kinds: np.ndarray
    wall_index: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def model_lines(
    walls: WallModel,
    doors: Sequence[Mapping] | None = None,
    extra_lines: np.ndarray | None = None,
    merge_distance: float = 1e-3,
) -> ModelLines:
    """The 3D line segments of a wall model.

    Parameters
    ----------
    walls : WallModel
        Vertical walls standing on the floor.
    doors : sequence of mapping, optional
        Doors as in ``slam.sim.hallway.hallway_layout`` (the sequence metadata): each with
        ``wall_index``, ``along`` (centre, metres from the wall start), ``width`` and ``height``.
        Each adds its two vertical frame edges and its head (``door_top``).
    extra_lines : np.ndarray, optional
        (k, 2, 3) further world segments (kind ``extra``), e.g. vertical edges from another source.
    merge_distance : float
        Wall ends closer than this (metres, in the floor plane) are one vertical ``corner`` edge,
        as high as the highest wall meeting there.

    Returns
    -------
    ModelLines

    Raises
    ------
    ValueError
        If a door names a missing wall or lies outside it, or ``extra_lines`` has a bad shape.
    """
    pts: list[np.ndarray] = []
    kinds: list[str] = []
    idx: list[int] = []

    def add(p: np.ndarray | list, kind: str, i: int) -> None:
        pts.append(np.asarray(p, dtype=float))
        kinds.append(kind)
        idx.append(i)

    ends: list[list] = []  # [xy, height, first wall, count]
    for i, w in enumerate(walls.walls):
        c = w.corners()
        add(c[[0, 1]], "floor", i)
        add(c[[3, 2]], "ceiling", i)
        for xy in (np.array(w.start, float), np.array(w.end, float)):
            for e in ends:
                if np.linalg.norm(e[0] - xy) <= merge_distance:
                    e[1], e[3] = max(e[1], w.height), e[3] + 1
                    break
            else:
                ends.append([xy, w.height, i, 1])
    for xy, h, i, count in ends:
        add([[xy[0], xy[1], 0.0], [xy[0], xy[1], h]], "corner" if count > 1 else "wall_end", i)
    for j, d in enumerate(doors or ()):
        try:
            wi, along = int(d["wall_index"]), float(d["along"])
            width, height = float(d["width"]), float(d["height"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"door {j}: expected wall_index, along, width and height: {exc}") from exc
        if not 0 <= wi < len(walls.walls):
            raise ValueError(f"door {j}: wall_index {wi} is not a wall (the model has {len(walls.walls)})")
        w = walls.walls[wi]
        a, b = along - width / 2, along + width / 2
        if a < -merge_distance or b > w.length + merge_distance or not 0 < height <= w.height:
            raise ValueError(f"door {j}: [{a:.3f}, {b:.3f}] x height {height} does not fit on wall {wi}")
        xa = np.array(w.start) + a * w.direction
        xb = np.array(w.start) + b * w.direction
        add([[*xa, 0.0], [*xa, height]], "door", wi)
        add([[*xb, 0.0], [*xb, height]], "door", wi)
        add([[*xa, height], [*xb, height]], "door_top", wi)
    for p in [] if extra_lines is None else _check_array(extra_lines, (2, 3), "extra_lines", "k"):
        add(p, "extra", -1)
    return ModelLines(
        np.array(pts, dtype=float).reshape(-1, 2, 3), np.array(kinds, dtype="<U8"), np.array(idx, dtype=int)
    )


@dataclass(frozen=True)
class ProjectionParams:
    """Options of :func:`project_lines`.

    Attributes
    ----------
    near : float
        Near plane depth (metres); parts of segments closer than this are clipped.
    sample_px : float
        Spacing of the visibility samples along the projected segment (pixels).
    max_samples : int
        At most this many samples per segment.
    occlusion_tolerance : float
        A wall hides a sample only if it is hit this much (metres) before the sample, so that
        lines on a wall's border are not hidden by that wall.
    min_length_px : float
        Visible pieces shorter than this in the image are dropped.
    """

    near: float = 0.05
    sample_px: float = 3.0
    max_samples: int = 400
    occlusion_tolerance: float = 0.02
    min_length_px: float = 8.0


@dataclass(frozen=True)
class ProjectedLines:
    """Visible pieces of model lines in one image (a line hidden in the middle gives two pieces).

    Attributes
    ----------
    endpoints : np.ndarray
        (k, 2, 2) pixel end points (u, v) of each piece.
    line_index : np.ndarray
        (k,) index of the piece's 3D line in the :class:`ModelLines`.
    visible_fraction : np.ndarray
        (k,) fraction of the whole 3D segment's length that this piece covers.
    points3d : np.ndarray
        (k, 2, 3) world end points of the piece (on its 3D line).
    """

    endpoints: np.ndarray
    line_index: np.ndarray
    visible_fraction: np.ndarray
    points3d: np.ndarray

    def __len__(self) -> int:
        return len(self.endpoints)


def _check_pose(world_T_camera: np.ndarray) -> np.ndarray:
    T = np.asarray(world_T_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"world_T_camera must be a 4x4 pose, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError("world_T_camera has non-finite entries")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError("world_T_camera is not a rigid transform (rotation not orthonormal or bad last row)")
    return T


def _check_array(a: np.ndarray, tail: tuple[int, int], name: str, n: str) -> np.ndarray:
    """``a`` as a float array of shape (n, *tail) with finite entries, else ValueError naming it."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 3 or a.shape[1:] != tail:
        raise ValueError(f"{name} must have shape ({n}, {tail[0]}, {tail[1]}), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} have non-finite end points")
    return a


def _clip_interval(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """Shrink ``[lo, hi]`` in place to the t where ``a + b t >= 0`` (per row)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -a / b
    up, down = b > 0, b < 0
    lo[up] = np.maximum(lo[up], t[up])
    hi[down] = np.minimum(hi[down], t[down])
    hi[(b == 0) & (a < 0)] = -np.inf


def _occluded(walls: WallModel, c: np.ndarray, p: np.ndarray, tol: float) -> np.ndarray:
    """(m,) True where the ray from camera centre ``c`` to world point ``p[i]`` crosses a wall first."""
    hidden = np.zeros(len(p), dtype=bool)
    dist = np.linalg.norm(p - c, axis=1)
    h = p[:, :2] - c[:2]  # ray c + s h, s in (0, 1)
    for w in walls.walls:
        q = np.array(w.start, float) - c[:2]
        e = np.subtract(w.end, w.start).astype(float)
        with np.errstate(divide="ignore", invalid="ignore"):
            den = h[:, 0] * e[1] - h[:, 1] * e[0]
            s = (q[0] * e[1] - q[1] * e[0]) / den
            r = (q[0] * h[:, 1] - q[1] * h[:, 0]) / den
        z = c[2] + s * (p[:, 2] - c[2])
        hit = (s > 0) & (s * dist < dist - tol) & (r >= 0) & (r <= 1) & (z >= 0) & (z <= w.height)
        hidden |= hit
    return hidden


def project_lines(
    lines: ModelLines | np.ndarray,
    camera: PinholeCamera,
    world_T_camera: np.ndarray,
    walls: WallModel | None = None,
    params: ProjectionParams | None = None,
) -> ProjectedLines:
    """Project model lines into a camera, keeping their visible pieces.

    Parameters
    ----------
    lines : ModelLines or np.ndarray
        The 3D segments (e.g. from :func:`model_lines`), or their (n, 2, 3) end points.
    camera : PinholeCamera
        Intrinsics and image size.
    world_T_camera : np.ndarray
        4x4 camera pose.
    walls : WallModel, optional
        Walls that can hide lines; ``None`` skips the occlusion test.
    params : ProjectionParams, optional

    Returns
    -------
    ProjectedLines
        Pieces inside the image, in front of the near plane and not hidden, at least
        ``min_length_px`` long.  Occlusion boundaries are located to half a sample spacing.

    Raises
    ------
    ValueError
        If the pose is not a finite rigid 4x4 transform or the lines have a bad shape.
    """
    p = params or ProjectionParams()
    T = _check_pose(world_T_camera)
    P = _check_array(getattr(lines, "points", lines), (2, 3), "lines", "n")
    n = len(P)
    cTw = invert(T)
    A = P[:, 0] @ cTw[:3, :3].T + cTw[:3, 3]  # camera-frame start points
    D = P[:, 1] @ cTw[:3, :3].T + cTw[:3, 3] - A  # and directions: X(t) = A + t D, t in [0, 1]
    lo, hi = np.zeros(n), np.ones(n)
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    W1, H1 = camera.width - 1, camera.height - 1
    # Half-spaces a . X >= 0: near plane (offset), then the four image borders (through the centre).
    _clip_interval(A[:, 2] - p.near, D[:, 2], lo, hi)
    for g in ((fx, 0, cx), (-fx, 0, W1 - cx), (0, fy, cy), (0, -fy, H1 - cy)):
        g = np.array(g, float)
        _clip_interval(A @ g, D @ g, lo, hi)
    keep = np.flatnonzero(hi > lo)
    out_uv, out_idx, out_frac, out_xyz = [], [], [], []
    c = T[:3, 3]
    for i in keep:
        ends_uv, _ = camera.project(A[i] + np.array([lo[i], hi[i]])[:, None] * D[i])
        length_px = float(np.linalg.norm(ends_uv[1] - ends_uv[0]))
        if length_px < p.min_length_px:
            continue
        m = int(np.clip(np.ceil(length_px / p.sample_px), 2, p.max_samples))
        # Samples uniform in the image: invert the projective map t -> image position.
        f = np.linspace(0.0, 1.0, m)
        z0, z1 = A[i, 2] + lo[i] * D[i, 2], A[i, 2] + hi[i] * D[i, 2]
        t = lo[i] + (hi[i] - lo[i]) * f * z0 / (z1 + f * (z0 - z1))
        vis = np.ones(m, dtype=bool)
        if walls is not None:
            world = P[i, 0] + t[:, None] * (P[i, 1] - P[i, 0])
            vis = ~_occluded(walls, c, world, p.occlusion_tolerance)
        edges = np.flatnonzero(np.diff(np.r_[0, vis.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2] - 1, strict=True):
            ta = t[a] if a == 0 else 0.5 * (t[a - 1] + t[a])
            tb = t[b] if b == m - 1 else 0.5 * (t[b] + t[b + 1])
            uv, _ = camera.project(A[i] + np.array([ta, tb])[:, None] * D[i])
            if np.linalg.norm(uv[1] - uv[0]) < p.min_length_px:
                continue
            out_uv.append(uv)
            out_idx.append(i)
            out_frac.append(tb - ta)
            out_xyz.append(P[i, 0] + np.array([ta, tb])[:, None] * (P[i, 1] - P[i, 0]))
    return ProjectedLines(
        np.array(out_uv, dtype=float).reshape(-1, 2, 2),
        np.array(out_idx, dtype=int),
        np.array(out_frac, dtype=float),
        np.array(out_xyz, dtype=float).reshape(-1, 2, 3),
    )


def detect_segments(image: np.ndarray, min_length_px: float = 15.0, refine: bool = True) -> np.ndarray:
    """Line segments of a grey image by OpenCV's LSD (``cv2.createLineSegmentDetector``).

    Parameters
    ----------
    image : np.ndarray
        (H, W) uint8 grey image.
    min_length_px : float
        Shorter segments are dropped.
    refine : bool
        LSD's standard refinement (``cv2.LSD_REFINE_STD``: splits curved segments), else none.

    Returns
    -------
    np.ndarray
        (m, 2, 2) end points (u, v) in pixels, pixel centres at integer coordinates.

    Raises
    ------
    ValueError
        If the image is not a 2D uint8 array.
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"image must be a 2D uint8 grey array, got shape {img.shape} and dtype {img.dtype}")
    mode = cv2.LSD_REFINE_STD if refine else cv2.LSD_REFINE_NONE
    found = cv2.createLineSegmentDetector(mode).detect(np.ascontiguousarray(img))[0]
    if found is None:
        return np.zeros((0, 2, 2))
    # LSD's coordinates already put pixel centres at integers: shifting them by half a pixel
    # moves true matches off their model lines (docs/results/wall_lines.md).
    seg = found.reshape(-1, 2, 2).astype(float)
    return seg[np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) >= min_length_px]


class Association(NamedTuple):
    """One match: 3D model line index, segment index, RMS end-point distance (pixels)."""

    line: int
    segment: int
    residual: float


def associate(
    projected: ProjectedLines,
    segments: np.ndarray,
    max_angle_deg: float = 3.0,
    max_distance_px: float = 4.0,
    min_overlap: float = 0.5,
) -> list[Association]:
    """Match detected segments to projected model lines, one-to-one.

    A pair is a candidate when the segment's direction is within ``max_angle_deg`` of the
    projected line's, both segment end points lie within ``max_distance_px`` of the infinite
    projected line, and at least ``min_overlap`` of the segment's length projects onto the
    projected piece.  Its residual is the RMS of the two end-point distances.  Candidates are
    accepted best residual first, each model line and each segment at most once.

    Parameters
    ----------
    projected : ProjectedLines
        Visible model lines (:func:`project_lines`).
    segments : np.ndarray
        (m, 2, 2) detected segments (:func:`detect_segments`).
    max_angle_deg, max_distance_px, min_overlap : float
        The gates above.

    Returns
    -------
    list of Association
        ``(line, segment, residual)`` tuples sorted by residual; ``line`` indexes the 3D
        :class:`ModelLines` (``projected.line_index`` values).

    Raises
    ------
    ValueError
        If ``segments`` is not finite with shape (m, 2, 2) or a gate is not positive.
    """
    S = _check_array(segments, (2, 2), "segments", "m")
    if not (max_angle_deg > 0 and max_distance_px > 0 and 0 <= min_overlap <= 1):
        raise ValueError(
            f"need max_angle_deg > 0, max_distance_px > 0 and min_overlap in [0, 1], got "
            f"{max_angle_deg}, {max_distance_px}, {min_overlap}"
        )
    L = projected.endpoints
    if len(L) == 0 or len(S) == 0:
        return []
    a = L[:, 0]
    d = L[:, 1] - a
    length = np.linalg.norm(d, axis=1)
    d = d / length[:, None]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    sd = S[:, 1] - S[:, 0]
    slen = np.linalg.norm(sd, axis=1)
    cos = np.abs(d @ (sd / np.maximum(slen, 1e-12)[:, None]).T)  # (k, m)
    rel = S[None, :, :, :] - a[:, None, None, :]  # (k, m, 2, 2)
    dist = np.abs(np.einsum("kmej,kj->kme", rel, nrm))
    along = np.einsum("kmej,kj->kme", rel, d)
    overlap = np.clip(along.max(2), 0, length[:, None]) - np.clip(along.min(2), 0, length[:, None])
    ok = (
        (cos >= np.cos(np.radians(max_angle_deg)))
        & (dist.max(2) <= max_distance_px)
        & (overlap >= min_overlap * slen[None, :])
    )
    residual = np.sqrt(0.5 * (dist**2).sum(2))
    kk, mm = np.nonzero(ok)
    order = np.argsort(residual[kk, mm], kind="stable")
    used_lines: set[int] = set()
    used_segments: set[int] = set()
    out = []
    for j in order:
        line, seg = int(projected.line_index[kk[j]]), int(mm[j])
        if line in used_lines or seg in used_segments:
            continue
        used_lines.add(line)
        used_segments.add(seg)
        out.append(Association(line, seg, float(residual[kk[j], mm[j]])))
    return out


def segment_residuals(
    projected: ProjectedLines, segments: np.ndarray, matches: Sequence[tuple[int, int, float]]
) -> np.ndarray:
    """RMS distances (pixels) of matched segments' end points to their model line's projection.

    Re-evaluates given matches (e.g. found at one pose) under another projection, as a
    wall-line factor does; a match whose model line is not visible in ``projected`` gets NaN.

    Parameters
    ----------
    projected : ProjectedLines
        Model lines projected with the pose to evaluate.
    segments : np.ndarray
        (m, 2, 2) detected segments.
    matches : sequence of (line, segment, residual)
        E.g. from :func:`associate`; the residual is ignored.

    Returns
    -------
    np.ndarray
        (len(matches),) residuals.
    """
    S = _check_array(segments, (2, 2), "segments", "m")
    first = {int(i): k for k, i in reversed(list(enumerate(projected.line_index)))}
    out = np.full(len(matches), np.nan)
    for j, (line, seg, _) in enumerate(matches):
        if line not in first:
            continue
        a, b = projected.endpoints[first[line]]
        d = (b - a) / np.linalg.norm(b - a)
        dist = (S[seg] - a) @ np.array([-d[1], d[0]])
        out[j] = float(np.sqrt(0.5 * np.sum(dist**2)))
    return out
