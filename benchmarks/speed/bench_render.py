"""Speed of the column ray-caster ``geometry.raycast.render`` against a per-pixel numpy ray-caster.

Scene: the default rendered hallway (``build_hallway_scene(HallwayConfig())``), poses and lighting
of frames spread evenly over its trajectory, camera as in ``make_hallway``.  The baseline, written
here, is the straightforward renderer: every pixel's ray is intersected with every wall plane
(and the floor and ceiling), the nearest hit wins, and the texture is sampled by nearest
neighbour.  Both renderers see the same poses in the same run; the depth maps are compared on
the pixels where the baseline hits a wall, so that the baseline is known to do the same work.

    python benchmarks/speed/bench_render.py [--frames 40] [--repeats 3] [--resolutions 320x240 640x480]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _common.py, from any directory

import numpy as np
from _common import environment, median, table

from geometry.camera import PinholeCamera
from geometry.raycast import Scene, render
from slam.sim.hallway import HallwayConfig, build_hallway_scene, hallway_trajectory, make_hallway

FLOOR, CEILING, NOTHING = -2, -3, -1


def baseline_render(
    scene: Scene,
    camera: PinholeCamera,
    world_T_camera: np.ndarray,
    gain: float,
    gradient: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel ray casting: image (uint8), depth (float32, inf = nothing) and what each pixel hit.

    ``label`` is the wall index, or FLOOR, CEILING, NOTHING.  Depth is z along the optical axis;
    the ray of pixel (u, v) is ``c + t R ((u - cx) / fx, (v - cy) / fy, 1)`` so ``t`` is the depth.
    """
    W, H = camera.width, camera.height
    R, c = world_T_camera[:3, :3], world_T_camera[:3, 3]
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    d = rays_cam @ R.T  # (H, W, 3) world directions, unit z-component in the camera frame
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]

    depth = np.full((H, W), np.inf)
    label = np.full((H, W), NOTHING, dtype=int)
    tex_row = np.zeros((H, W), dtype=int)
    tex_col = np.zeros((H, W), dtype=int)

    with np.errstate(divide="ignore", invalid="ignore"):
        for k, tw in enumerate(scene.walls):
            w = tw.wall
            p0, p1 = np.asarray(w.start, float), np.asarray(w.end, float)
            length = float(np.linalg.norm(p1 - p0))
            unit = (p1 - p0) / length
            normal = np.array([-unit[1], unit[0]])
            t = (normal @ (p0 - c[:2])) / (normal[0] * dx + normal[1] * dy)
            hx, hy, hz = c[0] + t * dx, c[1] + t * dy, c[2] + t * dz
            s = (hx - p0[0]) * unit[0] + (hy - p0[1]) * unit[1]  # metres along the wall
            hit = (t > 1e-9) & (s >= 0) & (s <= length) & (hz >= 0) & (hz <= w.height) & (t < depth)
            depth[hit] = t[hit]
            label[hit] = k
            rows, cols = tw.texture.shape
            tex_col[hit] = np.clip(np.floor(s[hit] * tw.texels_per_metre), 0, cols - 1)
            tex_row[hit] = np.clip(np.floor((w.height - hz[hit]) * tw.texels_per_metre), 0, rows - 1)
        for kind, tex, height in ((FLOOR, scene.floor_texture, 0.0), (CEILING, scene.ceiling_texture, None)):
            if tex is None:
                continue
            z = scene.ceiling_height if height is None else height
            t = (z - c[2]) / dz
            hit = (t > 1e-9) & (t < depth)
            depth[hit] = t[hit]
            label[hit] = kind
            tpm = scene.texels_per_metre
            tex_col[hit] = np.floor((c[0] + t[hit] * dx[hit]) * tpm).astype(int) % tex.shape[1]
            tex_row[hit] = np.floor((c[1] + t[hit] * dy[hit]) * tpm).astype(int) % tex.shape[0]

    grey = np.zeros((H, W))
    for k, tw in enumerate(scene.walls):
        m = label == k
        grey[m] = tw.texture[tex_row[m], tex_col[m]]
    for kind, tex in ((FLOOR, scene.floor_texture), (CEILING, scene.ceiling_texture)):
        m = label == kind
        if tex is not None and m.any():
            grey[m] = tex[tex_row[m], tex_col[m]]
    gx, gy = gradient
    ramp = (
        1.0
        + gx * (np.arange(W) / max(W - 1, 1) - 0.5)[None, :]
        + gy * (np.arange(H) / max(H - 1, 1) - 0.5)[:, None]
    )
    image = np.clip(np.round(grey * gain * 255.0 * ramp), 0, 255).astype(np.uint8)
    image[label == NOTHING] = 0
    return image, depth.astype(np.float32), label


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=40, help="poses spread evenly over the trajectory")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes over the poses (median reported)")
    ap.add_argument("--resolutions", nargs="+", default=["320x240", "640x480"], help="WIDTHxHEIGHT ...")
    args = ap.parse_args()

    print(environment())
    config = HallwayConfig()
    t0 = time.perf_counter()
    hallway = build_hallway_scene(config)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    hallway.scene.compile()
    t_compile = time.perf_counter() - t0
    traj = hallway_trajectory(config)
    idx = np.linspace(0, len(traj.gt_poses) - 1, args.frames).round().astype(int)
    poses = [(traj.gt_poses[i], float(traj.gain[i]), tuple(map(float, traj.gradient[i]))) for i in idx]
    print(
        f"scene: {len(hallway.scene.walls)} walls, textures built in {t_build:.2f} s, atlas compiled in "
        f"{t_compile:.2f} s (both once, not in the figures below); {len(poses)} poses of "
        f"{len(traj.gt_poses)}, {args.repeats} repeats\n"
    )

    rows, checks = [], []
    for res in args.resolutions:
        w, h = (int(x) for x in res.lower().split("x"))
        camera = make_hallway(HallwayConfig(resolution=(w, h))).camera
        scene = hallway.scene

        def run_render(camera=camera, scene=scene) -> list:
            return [render(scene, camera, T, g, grad) for T, g, grad in poses]

        def run_baseline(camera=camera, scene=scene) -> list:
            return [baseline_render(scene, camera, T, g, grad) for T, g, grad in poses]

        run_render()  # warm-up (caches, first-call costs)
        t_render, t_base = [], []
        for _ in range(args.repeats):  # interleaved, so that a disturbance hits both
            t0 = time.perf_counter()
            out_r = run_render()
            t_render.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            out_b = run_baseline()
            t_base.append(time.perf_counter() - t0)
        ms_r = 1e3 * median(t_render) / len(poses)
        ms_b = 1e3 * median(t_base) / len(poses)
        rows.append([f"{w}x{h}", ms_b, ms_r, ms_b / ms_r])

        # Same depth? On the pixels where the baseline sees a wall (and everywhere something is hit).
        wall_diff, any_diff, n_wall, n_off, img_diff, hit_agree = 0.0, 0.0, 0, 0, [], []
        for (img_r, dep_r), (img_b, dep_b, label) in zip(out_r, out_b, strict=True):
            wall = label >= 0
            diff = np.abs(dep_r[wall].astype(float) - dep_b[wall].astype(float))
            wall_diff = max(wall_diff, float(diff.max(initial=0.0)))
            n_wall += int(wall.sum())
            n_off += int((diff > 1e-3).sum())
            both = np.isfinite(dep_r) & np.isfinite(dep_b)
            any_diff = max(any_diff, float(np.abs(dep_r[both] - dep_b[both]).max(initial=0.0)))
            hit_agree.append(float(np.mean(np.isfinite(dep_r) == np.isfinite(dep_b))))
            img_diff.append(float(np.mean(np.abs(img_r.astype(float) - img_b.astype(float)))))
        checks.append(
            [
                f"{w}x{h}",
                f"{wall_diff:.1e}",
                f"{n_off} of {n_wall}",
                f"{any_diff:.1e}",
                f"{min(hit_agree):.4f}",
                float(np.mean(img_diff)),
            ]
        )

    print("Time per frame (median of repeats):")
    print(table(["resolution", "baseline per-pixel ms/frame", "render ms/frame", "speed-up"], rows))
    print("\nSame output? (image: render samples bilinear + mip-map, the baseline the nearest texel)")
    print(
        table(
            [
                "resolution",
                "max abs depth diff, wall px (m)",
                "wall px off by > 1 mm",
                "max abs depth diff, all hit px (m)",
                "hit/miss agreement (worst frame)",
                "mean abs image diff (grey levels)",
            ],
            checks,
        )
    )


if __name__ == "__main__":
    main()
