"""A small, fast ray-caster of textured vertical walls, a floor and a ceiling.

It renders grey images and depth maps of scenes made of vertical wall rectangles standing on a
flat floor (the :mod:`geometry.walls` model), for synthetic sequences such as the rendered
hallway of :mod:`slam.sim.hallway`.

The column-casting trick
------------------------
The camera must be *upright*: its y axis (image down) points along world -z, i.e. zero roll and
zero pitch, as for a forward-looking camera on a ground robot.  The ray of pixel ``(u, v)`` is
then, with ``t`` its depth (z along the optical axis),

    X(t) = c + t * (h_u, -(v - cy) / fy),    h_u = R[:2, 0] * (u - cx) / fx + R[:2, 2],

where ``c`` is the camera centre and ``h_u`` a horizontal vector that depends only on the image
column.  All rays of one column therefore share the same floorplan line ``c + t * h_u``: a 2D
ray cast through the floorplan decides for the whole column which vertical wall is hit and at
which depth ``t`` (the wall is a vertical plane, so the depth is the same for every row).  The
rows only decide *what* is seen at that column: the height of the ray at the wall,
``z = c_z - t (v - cy) / fy``, says whether the pixel is on the wall (``0 <= z <= height``), or
sees the floor (``z < 0``) or the ceiling above it; floor and ceiling depths only depend on the
row.  So a frame costs one ``(walls x columns)`` segment intersection and a few ``(H, W)``
array operations; no Python loop runs over pixels.

Rays that pass over a wall lower than the ceiling see the ceiling or floor, never a wall behind
it; the scenes rendered here (walls up to the ceiling, camera below their tops) never need that.

Textures
--------
All textures are packed once per :class:`Scene` into one atlas (long walls cut into chunks with
gutters so that the atlas stays within OpenCV's size limit) and a mip-map pyramid of it.  Each
pixel samples the atlas bilinearly (``cv2.remap``) at the pyramid level matching its footprint
in texels (trilinear filtering with a little anisotropy), so that distant posters do not alias
into noise.  Call :meth:`Scene.invalidate` after changing a texture in place.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from geometry.camera import PinholeCamera
from geometry.walls import Wall

_LEVELS = 6  # mip levels 0..5 (down-sampling by up to 32)
_ALIGN = 2 ** (_LEVELS - 1)  # atlas items start and end on multiples of this
_GUTTER = 2 * _ALIGN  # texels of edge / wrap padding around every atlas item
_CHUNK = 2048 - 2 * _GUTTER  # texture columns per atlas chunk
_MAX_ATLAS = 32000  # cv2.remap needs images below SHRT_MAX on each side
_SCALE = 65535.0  # the atlas is uint16


@dataclass
class TexturedWall:
    """A wall with its texture.

    Parameters
    ----------
    wall : Wall
        The vertical rectangle above the floor segment ``wall.start -> wall.end``.
    texture : np.ndarray
        Float32 grey texture in [0, 1], shape (rows, cols).  Column 0 is at ``wall.start`` and
        columns increase towards ``wall.end``; row 0 is the top of the wall (z = height), rows
        increase downwards.  Normally ``rows ~ height * texels_per_metre`` and
        ``cols ~ length * texels_per_metre``; coordinates outside are clamped to the edge.
    texels_per_metre : float
        Texture resolution on the wall.
    """

    wall: Wall
    texture: np.ndarray
    texels_per_metre: float


@dataclass
class Scene:
    """Textured walls plus a floor (z = 0) and a ceiling (z = ``ceiling_height``).

    Parameters
    ----------
    walls : list of TexturedWall
        The walls; each is visible from both sides.
    floor_texture, ceiling_texture : np.ndarray or None
        Float32 grey tiles in [0, 1], repeated (wrapped) over the plane: texel (row, col) of a
        point (x, y) is ``(y, x) * texels_per_metre`` modulo the tile size.  ``None`` leaves
        that plane out (black, infinite depth).
    texels_per_metre : float
        Resolution of the floor and ceiling tiles.
    ceiling_height : float
        Height of the ceiling plane in metres.
    """

    walls: list[TexturedWall]
    floor_texture: np.ndarray | None = None
    ceiling_texture: np.ndarray | None = None
    texels_per_metre: float = 100.0
    ceiling_height: float = 2.6
    _compiled: _Atlas | None = field(default=None, init=False, repr=False, compare=False)

    def compile(self) -> _Atlas:
        """Build (once) and return the texture atlas and wall tables used by :func:`render`."""
        if self._compiled is None:
            self._compiled = _Atlas.build(self)
        return self._compiled

    def invalidate(self) -> None:
        """Forget the compiled atlas (after changing walls or textures in place)."""
        self._compiled = None


@dataclass
class _Atlas:
    levels: list[np.ndarray]  # uint16 mip pyramid of the packed textures
    origin: np.ndarray  # (n_items, 2) x0, y0 of every packed item (its gutter included)
    p0: np.ndarray  # (n_walls, 2) wall start
    edge: np.ndarray  # (n_walls, 2) end - start
    unit: np.ndarray  # (n_walls, 2) unit direction
    normal: np.ndarray  # (n_walls, 2) unit normal
    length: np.ndarray
    height: np.ndarray
    tpm: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    first_item: np.ndarray  # index of each wall's first chunk in ``origin``
    n_chunks: np.ndarray
    floor_item: int  # -1 when there is no floor
    ceiling_item: int

    @classmethod
    def build(cls, scene: Scene) -> _Atlas:
        items: list[np.ndarray] = []
        first, count = [], []
        for tw in scene.walls:
            tex = _as_texture(tw.texture, tw.wall.name or "wall")
            padded = np.pad(tex, _GUTTER, mode="edge")
            n = max(1, -(-tex.shape[1] // _CHUNK))
            first.append(len(items))
            count.append(n)
            for k in range(n):
                items.append(padded[:, k * _CHUNK : k * _CHUNK + _CHUNK + 2 * _GUTTER])
        planes = []
        for tex in (scene.floor_texture, scene.ceiling_texture):
            if tex is None:
                planes.append(-1)
                continue
            planes.append(len(items))
            items.append(np.pad(_as_texture(tex, "floor/ceiling"), _GUTTER, mode="wrap"))
        origin, levels = _pack(items)
        walls = [tw.wall for tw in scene.walls]
        p0 = np.array([w.start for w in walls], dtype=float).reshape(-1, 2)
        edge = np.array([w.end for w in walls], dtype=float).reshape(-1, 2) - p0
        length = np.linalg.norm(edge, axis=1)
        if np.any(length <= 0):
            raise ValueError("a wall has zero length")
        unit = edge / length[:, None]
        return cls(
            levels=levels,
            origin=origin,
            p0=p0,
            edge=edge,
            unit=unit,
            normal=np.stack([-unit[:, 1], unit[:, 0]], axis=1),
            length=length,
            height=np.array([w.height for w in walls], dtype=float),
            tpm=np.array([tw.texels_per_metre for tw in scene.walls], dtype=float),
            rows=np.array([tw.texture.shape[0] for tw in scene.walls], dtype=float),
            cols=np.array([tw.texture.shape[1] for tw in scene.walls], dtype=float),
            first_item=np.array(first, dtype=int),
            n_chunks=np.array(count, dtype=int),
            floor_item=planes[0],
            ceiling_item=planes[1],
        )


def _as_texture(tex: np.ndarray, what: str) -> np.ndarray:
    tex = np.asarray(tex, dtype=np.float32)
    if tex.ndim != 2 or min(tex.shape) < 1:
        raise ValueError(f"{what}: texture must be a 2D grey array, got shape {tex.shape}")
    return tex


def _pack(items: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Pack items into columns of an atlas (greedy, shortest column first); build its pyramid."""

    def up(n: int) -> int:
        return -(-n // _ALIGN) * _ALIGN

    widths = [up(it.shape[1]) for it in items]
    col_w = max(widths)
    area = sum(up(it.shape[0]) * col_w for it in items)
    n_cols = max(1, int(np.ceil(np.sqrt(area) / col_w)))
    heights = [0] * n_cols
    origin = np.zeros((len(items), 2), dtype=float)
    for i in sorted(range(len(items)), key=lambda i: -items[i].shape[0]):
        c = int(np.argmin(heights))
        origin[i] = (c * col_w, heights[c])
        heights[c] += up(items[i].shape[0])
    shape = (max(heights), n_cols * col_w)
    if max(shape) > _MAX_ATLAS:
        raise ValueError(f"textures too large for one atlas ({shape[1]} x {shape[0]} texels)")
    atlas = np.zeros(shape, dtype=np.uint16)
    for (x0, y0), it in zip(origin.astype(int), items, strict=True):
        h, w = it.shape
        atlas[y0 : y0 + h, x0 : x0 + w] = np.round(np.clip(it, 0.0, 1.0) * _SCALE)
        # Replicate the item's last row and column into its alignment padding.
        atlas[y0 + h : y0 + up(h), x0 : x0 + w] = atlas[y0 + h - 1, x0 : x0 + w]
        atlas[y0 : y0 + up(h), x0 + w : x0 + up(w)] = atlas[y0 : y0 + up(h), x0 + w - 1 : x0 + w]
    levels = [atlas]
    for _ in range(1, _LEVELS):
        a = levels[-1]
        levels.append(cv2.resize(a, (a.shape[1] // 2, a.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return origin, levels


def check_upright(world_T_camera: np.ndarray, tol: float = 1e-5) -> np.ndarray:
    """Return the pose as a float array; raise ValueError unless the camera is upright.

    Upright means that the camera y axis (image down) is world -z: no roll, no pitch.
    """
    T = np.asarray(world_T_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"world_T_camera must be a 4x4 pose, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(R[:, 1], [0, 0, -1], atol=tol):
        raise ValueError(
            "the ray-caster needs an upright camera (y axis along world -z: zero roll and pitch); "
            f"got camera y axis {np.round(R[:, 1], 6).tolist()} in the world"
        )
    return T


def _cast_columns(at: _Atlas, c: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest wall hit of each column's floorplan ray ``c + t h`` (h: (2, W)): t, s, wall index."""
    W = h.shape[1]
    t_best = np.full(W, np.inf)
    s_best = np.zeros(W)
    idx = np.full(W, -1, dtype=int)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(len(at.p0)):
            (qx, qy), (ex, ey) = at.p0[k] - c, at.edge[k]
            den = h[0] * ey - h[1] * ex  # cross(h, e)
            t = (qx * ey - qy * ex) / den  # cross(q, e) / cross(h, e)
            s = (qx * h[1] - qy * h[0]) / den  # cross(q, h) / cross(h, e)
            ok = (t > 1e-9) & (s >= 0.0) & (s <= 1.0) & (t < t_best)
            t_best[ok], s_best[ok], idx[ok] = t[ok], s[ok], k
    return t_best, s_best, idx


def render(
    scene: Scene,
    camera: PinholeCamera,
    world_T_camera: np.ndarray,
    gain: float = 1.0,
    gradient: float | Sequence[float] = 0.0,
    antialias: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a grey image and a depth map of ``scene`` seen by an upright camera.

    Parameters
    ----------
    scene : Scene
        What to render.
    camera : PinholeCamera
        Intrinsics and image size.
    world_T_camera : np.ndarray
        4x4 camera pose (OpenCV camera axes); the camera y axis must be world -z.
    gain : float
        Brightness multiplier (lighting), applied before quantization.
    gradient : float or (float, float)
        Illumination ramp: brightness is multiplied by ``1 + gx * (u / (W-1) - 1/2) + gy *
        (v / (H-1) - 1/2)``; a single number is used for both ``gx`` and ``gy``.
    antialias : bool
        Sample the mip-map level matching each pixel's footprint (default); ``False`` samples
        the full-resolution textures only.

    Returns
    -------
    image : np.ndarray
        (H, W) uint8 grey image; 0 where nothing is hit.
    depth : np.ndarray
        (H, W) float32 depth (z along the optical axis) in metres; ``inf`` where nothing is hit.

    Raises
    ------
    ValueError
        If the camera is not upright.
    """
    T = check_upright(world_T_camera)
    at = scene.compile()
    f32 = np.float32
    W, H = camera.width, camera.height
    R, c = T[:3, :3], T[:3, 3]
    xn = (np.arange(W) - camera.cx) / camera.fx
    h = np.stack([R[0, 0] * xn + R[0, 2], R[1, 0] * xn + R[1, 2]])  # (2, W) floorplan ray per column
    dh = R[:2, 0] / camera.fx  # d h / d u
    kv = (np.arange(H) - camera.cy) / camera.fy  # (H,) drop in z per metre of depth, per row
    kv32 = kv.astype(f32)[:, None]

    mx = np.zeros((H, W), f32)  # level-0 atlas coordinates of every pixel
    my = np.zeros((H, W), f32)
    lod = np.zeros((H, W), f32)  # log2 of the pixel footprint in texels
    depth = np.full((H, W), np.inf, f32)
    valid = np.zeros((H, W), bool)

    # Floor (rows below the horizon) and ceiling (above): depth depends on the row only.
    down, up = np.flatnonzero(kv > 1e-9), np.flatnonzero(kv < -1e-9)
    planes = (
        (at.floor_item, scene.floor_texture, down, c[2]),
        (at.ceiling_item, scene.ceiling_texture, up, scene.ceiling_height - c[2]),
    )
    for item, tex, rows, rise in planes:
        if item < 0 or rise <= 0 or rows.size == 0:
            continue
        rs = slice(rows[0], rows[-1] + 1)
        tpm = scene.texels_per_metre
        tp = rise / np.abs(kv[rs])  # depth of the plane in these rows
        x0, y0 = at.origin[item] + _GUTTER - 0.5
        for m, hc, cc, size, org in ((mx, h[0], c[0], tex.shape[1], x0), (my, h[1], c[1], tex.shape[0], y0)):
            v = m[rs]
            np.multiply((tp * tpm).astype(f32)[:, None], hc.astype(f32)[None, :], out=v)
            v += f32(cc * tpm)
            v -= np.floor(v * f32(1.0 / size)) * f32(size)  # wrap (faster than np.mod)
            v += f32(org)
        fu = (tpm * tp * np.hypot(*dh)).astype(f32)[:, None]
        fv = (tpm * tp / (np.abs(kv[rs]) * camera.fy)).astype(f32)[:, None] * np.hypot(*h).astype(f32)
        lod[rs] = _lod(fu, fv)
        depth[rs] = tp.astype(f32)[:, None]
        valid[rs] = True

    # Walls: one floorplan ray per column, then the rows between the wall's bottom and top.
    t, s, wi = _cast_columns(at, c[:2], h)
    hit = wi >= 0
    if hit.any():
        wi = np.where(hit, wi, 0)
        t = np.where(hit, t, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(hit, (c[2] - at.height[wi]) / t, np.inf).astype(f32)
            hi = np.where(hit, c[2] / t, -np.inf).astype(f32)
        on_wall = (kv32 >= lo) & (kv32 <= hi)
        tpm = at.tpm[wi]
        col = np.clip(s * at.length[wi] * tpm, 0.0, at.cols[wi])
        chunk = np.minimum(col // _CHUNK, at.n_chunks[wi] - 1).astype(int)
        ox, oy = at.origin[at.first_item[wi] + chunk].T + _GUTTER - 0.5
        # texture row = (height - z) * tpm with z = c_z - t * kv
        my_wall = (t * tpm).astype(f32) * kv32 + ((at.height[wi] - c[2]) * tpm + oy).astype(f32)
        np.minimum(my_wall, (oy + at.rows[wi]).astype(f32), out=my_wall)
        n = at.normal[wi].T
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = (n[0] * dh[0] + n[1] * dh[1]) / (n[0] * h[0] + n[1] * h[1])
            dpdu = t * (dh[:, None] - h * ratio)  # floorplan step of the hit point per pixel column
        dcol = (tpm * np.abs(np.sum(at.unit[wi].T * dpdu, axis=0))).astype(f32)
        drow = (tpm * t * ratio).astype(f32) * kv32  # change of the texture row per pixel column
        fu = np.sqrt(dcol * dcol + drow * drow)
        mask = on_wall.view(np.uint8)

        def full(row: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(np.broadcast_to(row.astype(f32), (H, W)))

        mx = cv2.copyTo(full(ox + col - chunk * _CHUNK), mask, mx)
        my = cv2.copyTo(my_wall, mask, my)
        lod = cv2.copyTo(_lod(fu, (tpm * t / camera.fy).astype(f32)), mask, lod)
        depth = cv2.copyTo(full(t), mask, depth)
        valid |= on_wall

    sample = _sample(at.levels, mx, my, lod if antialias else None)
    gx, gy = (gradient, gradient) if np.isscalar(gradient) else gradient
    ramp_u = (gx * (np.arange(W) / max(W - 1, 1) - 0.5)).astype(f32)
    ramp_v = (gy * (np.arange(H) / max(H - 1, 1) - 0.5)).astype(f32)
    light = f32(gain * 255.0 / _SCALE) * (f32(1.0) + ramp_u[None, :] + ramp_v[:, None])
    image = cv2.multiply(sample, light, dtype=cv2.CV_8U)  # rounds and saturates
    np.multiply(image, valid, out=image)
    return image, depth


def _lod(fu: np.ndarray, fv: np.ndarray) -> np.ndarray:
    """Mip level from the footprints along u and v: the minor one, or half the major one."""
    lod = np.log2(np.maximum(np.maximum(np.maximum(fu, fv) * 0.5, np.minimum(fu, fv)), 1.0))
    return np.minimum(lod, _LEVELS - 1.0)


def _sample(levels: list[np.ndarray], mx: np.ndarray, my: np.ndarray, lod: np.ndarray | None) -> np.ndarray:
    """Trilinear atlas look-up at level-0 coordinates (mx, my) and levels of detail ``lod``.

    Level ``l`` gets weight ``max(0, 1 - |lod - l|)`` and is only sampled in the bounding box of
    the pixels that need it (far, high levels cover small parts of the image).
    """
    if lod is None:
        return cv2.remap(levels[0], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(
            np.float32
        )
    out = np.zeros(mx.shape, np.float32)
    row_lo, row_hi = lod.min(axis=1), lod.max(axis=1)
    col_lo, col_hi = lod.min(axis=0), lod.max(axis=0)
    for lvl in range(len(levels)):
        rows = np.flatnonzero((row_lo < lvl + 1) & (row_hi > lvl - 1))
        cols = np.flatnonzero((col_lo < lvl + 1) & (col_hi > lvl - 1))
        if rows.size == 0 or cols.size == 0:
            continue
        box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        sc = 0.5**lvl
        off = 0.5 * sc - 0.5  # level-l coordinate = (x0 + 1/2) / 2^l - 1/2
        sc, off = np.float32(sc), np.float32(off)
        bx, by = mx[box] * sc, my[box] * sc
        bx += off
        by += off
        img = cv2.remap(levels[lvl], bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        w = lod[box] - np.float32(lvl)
        np.abs(w, out=w)
        np.subtract(np.float32(1.0), w, out=w)
        np.maximum(w, 0.0, out=w)
        out[box] += w * img
    return out
