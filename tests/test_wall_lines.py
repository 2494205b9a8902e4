"""Wall-model lines: projection with clipping and occlusion, LSD segments and association."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from geometry.camera import PinholeCamera
from geometry.se3 import body_T_camera, invert, make_pose, planar_pose
from geometry.wall_lines import (
    ModelLines,
    ProjectedLines,
    associate,
    detect_segments,
    model_lines,
    project_lines,
    segment_residuals,
)
from geometry.walls import Wall, WallModel
from slam.sim.hallway import HallwayConfig, make_hallway

CAM = PinholeCamera.from_fov(320, 240, 70)


def camera_pose(x=0.0, y=0.0, yaw=0.0, height=1.2) -> np.ndarray:
    return planar_pose(x, y, yaw) @ body_T_camera(height)


def lines_of(points) -> ModelLines:
    P = np.asarray(points, dtype=float).reshape(-1, 2, 3)
    return ModelLines(P, np.array(["extra"] * len(P)), np.full(len(P), -1))


def project_points(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    cTw = invert(T)
    return CAM.project(P @ cTw[:3, :3].T + cTw[:3, 3])[0]


def point_line_distance(uv: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = (b - a) / np.linalg.norm(b - a)
    return np.abs((uv - a) @ np.array([-d[1], d[0]]))


# ------------------------------------------------------------------------------ model lines


def test_model_lines_of_a_box_and_a_door() -> None:
    pts = [(0, 0), (4, 0), (4, 3), (0, 3)]
    model = WallModel([Wall(pts[k], pts[(k + 1) % 4], 2.5) for k in range(4)])
    door = {"wall_index": 0, "along": 2.0, "width": 1.0, "height": 2.0}
    lines = model_lines(model, [door], extra_lines=[[[1, 1, 0], [1, 1, 2]]])
    kinds = list(lines.kinds)
    assert kinds.count("floor") == kinds.count("ceiling") == 4
    assert kinds.count("corner") == 4 and "wall_end" not in kinds  # closed ring: ends merged
    assert kinds.count("door") == 2 and kinds.count("door_top") == 1 and kinds.count("extra") == 1
    assert lines.points.shape == (len(kinds), 2, 3) and lines.wall_index.shape == (len(kinds),)
    assert np.allclose(lines.points[lines.kinds == "floor"][:, :, 2], 0.0)
    assert np.allclose(lines.points[lines.kinds == "ceiling"][:, :, 2], 2.5)
    assert np.allclose(lines.points[lines.kinds == "door"][:, :, 0], [[1.5, 1.5], [2.5, 2.5]])
    assert np.allclose(lines.points[lines.kinds == "door_top"], [[[1.5, 0, 2], [2.5, 0, 2]]])
    free = model_lines(WallModel([Wall((0, 0), (1, 0), 2.0)]))
    assert list(free.kinds).count("wall_end") == 2
    with pytest.raises(ValueError, match="wall_index"):
        model_lines(model, [{**door, "wall_index": 9}])
    with pytest.raises(ValueError, match="does not fit"):
        model_lines(model, [{**door, "along": 3.9}])
    with pytest.raises(ValueError, match="extra_lines"):
        model_lines(model, extra_lines=np.zeros((2, 3)))


# ------------------------------------------------------------------------------ projection


@pytest.mark.parametrize("yaw", [0.0, 0.3, -0.4])
def test_projection_of_a_visible_line_matches_camera_project(yaw: float) -> None:
    T = camera_pose(0.2, -0.1, yaw)
    P = np.array([[[4.0, -0.5, 0.3], [4.5, 0.8, 2.0]], [[5.0, 0.4, 0.0], [5.0, 0.4, 1.0]]])
    pr = project_lines(lines_of(P), CAM, T)
    assert list(pr.line_index) == [0, 1]
    assert np.allclose(pr.visible_fraction, 1.0)
    assert np.allclose(pr.endpoints, project_points(T, P.reshape(-1, 3)).reshape(2, 2, 2), atol=1e-9)
    assert np.allclose(pr.points3d, P)


def test_clipping_to_image_and_near_plane() -> None:
    T = camera_pose()  # at the origin looking along +x, camera 1.2 m high
    # A floor line running from behind the camera to far ahead, and a wide one crossing the view.
    P = np.array([[[-2.0, 0.3, 0.0], [8.0, 0.3, 0.0]], [[3.0, -20.0, 1.0], [3.0, 20.0, 1.0]]])
    pr = project_lines(lines_of(P), CAM, T)
    assert list(pr.line_index) == [0, 1]
    uv = pr.endpoints
    assert CAM.contains(uv.reshape(-1, 2), margin=-1e-6).all()
    # The clipped pieces stay on the projections of the full lines.
    for k in range(2):
        far = project_points(T, np.array([P[k, 0] + 0.5 * (P[k, 1] - P[k, 0]), P[k, 1]]))  # in front
        assert point_line_distance(uv[k], far[0], far[1]).max() < 1e-6
    # The floor line leaves through the bottom border, the cross line through both sides.
    assert max(uv[0, :, 1]) == pytest.approx(CAM.height - 1)
    assert sorted(uv[1, :, 0]) == pytest.approx([0.0, CAM.width - 1])
    assert 0 < pr.visible_fraction[0] < 1 and 0 < pr.visible_fraction[1] < 0.2
    assert len(project_lines(lines_of(P), CAM, camera_pose(yaw=np.pi))) == 0  # all behind the camera


def test_occlusion_hides_a_line_behind_a_wall() -> None:
    T = camera_pose()
    screen = WallModel([Wall((3.0, -0.5), (3.0, 0.5), 2.6, "screen")])
    behind = [[6.0, 0.0, 0.2], [6.0, 0.0, 1.8]]  # vertical line straight ahead, behind the screen
    beside = [[6.0, 3.0, 0.2], [6.0, 3.0, 1.8]]  # in view, past the screen's end
    across = [[6.0, -3.0, 1.0], [6.0, 3.0, 1.0]]  # horizontal, its middle hidden
    pr = project_lines(lines_of([behind, beside, across]), CAM, T, walls=screen)
    assert 0 not in pr.line_index and 1 in pr.line_index
    pieces = np.flatnonzero(pr.line_index == 2)
    assert len(pieces) == 2  # left and right of the screen
    # The screen spans y in [-1, 1] at x = 6 seen from the origin: that much of 6 m is hidden.
    assert pr.visible_fraction[pieces].sum() == pytest.approx(4.0 / 6.0, abs=0.02)
    assert np.sort(np.abs(pr.points3d[pieces][:, :, 1]), axis=None)[:2] == pytest.approx([1.0, 1.0], abs=0.05)
    # Without walls nothing is hidden; lines on the screen itself are not hidden by it.
    assert sorted(project_lines(lines_of([behind, beside]), CAM, T).line_index) == [0, 1]
    own = model_lines(screen)
    assert len(project_lines(own, CAM, T, walls=screen)) == len(own)


def test_bad_input_raises_value_error_naming_the_problem() -> None:
    lines = lines_of([[[4.0, 0.0, 0.0], [4.0, 0.0, 1.0]]])
    T = camera_pose()
    bad = T.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        project_lines(lines, CAM, bad)
    with pytest.raises(ValueError, match="4x4"):
        project_lines(lines, CAM, T[:3])
    with pytest.raises(ValueError, match="rigid"):
        project_lines(lines, CAM, 2.0 * T)
    with pytest.raises(ValueError, match=r"\(n, 2, 3\)"):
        project_lines(ModelLines(np.zeros((2, 3)), np.array(["x"]), np.zeros(1, int)), CAM, T)
    with pytest.raises(ValueError, match="non-finite"):
        project_lines(lines_of([[[4.0, 0.0, np.inf], [4.0, 0.0, 1.0]]]), CAM, T)
    with pytest.raises(ValueError, match="uint8"):
        detect_segments(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        detect_segments(np.zeros((10, 10)))
    pr = project_lines(lines, CAM, T)
    with pytest.raises(ValueError, match=r"\(m, 2, 2\)"):
        associate(pr, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        associate(pr, np.full((1, 2, 2), np.nan))
    with pytest.raises(ValueError, match="max_distance_px"):
        associate(pr, np.zeros((1, 2, 2)), max_distance_px=0.0)


# ------------------------------------------------------------------------------ segments, association


def test_detect_segments_finds_the_edges_of_a_rectangle() -> None:
    img = np.full((120, 160), 60, np.uint8)
    img[30:90, 40:120] = 200  # edges at u = 39.5, 119.5 and v = 29.5, 89.5
    seg = detect_segments(img)
    assert seg.ndim == 3 and seg.shape[1:] == (2, 2) and len(seg) >= 4
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    assert length.min() >= 15.0
    vertical = seg[np.abs(seg[:, 1, 0] - seg[:, 0, 0]) < 1]
    assert np.sort(vertical[:, :, 0].mean(1)) == pytest.approx([39.5, 119.5], abs=0.6)
    assert len(detect_segments(np.zeros((50, 50), np.uint8))) == 0


def test_associate_gates_and_is_one_to_one() -> None:
    pr = ProjectedLines(
        endpoints=np.array([[[0.0, 0.0], [100.0, 0.0]], [[0.0, 50.0], [100.0, 50.0]]]),
        line_index=np.array([3, 7]),
        visible_fraction=np.ones(2),
        points3d=np.zeros((2, 2, 3)),
    )
    seg = np.array(
        [
            [[10.0, 1.0], [90.0, 1.0]],  # line 3, 1 px
            [[10.0, 0.5], [60.0, 0.5]],  # line 3, better: wins
            [[10.0, 53.0], [90.0, 53.0]],  # line 7, 3 px
            [[10.0, 0.0], [10.0, 40.0]],  # perpendicular
            [[150.0, 50.0], [250.0, 50.0]],  # on line 7's infinite line, no overlap
        ]
    )
    got = associate(pr, seg, max_angle_deg=3.0, max_distance_px=4.0)
    assert [(a.line, a.segment) for a in got] == [(3, 1), (7, 2)]
    assert [a.residual for a in got] == pytest.approx([0.5, 3.0])
    assert [a.line for a in associate(pr, seg, max_distance_px=2.0)] == [3]
    again = segment_residuals(pr, seg, [(3, 0, 0.0), (7, 2, 0.0), (5, 0, 0.0)])  # line 5 not visible
    assert again[:2] == pytest.approx([1.0, 3.0]) and np.isnan(again[2])
    assert associate(pr, np.zeros((0, 2, 2))) == []


@pytest.fixture(scope="module")
def hallway():
    seq = make_hallway(HallwayConfig(size="small", resolution=(320, 240)))
    frames = list(itertools.islice(iter(seq), 0, 41, 20))  # frames 0, 20, 40
    return seq, frames, model_lines(seq.wall_model, seq.metadata["doors"])


def test_hallway_segments_fit_the_true_pose_and_not_a_shifted_one(hallway) -> None:
    seq, frames, lines = hallway
    true_res, moved_res, n_true, n_moved = [], [], 0, 0
    for frame in frames:
        seg = detect_segments(frame.image)
        proj = project_lines(lines, seq.camera, frame.gt_pose, seq.wall_model)
        matches = associate(proj, seg, max_angle_deg=3.0, max_distance_px=4.0)
        assert len(matches) >= 6
        true_res += [m.residual for m in matches]
        n_true += len(matches)
        for shift in ([0.3, 0, 0], [0, 0.3, 0]):  # 0.3 m sideways, 0.3 m down (camera axes)
            moved = frame.gt_pose @ make_pose(np.eye(3), shift)
            proj_m = project_lines(lines, seq.camera, moved, seq.wall_model)
            r = segment_residuals(proj_m, seg, matches)  # the true matches, seen from the wrong pose
            moved_res += list(r[np.isfinite(r)])
            n_moved += len(associate(proj_m, seg, max_angle_deg=3.0, max_distance_px=4.0))
    # Measured on frames 0, 20, 40 (36 matches): median 0.32 px, 90th percentile 0.79 px with the
    # true pose (0.21 / 0.61 px over every 10th frame of both laps); the same matches from the
    # shifted poses: median 15.3 px (sideways) and 9.8 px (down); 30 instead of 72 lines match.
    assert np.median(true_res) < 0.6
    assert np.percentile(true_res, 90) < 1.5
    assert np.median(moved_res) > 5 * np.median(true_res) and np.median(moved_res) > 3.0
    assert n_moved < 0.8 * 2 * n_true


def test_hallway_visibility_agrees_with_the_ray_caster(hallway) -> None:
    """A sample of a model line is visible iff the rendered depth around its pixel reaches its depth."""
    seq, frames, lines = hallway
    cam = seq.camera
    agree, total, hidden = 0, 0, 0
    for frame in frames:
        cTw = invert(frame.gt_pose)
        every = project_lines(lines, seq.camera, frame.gt_pose)  # no occlusion
        seen = project_lines(lines, seq.camera, frame.gt_pose, seq.wall_model)
        for k, i in enumerate(every.line_index):
            P = lines.points[i]
            d = P[1] - P[0]
            t = np.linspace(*((every.points3d[k] - P[0]) @ d / (d @ d)), 40)[1:-1]
            uv, z = cam.project((P[0] + t[:, None] * d) @ cTw[:3, :3].T + cTw[:3, 3])
            pieces = [(seen.points3d[j] - P[0]) @ d / (d @ d) for j in np.flatnonzero(seen.line_index == i)]
            for tk, (u, v), zk in zip(t, np.round(uv).astype(int), z, strict=True):
                if not (1 <= u < cam.width - 1 and 1 <= v < cam.height - 1):
                    continue
                truth = frame.depth[v - 1 : v + 2, u - 1 : u + 2].max() >= 0.97 * zk
                predicted = any(min(a, b) <= tk <= max(a, b) for a, b in pieces)
                agree += truth == predicted
                total += 1
                hidden += not truth
    # Measured: 99.7 % agreement over every 5th frame of 300; disagreements sit at occlusion
    # boundaries (located to half a sample, 1.5 px, and the depth test looks 1 px around).
    assert hidden > 0.05 * total
    assert agree > 0.98 * total, (agree, total, hidden)


def test_the_shipped_floorplan_gives_the_hallways_model_lines(tmp_path):
    """data/hallway_small_floorplan.json: walls and doors of the small hallway, as a user writes one."""
    from pathlib import Path

    from geometry.walls import WallModel
    from slam.sim.hallway import HallwayConfig, hallway_layout

    shipped = WallModel.load(Path(__file__).resolve().parents[1] / "data" / "hallway_small_floorplan.json")
    model, doors, _ = hallway_layout(HallwayConfig(size="small"))
    a, b = model_lines(shipped, shipped.doors), model_lines(model, doors)
    assert len(shipped.doors) == len(doors) == 10 and np.allclose(a.points, b.points)
    shipped.save(tmp_path / "again.json")
    assert WallModel.load(tmp_path / "again.json") == shipped
    bad = tmp_path / "bad.json"
    bad.write_text('{"walls": [{"start": [0, 0], "end": [1, 0], "height": 2}], "doors": [{"wall_index": 3}]}')
    with pytest.raises(ValueError, match=r"bad.json: door 0: expected wall_index, along, width and height"):
        WallModel.load(bad)
