"""``slam inspect map.db --report DIR``: one HTML page with PNG figures of a map.

The page (``DIR/index.html``) holds the text summary and: the top view (walls, ground truth,
odometry before and optimized trajectory after, loop edges accepted in green and rejected in
orange), the loop hypotheses by verdict, the residuals (chi-square) of the factors per type, and a
gallery of landmark patches per place.  Every figure is a PNG next to the page; nothing is
fetched from the network.
"""

from __future__ import annotations

import html
import re
from collections import Counter
from pathlib import Path

import numpy as np

from slam.map.report import plot_top_view, text_summary
from slam.map.store import MapData


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_verdicts(data: MapData, out: Path) -> Path:
    """Loop hypotheses per verdict: kept in the graph, dropped by the gate, rejected by reason."""
    plt = _figure()
    kept = data.loops_in_graph or [False] * len(data.hypotheses)
    counts: Counter = Counter()
    for h, k in zip(data.hypotheses, kept, strict=True):
        if k:
            counts["accepted (in the graph)"] += 1
        elif h.accepted:
            counts["dropped by the outlier gate"] += 1
        else:
            counts["rejected: " + re.sub(r"\d+(\.\d+)?", "N", h.reason)[:60]] += 1
    fig, ax = plt.subplots(figsize=(9, 0.45 * max(len(counts), 2) + 1.2), dpi=100)
    labels = list(counts)
    colours = ["tab:green" if lab.startswith("accepted") else "tab:orange" for lab in labels]
    ax.barh(range(len(labels)), [counts[lab] for lab in labels], color=colours)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("loop hypotheses")
    ax.set_title(f"{len(data.hypotheses)} loop hypotheses by verdict" if labels else "no loop hypotheses")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_residuals(data: MapData, out: Path) -> Path:
    """Chi-square of each factor after optimization, per factor type (log scale)."""
    plt = _figure()
    kinds = sorted({f.kind for f in data.factors})
    values = [[f.chi2 for f in data.factors if f.kind == k and np.isfinite(f.chi2)] for k in kinds]
    for kind, stored in (("wall_line", data.wall_line_factors), ("wall_plane", data.wall_plane_factors)):
        if stored:
            kinds.append(kind)
            values.append([f.chi2 for f in stored if np.isfinite(f.chi2)])
    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
    shown = [(k, v) for k, v in zip(kinds, values, strict=True) if v]
    if shown:
        ax.boxplot([np.maximum(v, 1e-12) for _, v in shown], showfliers=True)
        ax.set_xticks(range(1, len(shown) + 1), [f"{k} ({len(v)})" for k, v in shown])
        ax.set_yscale("log")
        ax.set_ylabel("chi-square after optimization")
    else:
        ax.text(0.5, 0.5, "no factor residuals stored", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
    ax.set_title("residuals per factor type")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_patch_gallery(data: MapData, out: Path, places: int = 10, per_place: int = 8) -> Path:
    """The landmarks' normalized patches, one row per place (the places with most landmarks)."""
    plt = _figure()
    by_place: dict[str, list] = {}
    for lm in data.landmarks:
        by_place.setdefault(lm.place or "?", []).append(lm)
    rows = sorted(by_place.items(), key=lambda kv: -len(kv[1]))[:places]
    if len(rows) == 1:  # no place labels: the landmarks in the order they were learned, a row each
        name, lms = rows[0]
        label = "no place labels" if name in ("", "?") else name
        rows = [(f"{label}: landmarks {i}-{i + per_place - 1}", lms[i : i + per_place])
                for i in range(0, min(len(lms), places * per_place), per_place)]  # fmt: skip
    fig, axes = plt.subplots(
        max(len(rows), 1),
        per_place,
        figsize=(per_place * 1.0, max(len(rows), 1) * 1.15),
        dpi=100,
        squeeze=False,
    )
    for ax in axes.ravel():
        ax.set_axis_off()
    for r, (place, lms) in enumerate(rows):
        for c, lm in enumerate(lms[:per_place]):
            ax = axes[r, c]
            ax.imshow(lm.patch.pixels, cmap="gray")
            # red frame: distinctive; orange: has a look-alike elsewhere
            ax.set_axis_on()
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_color("tab:red" if lm.distinctive else "tab:orange")
                spine.set_linewidth(2)
        axes[r, 0].set_title(place if ":" in place else f"{place} ({len(lms)})", fontsize=7, loc="left")
    if rows:
        fig.tight_layout()
    else:
        axes[0, 0].text(0.0, 0.5, "no landmarks in this map", fontsize=9)
    fig.savefig(out)
    plt.close(fig)
    return out


FIGURES = {
    "top_view.png": (
        "Top view",
        "Walls (grey), ground truth (black), odometry before optimization (red, dashed), the optimized "
        "trajectory (blue), accepted loop closures (green) and verified but rejected ones (orange).",
    ),
    "map_3d.png": (
        "3D map",
        "Rendered headless by Open3D: walls as translucent grey quads, the optimized trajectory (blue), "
        "ground truth (black), accepted loop closures (green) and each landmark's patch as a textured "
        "quad where it was triangulated, facing the keyframe that learned it (red frame: distinctive, "
        "orange: a look-alike exists elsewhere).",
    ),
    "verdicts.png": (
        "Loop hypotheses by verdict",
        "Accepted closures are in the graph; the others were dropped by the outlier gate or rejected "
        "for the reason given (numbers replaced by N).",
    ),
    "pr_curve.png": (
        "Loop hypotheses: precision and recall",
        "Each hypothesis scored by its PnP inliers and judged against ground truth (true when its two "
        "keyframes are within 0.5 m and 30 deg); the curve sweeps the inlier threshold, the green dot is "
        "the closures the run kept. Recall counts the true hypotheses the run proposed, not every revisit.",
    ),
    "residuals.png": (
        "Residuals per factor type",
        "Chi-square of each factor at the optimum; a loop closure far above the others is a suspect.",
    ),
    "patches.png": (
        "Landmark patches per place",
        "The normalized 60x60 patches the location database learned, one row per place; red frame: "
        "distinctive, orange: a look-alike exists elsewhere.",
    ),
}

# Marks the page once every image has loaded or failed: data-images="loaded/total" and
# data-errors (script and resource errors) on <body>, and a visible warning for any broken image
# (a report copied without its PNGs says so).
_IMAGE_CHECK = """<script>
var reportErrors = 0;  // script errors and resources that failed (capture: img errors do not bubble)
window.addEventListener("error", function () { reportErrors += 1; }, true);
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var broken = images.filter(function (im) { return !(im.complete && im.naturalWidth > 0); });
  document.body.setAttribute("data-images", (images.length - broken.length) + "/" + images.length);
  document.body.setAttribute("data-errors", String(reportErrors));
  if (broken.length) {
    var p = document.createElement("p");
    p.className = "warning";
    p.textContent = broken.length + " image(s) could not be loaded: " +
      broken.map(function (im) { return im.getAttribute("src"); }).join(", ");
    document.body.insertBefore(p, document.body.firstChild);
  }
});
</script>"""


def write_report(
    data: MapData, directory: str | Path, map_path: str | Path = "", render_3d: bool = True
) -> Path:
    """Write ``DIR/index.html`` and its PNG figures; returns the page's path.

    The 3D view is rendered by Open3D in a child process from ``map_path``
    (:func:`render_map_3d_isolated`); when that cannot work (no map file, no offscreen renderer,
    or ``render_3d`` false) it is a matplotlib plot instead and the page says why.  The PR curve
    is there only when the map has ground truth.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    plot_top_view(data, directory / "top_view.png")
    notes: dict[str, str] = {}
    why = "not requested"
    if render_3d and map_path and Path(map_path).is_file():
        why = render_map_3d_isolated(map_path, directory / "map_3d.png")
    elif render_3d:
        why = "no map file to render from"
    if why is not None:
        plot_map_3d(data, directory / "map_3d.png")
        notes["map_3d.png"] = f"Drawn by matplotlib ({why}): walls as outlines, landmarks as points."
    plot_verdicts(data, directory / "verdicts.png")
    if plot_pr_curve(data, directory / "pr_curve.png") is None:
        (directory / "pr_curve.png").unlink(missing_ok=True)  # a stale curve of an earlier report
        notes["pr_curve.png"] = (
            "No PR curve: the map has no ground truth at every keyframe, or no hypotheses."
        )
    plot_residuals(data, directory / "residuals.png")
    plot_patch_gallery(data, directory / "patches.png")
    sections = []
    for name, (title, caption) in FIGURES.items():
        note = notes.get(name)
        body = f'<img src="{name}" alt="{html.escape(title)}">' if (directory / name).is_file() else ""
        if note and not body:
            caption = note
        elif note:
            caption = f"{caption} {note}"
        sections.append(
            f"<section><h2>{html.escape(title)}</h2><p>{html.escape(caption)}</p>{body}</section>"
        )
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>map {html.escape(str(map_path))}</title>
<style>
body {{ font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }}
pre {{ background: #f5f5f5; padding: 1em; overflow-x: auto; }}
img {{ max-width: 100%; border: 1px solid #ddd; }}
.warning {{ background: #fdd; padding: 0.5em; }}
</style>
{_IMAGE_CHECK}
</head>
<body>
<h1>map {html.escape(str(map_path))}</h1>
<pre>{html.escape(text_summary(data, map_path))}</pre>
{chr(10).join(sections)}
</body>
</html>
"""
    out = directory / "index.html"
    out.write_text(page)
    return out


# --- 3D view ---------------------------------------------------------------------------------

RENDER_SIZE = (1100, 700)
PATCH_CELL = 64  # atlas cell: the 60x60 patch and a 2-pixel frame (red distinctive, orange look-alike)


def _patch_atlas(landmarks) -> tuple[np.ndarray, int]:
    """All landmark patches in one RGB texture (cells of PATCH_CELL pixels), and its columns."""
    cols = max(1, int(np.ceil(np.sqrt(len(landmarks)))))
    rows = max(1, int(np.ceil(len(landmarks) / cols)))
    atlas = np.full((rows * PATCH_CELL, cols * PATCH_CELL, 3), 255, np.uint8)
    for i, lm in enumerate(landmarks):
        p = np.asarray(lm.patch.pixels, float)
        span = np.ptp(p)
        grey = np.zeros_like(p) if span == 0 else (p - p.min()) / span * 255  # contrast per patch
        cell = np.full((PATCH_CELL, PATCH_CELL, 3), (214, 39, 40) if lm.distinctive else (255, 127, 14))
        n = min(PATCH_CELL - 4, grey.shape[0])
        cell[2 : 2 + n, 2 : 2 + n] = np.asarray(grey[:n, :n, None], np.uint8)
        r, c = divmod(i, cols)
        atlas[r * PATCH_CELL : (r + 1) * PATCH_CELL, c * PATCH_CELL : (c + 1) * PATCH_CELL] = cell
    return atlas, cols


def _map_poses(data: MapData) -> list[np.ndarray]:
    return (
        data.optimized_poses
        if data.optimized_poses is not None
        else [k.odometry_pose for k in data.keyframes]
    )


def patch_quads(data: MapData):
    """The landmarks as textured quads: each at its 3D points' mean (world frame, through its
    anchor keyframe's pose), facing the anchor camera and upright as the camera saw it, about
    the region's size at that depth.  Returns an Open3D ``TriangleMesh`` with triangle UVs into
    the atlas, and the atlas (RGB ``uint8``); ``None`` when no landmark has 3D points."""
    import open3d as o3d

    poses = _map_poses(data)
    placed = [lm for lm in data.landmarks if lm.points_3d is not None and len(lm.points_3d)]
    if not placed:
        return None, None
    atlas, cols = _patch_atlas(placed)
    rows = atlas.shape[0] // PATCH_CELL
    fx = data.camera.fx
    vertices, triangles, uvs = [], [], []
    for i, lm in enumerate(placed):
        T = poses[lm.keyframe]
        p_cam = np.asarray(lm.points_3d, float).reshape(-1, 3).mean(axis=0)
        depth = max(float(np.linalg.norm(p_cam)), 0.1)
        half = float(np.clip(lm.region.scale * p_cam[2] / fx, 0.08, 0.5)) if p_cam[2] > 0 else 0.1
        # 3 cm towards the camera: a patch on a wall would otherwise flicker with the wall quad
        centre_cam = p_cam * (1.0 - 0.03 / depth)
        corners_cam = centre_cam + half * np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
        corners = corners_cam @ T[:3, :3].T + T[:3, 3]
        r, c = divmod(i, cols)
        u0, u1 = c / cols, (c + 1) / cols
        v0, v1 = r / rows, (r + 1) / rows
        # image y (down) is the camera's y: the corners go top-left, top-right, bottom-right, ...
        uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
        base = 4 * i
        vertices.extend(corners)
        for tri in ((0, 2, 1), (0, 3, 2), (0, 1, 2), (0, 2, 3)):  # both sides
            triangles.append([base + t for t in tri])
            uvs.extend(uv[list(tri)])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(vertices)),
                                     o3d.utility.Vector3iVector(np.array(triangles, np.int32)))  # fmt: skip
    mesh.triangle_uvs = o3d.utility.Vector2dVector(np.array(uvs))
    mesh.triangle_material_ids = o3d.utility.IntVector([0] * len(triangles))
    return mesh, atlas


