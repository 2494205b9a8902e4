"""Human-readable views of a map: a text summary and a top-view plot."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np

from slam.map.store import MapData


def written_stage(data: MapData) -> str:
    """The last stage of the run the map holds: "run info", "front end", "back end" or "summary"
    (a complete run; the summary is written last)."""
    if data.summary:
        return "summary"
    if data.optimized_poses is not None:
        return "back end"
    return "front end" if data.keyframes else "run info"


def text_summary(data: MapData, path: str | Path = "") -> str:
    s = data.summary
    lines = [f"map {path}" if path else "map", f"  source          {data.source}"]
    if not s:  # the summary is the last stage written: without it the run was interrupted
        lines.append(f"  status          incomplete: the run stopped after writing its {written_stage(data)}")
    lines.append(f"  keyframes       {len(data.keyframes)}  (of {s.get('frames', '?')} frames)")
    distinctive = sum(lm.distinctive for lm in data.landmarks)
    lines.append(f"  landmarks       {len(data.landmarks)}  ({distinctive} distinctive)")
    stats = s.get("frontend_stats", {})
    if s.get("trifocal", "off") != "off":
        rejected = stats.get("trifocal_rejected", 0)
        px = data.config.get("frontend", {}).get("trifocal_threshold_px", 3.0)
        lines.append(f"    trifocal      {rejected} candidates rejected (median transfer error > {px:g} px)")
    from_depth = f"  ({len(data.wall_planes)} estimated from depth)" if data.wall_planes else ""
    lines.append(f"  walls           {len(data.walls.walls) if data.walls else 0}{from_depth}")
    kinds = Counter(f.kind for f in data.factors if f.active)
    if data.wall_line_factors:
        kinds["wall_line"] = len(data.wall_line_factors)
    if data.wall_plane_factors:
        kinds["wall_plane"] = len(data.wall_plane_factors)
    lines.append("  factors         " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
    if data.wall_line_factors:
        chi2 = np.array([f.chi2 for f in data.wall_line_factors])
        px = np.sqrt(chi2 / 2.0) * np.array([f.sigma_px for f in data.wall_line_factors])
        px = px[np.isfinite(px)]  # NaN: a factor whose chi-square the run did not compute
        fit = "no end-point distances stored"
        if len(px):
            fit = (f"RMS end-point distance after optimization median {np.median(px):.2f} px, 95th "
                   f"percentile {np.percentile(px, 95):.2f} px")  # fmt: skip
        lines.append(
            f"    wall lines    on {len({f.keyframe for f in data.wall_line_factors})} keyframes; {fit}"
        )
    lines.append(f"  loop hypotheses {len(data.hypotheses)}")
    kept = sum(data.loops_in_graph)
    verified = sum(h.accepted for h in data.hypotheses)
    lines.append(
        f"    accepted      {kept}  (verified {verified}, dropped by the outlier gate {verified - kept})"
    )
    # The gate's verdicts: each loop factor names the hypothesis it comes from.
    bound = data.config.get("graph", {}).get("outlier_chi2", float("nan"))
    for f in data.factors:
        if f.kind == "loop" and not f.active and f.hypothesis is not None:
            h = data.hypotheses[f.hypothesis]
            lines.append(
                f"    gated         keyframe {h.query} -> {h.match}: chi-square {f.chi2:.1f} > {bound:g}"
            )
    # Group verdicts by their wording, numbers left out ("N verified landmark(s), need N").
    reasons = Counter(re.sub(r"\d+(\.\d+)?", "N", h.reason) for h in data.hypotheses if not h.accepted)
    for reason, n in reasons.most_common(5):
        lines.append(f"    rejected      {n}  {reason}")
    if "loop_precision" in s:
        p = s["loop_precision"]
        lines.append(
            f"    precision     {'n/a' if p is None else f'{p:.3f}'}  "
            f"({s.get('loop_closures_true', 0)} true against ground truth)"
        )
        lines.append(
            f"    revisits      {s.get('revisited_stretches_closed', 0)} of "
            f"{s.get('revisited_stretches', 0)} revisited stretches closed"
        )
    if "ate_odometry_m" in s:
        ratio = s["ate_optimized_m"] / s["ate_odometry_m"] if s["ate_odometry_m"] > 0 else float("nan")
        lines.append(f"  ATE odometry    {s['ate_odometry_m']:.3f} m")
        lines.append(f"  ATE optimized   {s['ate_optimized_m']:.3f} m  (ratio {ratio:.3f})")
    if "graph_init" in s:
        lines.append(f"  optimizer       {s.get('graph_optimizer', 'batch')}, start: {s['graph_init']}")
    if "seconds" in s:
        lines.append(f"  run time        {s['seconds']:.1f} s")
    return "\n".join(lines)


def plot_top_view(data: MapData, out: str | Path) -> Path:
    """Top view PNG: walls, ground truth, odometry, optimized trajectory, loop edges."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    if data.walls:
        for n, w in enumerate(data.walls.walls):
            xs, ys = [w.start[0], w.end[0]], [w.start[1], w.end[1]]
            ax.plot(xs, ys, color="0.35", lw=2.0, solid_capstyle="butt", label="walls" if n == 0 else None)
    odo = np.array([k.odometry_pose[:3, 3] for k in data.keyframes]).reshape(-1, 3)  # none: run info only
    if all(k.gt_pose is not None for k in data.keyframes) and data.keyframes:
        gt = np.array([k.gt_pose[:3, 3] for k in data.keyframes])
        ax.plot(gt[:, 0], gt[:, 1], color="k", lw=1.2, label="ground truth")
    ax.plot(odo[:, 0], odo[:, 1], color="tab:red", lw=1.0, ls="--", label="odometry")
    opt = None
    if data.optimized_poses is not None:
        opt = np.array([T[:3, 3] for T in data.optimized_poses])
        ax.plot(opt[:, 0], opt[:, 1], color="tab:blue", lw=1.4, label="optimized")
    base = opt if opt is not None else odo
    kept_flags = data.loops_in_graph or [False] * len(data.hypotheses)
    rejected = [
        h for h, k in zip(data.hypotheses, kept_flags, strict=True) if not k and h.num_verified_landmarks
    ]
    accepted = [h for h, k in zip(data.hypotheses, kept_flags, strict=True) if k]
    for n, h in enumerate(rejected):  # verified regions, but no closure: look-alikes, bad geometry
        a, b = base[h.query], base[h.match]
        ax.plot(
            [a[0], b[0]],
            [a[1], b[1]],
            color="tab:orange",
            lw=0.6,
            alpha=0.6,
            label="rejected loop" if n == 0 else None,
        )
    for n, h in enumerate(accepted):
        a, b = base[h.query], base[h.match]
        ax.plot(
            [a[0], b[0]],
            [a[1], b[1]],
            color="tab:green",
            lw=1.5,
            marker="o",
            ms=2.5,
            label="accepted loop" if n == 0 else None,
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{data.source}: {len(data.keyframes)} keyframes, {sum(data.loops_in_graph)} loop closures")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
