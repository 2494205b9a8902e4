"""The ray-caster puts walls, floor and ceiling where projection says they are."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.camera import PinholeCamera
from geometry.raycast import Scene, TexturedWall, check_upright, render
from geometry.se3 import body_T_camera, invert, make_pose, planar_pose, rot_z
from geometry.walls import Wall

TPM = 100.0


def marked_wall(start=(4.0, -3.0), end=(4.0, 3.0), height=2.5, mark=(300, 120)) -> TexturedWall:
    """A dark wall with one bright 4x4-texel square whose top-left texel is ``mark`` (col, row)."""
    wall = Wall(start, end, height, "marked")
    tex = np.full((round(height * TPM), round(wall.length * TPM)), 0.2, np.float32)
    c, r = mark
    tex[r : r + 4, c : c + 4] = 1.0
    return TexturedWall(wall, tex, TPM)


def mark_point(tw: TexturedWall, mark=(300, 120)) -> np.ndarray:
    """World point at the centre of the mark (texel i spans [i, i+1) / tpm)."""
    along, down = (mark[0] + 2.0) / TPM, (mark[1] + 2.0) / TPM
    xy = np.array(tw.wall.start) + along * tw.wall.direction
    return np.array([xy[0], xy[1], tw.wall.height - down])


def camera_pose(x=0.0, y=0.0, yaw=0.0, height=1.2) -> np.ndarray:
    return planar_pose(x, y, yaw) @ body_T_camera(height)


def to_camera(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return (invert(T) @ np.append(p, 1.0))[:3]


def interp_depth(depth: np.ndarray, uv: np.ndarray) -> float:
    """Depth at a sub-pixel position, interpolating inverse depth (affine on a plane)."""
    u0, v0 = int(np.floor(uv[0])), int(np.floor(uv[1]))
    a, b = uv[0] - u0, uv[1] - v0
    inv = 1.0 / depth[v0 : v0 + 2, u0 : u0 + 2].astype(float)
    top = inv[0, 0] * (1 - a) + inv[0, 1] * a
    bottom = inv[1, 0] * (1 - a) + inv[1, 1] * a
    return 1.0 / (top * (1 - b) + bottom * b)


@pytest.mark.parametrize("yaw", [0.0, 0.35, -0.5])
def test_wall_depth_matches_projection(yaw: float) -> None:
    cam = PinholeCamera.from_fov(320, 240, 70)
    tw = marked_wall()
    scene = Scene([tw])
    T = camera_pose(0.3, 0.2, yaw)
    _, depth = render(scene, cam, T)
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = np.array([4.0, rng.uniform(-3, 3), rng.uniform(0.05, 2.45)])
        uv, z = cam.project(to_camera(T, p)[None])
        if not cam.contains(uv, margin=2)[0]:
            continue
        assert interp_depth(depth, uv[0]) == pytest.approx(z[0], rel=1e-3)


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (1.0, 0.5, 0.3), (2.5, -0.4, 0.15), (3.2, 0.9, -0.6)])
def test_mark_appears_at_projected_pixel(pose: tuple[float, float, float]) -> None:
    cam = PinholeCamera.from_fov(640, 480, 60)
    tw = marked_wall()
    T = camera_pose(*pose)
    image, depth = render(Scene([tw]), cam, T)
    uv, z = cam.project(to_camera(T, mark_point(tw))[None])
    assert cam.contains(uv, margin=10)[0]
    u, v = np.round(uv[0]).astype(int)
    win = image[v - 8 : v + 9, u - 8 : u + 9].astype(float)
    w = np.clip(win - np.median(image[depth < np.inf]), 0, None)
    assert w.max() > 100, "the mark is not near its projection"
    vv, uu = np.mgrid[v - 8 : v + 9, u - 8 : u + 9]
    centroid = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
    assert np.linalg.norm(centroid - uv[0]) < 1.0
    assert depth[v, u] == pytest.approx(z[0], rel=0.02)


def test_walls_are_seen_from_both_sides() -> None:
    cam = PinholeCamera.from_fov(160, 120, 60)
    scene = Scene([marked_wall()])
    _, front = render(scene, cam, camera_pose(0.0, 0.0, 0.0))
    _, back = render(scene, cam, camera_pose(8.0, 0.0, np.pi))
    assert np.allclose(front[60, 80], 4.0, rtol=1e-4)
    assert np.allclose(back[60, 80], 4.0, rtol=1e-4)


def test_nearest_wall_occludes() -> None:
    cam = PinholeCamera.from_fov(160, 120, 60)
    far = marked_wall((6.0, -10.0), (6.0, 10.0))
    near = marked_wall((3.0, -0.5), (3.0, 0.5))
    _, depth = render(Scene([far, near]), cam, camera_pose())
    assert depth[60, 80] == pytest.approx(3.0, rel=1e-4)
    assert depth[60, 5] == pytest.approx(6.0, rel=1e-4)


def test_floor_and_ceiling_depth() -> None:
    cam = PinholeCamera.from_fov(320, 240, 70)
    floor = np.random.default_rng(1).uniform(0.3, 0.7, (64, 64)).astype(np.float32)
    scene = Scene([], floor, floor, 50.0, ceiling_height=2.6)
    height = 1.2
    T = camera_pose(0.5, -0.2, 0.4, height)
    image, depth = render(scene, cam, T)
    v = np.arange(cam.height)
    below, above = v > cam.cy + 1, v < cam.cy - 1
    expect_floor = height * cam.fy / (v[below] - cam.cy)
    expect_ceiling = (2.6 - height) * cam.fy / (cam.cy - v[above])
    assert np.allclose(depth[below], expect_floor[:, None], rtol=1e-5)
    assert np.allclose(depth[above], expect_ceiling[:, None], rtol=1e-5)
    # A floor point projects to where the floor is rendered at its depth.
    p = (T @ np.array([0.3, 0.0, 3.0, 1.0]))[:3]
    p[2] = 0.0
    uv, z = cam.project(to_camera(T, p)[None])
    assert uv[0, 1] > cam.cy
    assert interp_depth(depth, uv[0]) == pytest.approx(z[0], rel=1e-3)
    assert image[below].min() > 0


def test_floor_below_horizon_and_wall_above() -> None:
    cam = PinholeCamera.from_fov(320, 240, 70)
    floor = np.full((32, 32), 0.5, np.float32)
    scene = Scene([marked_wall((5.0, -10.0), (5.0, 10.0))], floor, None, 100.0)
    _, depth = render(scene, cam, camera_pose())
    col = depth[:, 160]
    # The wall (depth 5) covers rows from its top to its foot; the floor is nearer below that.
    foot = cam.cy + 1.2 * cam.fy / 5.0
    top = cam.cy - (2.5 - 1.2) * cam.fy / 5.0
    rows = np.arange(cam.height)
    on_wall = (rows > top + 1) & (rows < foot - 1)
    assert np.allclose(col[on_wall], 5.0, rtol=1e-5)
    assert np.all(col[rows > foot + 1] < 5.0)
    assert np.all(np.isinf(col[rows < top - 1]))  # no ceiling in this scene


def test_nothing_hit_is_black_and_infinite() -> None:
    cam = PinholeCamera.from_fov(64, 48, 60)
    image, depth = render(Scene([marked_wall()]), cam, camera_pose(yaw=np.pi))
    assert np.all(np.isinf(depth)) and np.all(image == 0)


def test_gain_and_gradient() -> None:
    cam = PinholeCamera.from_fov(160, 120, 60)
    scene = Scene([TexturedWall(Wall((3, -5), (3, 5), 3.0), np.full((300, 1000), 0.5, np.float32), TPM)])
    T = camera_pose(height=1.5)
    base, _ = render(scene, cam, T)
    dim, _ = render(scene, cam, T, gain=0.5)
    ramp, _ = render(scene, cam, T, gradient=(0.2, 0.0))
    assert abs(int(base[60, 80]) - 128) <= 1
    assert abs(int(dim[60, 80]) - 64) <= 1
    assert ramp[60, 150] > base[60, 150] > ramp[60, 10]


def test_non_upright_camera_raises() -> None:
    cam = PinholeCamera.from_fov(64, 48, 60)
    scene = Scene([marked_wall()])
    T = camera_pose()
    c, s = np.cos(0.1), np.sin(0.1)
    pitch = make_pose(np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), [0, 0, 0])
    with pytest.raises(ValueError, match="upright"):
        render(scene, cam, T @ pitch)
    with pytest.raises(ValueError, match="upright"):
        render(scene, cam, T @ make_pose(rot_z(0.05), [0, 0, 0]))  # roll about the optical axis
    with pytest.raises(ValueError):
        check_upright(np.eye(3))
    assert check_upright(T).shape == (4, 4)


def test_antialiasing_keeps_mean_brightness() -> None:
    cam = PinholeCamera.from_fov(160, 120, 60)
    tex = np.random.default_rng(2).uniform(0.0, 1.0, (250, 2000)).astype(np.float32)
    scene = Scene([TexturedWall(Wall((-1, -1), (19, -1), 2.5), tex, TPM)])
    T = camera_pose(0.0, 0.0, -0.6)
    smooth, depth = render(scene, cam, T)
    sharp, _ = render(scene, cam, T, antialias=False)
    far = np.isfinite(depth) & (depth > 8.0)
    assert far.sum() > 50
    assert abs(smooth[far].mean() - 127.5) < 10
    assert smooth[far].std() < 0.5 * sharp[far].std()


def test_long_walls_are_chunked_consistently() -> None:
    cam = PinholeCamera.from_fov(320, 240, 70)
    wall = Wall((-2.0, 2.0), (60.0, 2.0), 2.5)
    cols = round(wall.length * TPM)
    tex = np.tile((np.arange(cols) % 200 < 100).astype(np.float32)[None, :], (250, 1))
    image, _ = render(Scene([TexturedWall(wall, tex, TPM)]), cam, camera_pose(17.3, 0.0, np.pi / 2))
    # Looking straight at the wall from 2 m: 1 m stripes (dark/bright) with sharp, straight edges.
    row = image[120, 20:300].astype(int)
    assert row.min() < 20 and row.max() > 235
    assert np.array_equal(image[60, 20:300] > 128, row > 128)