def wall_quads(data: MapData):
    """The walls as two-sided vertical quads from the floor (z = 0) to their height, or ``None``."""
    import open3d as o3d

    if not data.walls or not data.walls.walls:
        return None
    vertices, triangles = [], []
    for i, w in enumerate(data.walls.walls):
        (x0, y0), (x1, y1) = w.start, w.end
        vertices += [[x0, y0, 0.0], [x1, y1, 0.0], [x1, y1, w.height], [x0, y0, w.height]]
        b = 4 * i
        triangles += [[b, b + 1, b + 2], [b, b + 2, b + 3], [b, b + 2, b + 1], [b, b + 3, b + 2]]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(vertices, float)),
                                     o3d.utility.Vector3iVector(np.array(triangles, np.int32)))  # fmt: skip
    mesh.compute_vertex_normals()
    return mesh


def _polyline(points: np.ndarray, colour):
    import open3d as o3d

    lines = o3d.geometry.LineSet(
        o3d.utility.Vector3dVector(points),
        o3d.utility.Vector2iVector([[i, i + 1] for i in range(len(points) - 1)]),
    )
    lines.paint_uniform_color(colour)
    return lines


def render_map_3d(data: MapData, out: str | Path, size: tuple[int, int] = RENDER_SIZE) -> Path:
    """A headless Open3D rendering (``OffscreenRenderer``, Filament) of the 3D map: walls as
    translucent grey quads, the optimized trajectory (blue) and ground truth (black) as line
    sets, accepted loop closures (green) and the landmark patches as textured quads."""
    import open3d as o3d
    from open3d.visualization import rendering

    renderer = rendering.OffscreenRenderer(*size)
    scene = renderer.scene
    scene.set_background([1.0, 1.0, 1.0, 1.0])
    scene.view.set_post_processing(False)  # no tone mapping: white stays white, colours as given
    scene.scene.set_sun_light([-0.3, -0.5, -1.0], [1.0, 1.0, 1.0], 60000)
    scene.scene.enable_sun_light(True)
    poses = _map_poses(data)
    extent_points = [np.array([T[:3, 3] for T in poses])] if poses else []

    def line_material(width: float):
        m = rendering.MaterialRecord()
        m.shader, m.line_width = "unlitLine", width
        return m

    walls = wall_quads(data)
    if walls is not None:
        # translucent fill and dark outlines, so that the walls hide nothing behind them
        # (Open3D 0.20 has no unlit transparent shader: "defaultUnlitTransparency" crashes it)
        m = rendering.MaterialRecord()
        m.shader, m.base_color = "defaultLitTransparency", [0.75, 0.75, 0.8, 0.25]
        scene.add_geometry("walls", walls, m)
        # each wall's rectangle (the mesh's edges would add the diagonals)
        edges = [[b + i, b + (i + 1) % 4] for b in range(0, len(walls.vertices), 4) for i in range(4)]
        outline = o3d.geometry.LineSet(walls.vertices, o3d.utility.Vector2iVector(edges))
        outline.paint_uniform_color((0.35, 0.35, 0.35))
        scene.add_geometry("wall_edges", outline, line_material(1.0))
        extent_points.append(np.asarray(walls.vertices))
    if data.keyframes and all(k.gt_pose is not None for k in data.keyframes):
        gt = np.array([k.gt_pose[:3, 3] for k in data.keyframes])
        scene.add_geometry("ground_truth", _polyline(gt, (0.0, 0.0, 0.0)), line_material(1.5))
    if len(poses) > 1:
        scene.add_geometry("trajectory", _polyline(extent_points[0], (0.12, 0.47, 0.71)), line_material(3.0))
    kept = data.loops_in_graph or [False] * len(data.hypotheses)
    loops = [(h.query, h.match) for h, k in zip(data.hypotheses, kept, strict=True) if k]
    if loops and poses:
        pts = np.array([poses[i][:3, 3] for pair in loops for i in pair])
        lines = o3d.geometry.LineSet(
            o3d.utility.Vector3dVector(pts),
            o3d.utility.Vector2iVector([[2 * i, 2 * i + 1] for i in range(len(loops))]),
        )
        lines.paint_uniform_color((0.17, 0.63, 0.17))
        scene.add_geometry("loops", lines, line_material(2.0))
    quads, atlas = patch_quads(data)
    if quads is not None:
        m = rendering.MaterialRecord()
        m.shader, m.albedo_img = "defaultUnlit", o3d.geometry.Image(np.ascontiguousarray(atlas))
        scene.add_geometry("patches", quads, m)
        extent_points.append(np.asarray(quads.vertices))
    pts = np.vstack(extent_points) if extent_points else np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, span = (lo + hi) / 2, float(max(np.max(hi - lo), 1.0))
    # an oblique view from above one corner: walls, floor plan and patches all visible
    eye = centre + span * np.array([-0.3, -0.7, 0.8])
    renderer.setup_camera(45.0, centre, eye, [0.0, 0.0, 1.0])
    image = np.asarray(renderer.render_to_image())
    import cv2

    out = Path(out)
    if not cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{out}: cannot write the PNG")
    return out


