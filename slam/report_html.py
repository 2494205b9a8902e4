"""``slam inspect map.db --report DIR``: one HTML page with PNG figures of a map.

The page (``DIR/index.html``) holds the text summary and: the top view (walls, ground truth,
odometry before and optimised trajectory after, loop edges accepted in green and rejected in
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

from slam.mapstore import MapData
from slam.report import plot_top_view, text_summary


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
    """Chi-square of each factor after optimisation, per factor type (log scale)."""
    plt = _figure()
    kinds = sorted({f.kind for f in data.factors})
    values = [[f.chi2 for f in data.factors if f.kind == k and np.isfinite(f.chi2)] for k in kinds]
    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
    shown = [(k, v) for k, v in zip(kinds, values, strict=True) if v]
    if shown:
        ax.boxplot([np.maximum(v, 1e-12) for _, v in shown], showfliers=True)
        ax.set_xticks(range(1, len(shown) + 1), [f"{k} ({len(v)})" for k, v in shown])
        ax.set_yscale("log")
        ax.set_ylabel("chi-square after optimisation")
    else:
        ax.text(0.5, 0.5, "no factor residuals stored", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
    ax.set_title("residuals per factor type")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_patch_gallery(data: MapData, out: Path, places: int = 10, per_place: int = 8) -> Path:
    """The landmarks' normalised patches, one row per place (the places with most landmarks)."""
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


FIGURES = (
    (
        "top_view.png",
        "Top view",
        "Walls (grey), ground truth (black), odometry before optimisation (red, dashed), the optimised "
        "trajectory (blue), accepted loop closures (green) and verified but rejected ones (orange).",
    ),
    (
        "verdicts.png",
        "Loop hypotheses by verdict",
        "Accepted closures are in the graph; the others were dropped by the outlier gate or rejected "
        "for the reason given (numbers replaced by N).",
    ),
    (
        "residuals.png",
        "Residuals per factor type",
        "Chi-square of each factor at the optimum; a loop closure far above the others is a suspect.",
    ),
    (
        "patches.png",
        "Landmark patches per place",
        "The normalised 60x60 patches the location database learned, one row per place; red frame: "
        "distinctive, orange: a look-alike exists elsewhere.",
    ),
)


def write_report(data: MapData, directory: str | Path, map_path: str | Path = "") -> Path:
    """Write ``DIR/index.html`` and its PNG figures; returns the page's path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    plot_top_view(data, directory / "top_view.png")
    plot_verdicts(data, directory / "verdicts.png")
    plot_residuals(data, directory / "residuals.png")
    plot_patch_gallery(data, directory / "patches.png")
    sections = "\n".join(
        f"<section><h2>{html.escape(title)}</h2><p>{html.escape(caption)}</p>"
        f'<img src="{name}" alt="{html.escape(title)}"></section>'
        for name, title, caption in FIGURES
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
</style>
</head>
<body>
<h1>map {html.escape(str(map_path))}</h1>
<pre>{html.escape(text_summary(data, map_path))}</pre>
{sections}
</body>
</html>
"""
    out = directory / "index.html"
    out.write_text(page)
    return out