def render_map_3d_isolated(
    map_path: str | Path, out: str | Path, timeout_s: float = 60.0, attempts: int = 3
) -> str | None:
    """:func:`render_map_3d` of a map file in a child process; ``None`` on success, else why not.

    A child process because Filament (Open3D's renderer) writes its diagnostics to the standard
    output, which would break ``slam inspect --json``, and a machine without a usable Vulkan or
    EGL driver may abort the whole process instead of raising.  Now and then the child hangs
    after Filament has picked its Vulkan device (seen with Mesa's software renderer, llvmpipe)
    and never finishes: a child that does not finish in ``timeout_s`` is killed and started
    again, up to ``attempts`` times.
    """
    import subprocess
    import sys

    for _ in range(attempts):
        try:
            res = subprocess.run(
                [sys.executable, "-m", "slam.map.report_html", "render3d", str(map_path), str(out)],
                capture_output=True, text=True, timeout=timeout_s,
            )  # fmt: skip
        except subprocess.TimeoutExpired:
            continue
        if res.returncode == 0 and Path(out).is_file():
            return None
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()] or [f"exit status {res.returncode}"]
        return f"Open3D's offscreen renderer failed: {lines[-1][:200]}"
    return f"Open3D's offscreen renderer did not finish in {timeout_s:g} s ({attempts} attempts)"


def plot_map_3d(data: MapData, out: str | Path) -> Path:
    """The fallback 3D view through matplotlib: wall outlines, trajectories, landmark points."""
    plt = _figure()
    from slam.map.export import map_points

    fig = plt.figure(figsize=(10, 6.5), dpi=100)
    ax = fig.add_subplot(projection="3d")
    for w in data.walls.walls if data.walls else []:
        (x0, y0), (x1, y1) = w.start, w.end
        h = w.height
        ax.plot([x0, x1, x1, x0, x0], [y0, y1, y1, y0, y0], [0, 0, h, h, 0], color="0.6", lw=0.8)
    poses = _map_poses(data)
    if poses:
        p = np.array([T[:3, 3] for T in poses])
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=1.5, label="optimized")
    points, colours, counts = map_points(data)
    n = counts["landmark_points"]
    if n:
        ax.scatter(points[:n, 0], points[:n, 1], points[:n, 2], c=colours[:n], s=4, label="landmark points")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)


def loop_pr_curve(data: MapData, truth=None) -> dict | None:
    """Precision and recall of the run's loop hypotheses against ground truth, the hypothesis'
    PnP inliers as the score; ``None`` without ground truth at every keyframe or hypotheses.

    A hypothesis is true when its keyframes' ground-truth poses are within ``truth``
    (:class:`slam.evaluation.trajectory.LoopTruth`, 0.5 m and 30 deg).  Recall is over the true hypotheses
    the run made (a revisit the recognizer never proposed is not counted).  Returns thresholds
    (descending), precision, recall, the number of true hypotheses and the run's operating point
    (the closures kept in the graph).
    """
    from slam.evaluation.trajectory import LoopTruth

    truth = truth or LoopTruth()
    if not data.hypotheses or not data.keyframes or any(k.gt_pose is None for k in data.keyframes):
        return None
    kf = data.keyframes
    score = np.array([h.num_inliers for h in data.hypotheses], float)
    true = np.array([truth.is_true(kf[h.query].gt_pose, kf[h.match].gt_pose) for h in data.hypotheses])
    thresholds = np.unique(score)[::-1]
    tp = np.array([np.sum(true & (score >= t)) for t in thresholds])
    predicted = np.array([np.sum(score >= t) for t in thresholds])
    n_true = int(true.sum())
    kept = np.array(data.loops_in_graph or [False] * len(data.hypotheses), bool)
    op_precision = float(true[kept].mean()) if kept.any() else float("nan")
    op_recall = float(true[kept].sum() / n_true) if n_true else float("nan")
    return {
        "thresholds": thresholds, "precision": tp / predicted,
        "recall": tp / n_true if n_true else np.zeros_like(tp, float),
        "true": n_true, "hypotheses": len(true), "operating_point": (op_recall, op_precision),
    }  # fmt: skip


def plot_pr_curve(data: MapData, out: Path) -> Path | None:
    """The PR curve of :func:`loop_pr_curve` as a PNG; ``None`` (nothing written) without ground truth."""
    pr = loop_pr_curve(data)
    if pr is None:
        return None
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
    ax.plot(np.r_[0.0, pr["recall"]], np.r_[1.0, pr["precision"]], drawstyle="steps-post", color="tab:blue",
            label="inliers >= threshold")  # fmt: skip
    for t, r, p in zip(pr["thresholds"], pr["recall"], pr["precision"], strict=True):
        if t in pr["thresholds"][:: max(1, len(pr["thresholds"]) // 6)]:
            ax.annotate(f"{t:g}", (r, p), fontsize=7, textcoords="offset points", xytext=(3, 3))
    r, p = pr["operating_point"]
    if np.isfinite(p):
        ax.plot([r], [p], "o", color="tab:green", label="closures kept in the graph")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel(f"recall (of {pr['true']} true hypotheses)")
    ax.set_ylabel("precision")
    ax.set_title(f"{pr['hypotheses']} loop hypotheses, scored by PnP inliers")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def _main(argv: list[str]) -> int:
    # python -m slam.map.report_html render3d MAP OUT: the child process of render_map_3d_isolated
    import sys

    from slam.map.store import load_map

    if len(argv) != 3 or argv[0] != "render3d":
        print("usage: python -m slam.map.report_html render3d MAP OUT.png", file=sys.stderr)
        return 2
    render_map_3d(load_map(argv[1]), argv[2])
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_main(sys.argv[1:]))
