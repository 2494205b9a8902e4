"""``slam batch``'s HTML report: one self-contained page made from the results table.

A summary line, the ATE per configuration (box and strip), loop precision against closures, the
time per job, place recognition per method, the failed jobs and the table itself; a section only
when the table has its data (no ground truth: no ATE).  Figures are inline SVG (matplotlib, Agg)
and the style sheet is in the page: one file that opens anywhere and fetches nothing.  pandas,
numpy and matplotlib are imported inside the functions, as ``slam --help`` imports this module.
"""

from __future__ import annotations

import html
import io
import math
import numbers
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

# the columns of the results table on the page, in this order (error has its own section)
TABLE_COLUMNS = (
    "job", "kind", "sequence", "config", "status", "attempts", "seconds", "frames", "keyframes", "landmarks",
    "loop_closures_accepted", "loop_precision", "revisited_stretches", "revisited_stretches_closed",
    "ate_odometry_m", "ate_optimized_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg", "method",
    "images_per_location", "correct", "false", "not_recognized", "recall_at_100_precision", "auc_pr",
    "queries", "map",
)  # fmt: skip
MISSING = "\u2013"  # an en dash: the value does not apply or was not measured

# the look of slam inspect --report (slam/map/report_html.py), and tables
STYLE = """
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
pre { background: #f5f5f5; padding: 0.5em; overflow-x: auto; margin: 0; white-space: pre-wrap; }
svg { max-width: 100%; height: auto; } .scroll { overflow-x: auto; } .summary { font-size: 1.1em; }
table { border-collapse: collapse; font-size: 0.85em; } th { background: #f0f0f0; text-align: left; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.5em; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; } tr.failed td { background: #fdecea; }
.scroll td { white-space: nowrap; }
"""


def _figure(width: float, height: float, columns: int = 1) -> tuple[Figure, list]:
    """A figure on the Agg backend (no display needed), constrained layout, and its axes in a row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, columns, figsize=(width, height), layout="constrained", squeeze=False)
    return fig, list(axes[0])


def _svg(fig: Figure) -> str:
    """The figure as an inline ``<svg>`` element (no XML prolog), text kept as text; closes it."""
    import matplotlib.pyplot as plt

    buf = io.StringIO()
    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "slam-batch"}):
        fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg") :]


def _numeric(table: pd.DataFrame, column: str) -> pd.Series | None:
    """The column as floats (NaN where not a number), or ``None`` when the table has no such column."""
    import pandas as pd

    return pd.to_numeric(table[column], errors="coerce") if column in table.columns else None


def _ordered(values) -> list:
    """The distinct values in order of first appearance (the plan's order), missing ones dropped."""
    return [v for v in dict.fromkeys(values) if _present(v)]


def _present(value) -> bool:
    """Whether a cell holds a value: not None, NaN, NA nor an empty string."""
    if value is None or (isinstance(value, str) and not value):
        return False
    try:
        return not bool(value != value)  # NaN and NaT are unequal to themselves
    except TypeError:  # pd.NA: its truth value is NA
        return False
    except ValueError:  # an array in a cell
        return True


def format_cell(value) -> str:
    """A cell as text: integers as such, other numbers to 4 significant digits, missing as a dash."""
    if not _present(value):
        return MISSING
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    v = float(value)
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return f"{v:.0f}" if 1e4 <= abs(v) < 1e9 else f"{v:.4g}"


def _normalized(table: pd.DataFrame) -> pd.DataFrame:
    """A copy on a fresh index holding every column the sections group by (filled where missing)."""
    table = table.reset_index(drop=True).copy()
    defaults = {"job": table.index.astype(str), "sequence": MISSING, "config": MISSING, "status": "ok",
                "error": "", "attempts": float("nan"), "seconds": float("nan")}  # fmt: skip
    for column, value in defaults.items():
        if column not in table.columns:
            table[column] = value
    if "kind" not in table.columns:  # rows naming a method are loops rows
        table["kind"] = "run"
        if "method" in table.columns:
            table.loc[table["method"].map(_present), "kind"] = "loops"
    return table


def _jobs(table: pd.DataFrame) -> pd.DataFrame:
    """One row per job (a loops job has a row per method and T in the table): job, failed, attempts,
    seconds, error; a job failed when any of its rows did."""
    import pandas as pd

    jobs = pd.DataFrame(
        {"job": table["job"].astype(str), "failed": table["status"].astype(str).eq("failed"),
         "attempts": _numeric(table, "attempts"), "seconds": _numeric(table, "seconds"),
         "error": table["error"].map(lambda e: str(e) if _present(e) else "")}
    )  # fmt: skip
    return jobs.groupby("job", sort=False).agg(
        failed=("failed", "any"), attempts=("attempts", "max"), seconds=("seconds", "max"),
        error=("error", lambda e: next((x for x in e if x), "")),
    ).reset_index()  # fmt: skip


def _duration(seconds: float) -> str:
    """Seconds as ``1 h 02 min``, ``3 min 05 s`` or ``12.3 s``."""
    if not math.isfinite(seconds):
        return MISSING
    if seconds >= 3600:
        return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60):02d} min"
    if seconds >= 60:
        return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"
    return f"{seconds:.1f} s"


def plot_ate(runs: pd.DataFrame) -> str | None:
    """ATE of the optimized trajectory per configuration over the sequences (box, and each sequence
    as a jittered point coloured by sequence), the odometry's ATE as a lighter box beside it.
    ``None`` when no run has an optimized ATE (no ground truth)."""
    import numpy as np

    opt = _numeric(runs, "ate_optimized_m")
    if opt is None or not opt.notna().any():
        return None
    odo = _numeric(runs, "ate_odometry_m")
    has_odo = odo is not None and bool(odo.notna().any())
    configs = _ordered(runs.loc[opt.notna(), "config"])
    sequences = _ordered(runs.loc[opt.notna(), "sequence"])
    fig, (ax,) = _figure(max(7.5, 1.4 * len(configs) + 5.0), 4.5)  # and the legend on the right
    import matplotlib
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    cmap = matplotlib.colormaps["tab10" if len(sequences) <= 10 else "tab20"]
    colour = {s: cmap(i % cmap.N) for i, s in enumerate(sequences)}
    rng = np.random.default_rng(0)
    shift = 0.2 if has_odo else 0.0
    series = [(opt, +shift, "#cfe0f3", "tab:blue", 1.0)]
    if has_odo:
        series.append((odo, -shift, "0.92", "0.55", 0.4))
    for i, config in enumerate(configs):
        rows = runs["config"].eq(config)
        for values, dx, face, edge, alpha in series:
            ok = rows & values.notna()
            if not ok.any():
                continue
            lines = {"color": edge}
            ax.boxplot([values[ok].to_numpy()], positions=[i + dx], widths=0.34, patch_artist=True,
                       showfliers=False, boxprops={"facecolor": face, "edgecolor": edge},
                       medianprops=lines, whiskerprops=lines, capprops=lines)  # fmt: skip
            x = i + dx + rng.uniform(-0.09, 0.09, int(ok.sum()))
            ax.scatter(x, values[ok], c=[colour.get(s, "k") for s in runs.loc[ok, "sequence"]], s=22,
                       alpha=alpha, zorder=3, edgecolors="white", linewidths=0.5)  # fmt: skip
    counts = [int((runs["config"].eq(c) & opt.notna()).sum()) for c in configs]
    ax.set_xticks(range(len(configs)), [f"{c}\n({n} seq.)" for c, n in zip(configs, counts, strict=True)])
    ax.set_xlim(-0.6, len(configs) - 0.4)
    ax.set_ylim(bottom=0)
    ax.set_ylabel("ATE RMSE [m]")
    ax.set_title("absolute trajectory error per configuration, over the sequences")
    ax.grid(axis="y", alpha=0.3)
    handles = [Patch(facecolor="#cfe0f3", edgecolor="tab:blue", label="optimized")]
    if has_odo:
        handles.append(Patch(facecolor="0.92", edgecolor="0.55", label="odometry (before optimization)"))
    if len(sequences) <= 15:
        handles += [Line2D([], [], ls="", marker="o", color=colour[s], label=str(s)) for s in sequences]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _svg(fig)


def plot_precision(runs: pd.DataFrame) -> str | None:
    """Loop precision against the closures accepted, a colour per configuration (the counts jittered a
    little, as runs often share one); ``None`` when no run has both figures."""
    import numpy as np

    x, y = _numeric(runs, "loop_closures_accepted"), _numeric(runs, "loop_precision")
    if x is None or y is None or not (x.notna() & y.notna()).any():
        return None
    fig, (ax,) = _figure(7.0, 4.5)
    ok = x.notna() & y.notna()
    rng = np.random.default_rng(0)
    for config in _ordered(runs.loc[ok, "config"]):
        rows = ok & runs["config"].eq(config)
        xs = x[rows] + rng.uniform(-0.15, 0.15, int(rows.sum()))
        ax.scatter(xs, y[rows], s=30, alpha=0.8, label=str(config), edgecolors="white", linewidths=0.5)
        if ok.sum() <= 12:
            for xi, yi, s in zip(xs, y[rows], runs.loc[rows, "sequence"], strict=True):
                ax.annotate(str(s), (xi, yi), fontsize=7, textcoords="offset points", xytext=(4, 3))
    ax.set_xlim(-0.5, float(x[ok].max()) * 1.1 + 0.8)
    ax.set_ylim(-0.03, 1.05)
    ax.set_xlabel("loop closures accepted")
    ax.set_ylabel("loop precision (accepted closures that are true)")
    ax.set_title("loop precision against closures accepted, per run")
    ax.grid(alpha=0.3)
    ax.legend(title="config", loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _svg(fig)


def plot_times(jobs: pd.DataFrame) -> str | None:
    """Wall time of each job as a horizontal bar, sorted by job name, failed jobs in red; ``None``
    without any time."""
    jobs = jobs[jobs["seconds"].notna()].sort_values("job")
    if jobs.empty:
        return None
    fig, (ax,) = _figure(8.0, min(0.26 * len(jobs) + 1.3, 60.0))
    from matplotlib.patches import Patch

    ax.barh(range(len(jobs)), jobs["seconds"], color=["tab:red" if f else "tab:blue" for f in jobs["failed"]])
    ax.set_yticks(range(len(jobs)), jobs["job"], fontsize=8 if len(jobs) <= 60 else 6)
    ax.set_ylim(len(jobs) - 0.5, -0.5)  # the first job name at the top
    ax.set_xlabel("wall time [s]")
    ax.set_title(f"time per job ({len(jobs)} jobs)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(handles=[Patch(color="tab:blue", label="ok"), Patch(color="tab:red", label="failed")],
              loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)  # fmt: skip
    return _svg(fig)


def plot_recognition(loops: pd.DataFrame) -> str | None:
    """Average precision and recall at 100 % precision per method, a bar per images-per-location T
    (grouped by method, and by job when the batch has several loops jobs); ``None`` without them."""
    import numpy as np
    import pandas as pd

    metrics = [(c, label) for c, label in (("auc_pr", "average precision (AP)"),
               ("recall_at_100_precision", "recall at 100 % precision")) if c in loops.columns]  # fmt: skip
    if not metrics or "method" not in loops.columns:
        return None
    measured = pd.concat([_numeric(loops, c).notna() for c, _ in metrics], axis=1).any(axis=1)
    loops = loops[measured & loops["method"].map(_present)]
    if loops.empty:
        return None
    values = {c: _numeric(loops, c) for c, _ in metrics}
    t = _numeric(loops, "images_per_location")
    t = t if t is not None else pd.Series(float("nan"), index=loops.index)
    group = loops["method"].astype(str)
    if len(_ordered(loops["job"])) > 1:
        group = loops["job"].astype(str) + "\n" + group
    groups = _ordered(group)
    ts = sorted({float(v) for v in t if _present(v)}) + ([float("nan")] if t.isna().any() else [])
    fig, axes = _figure(max(7.0, 1.1 * len(groups) * len(metrics) + 2), 4.2, len(metrics))
    width = 0.8 / len(ts)
    for ax, (column, label) in zip(axes, metrics, strict=True):
        for j, tj in enumerate(ts):
            at_t = t.isna() if math.isnan(tj) else t.eq(tj)
            heights = [values[column][at_t & group.eq(g)].mean() for g in groups]
            ax.bar(np.arange(len(groups)) + (j - (len(ts) - 1) / 2) * width, heights, width * 0.92,
                   label="one walk" if math.isnan(tj) else f"T = {tj:g}")  # fmt: skip
        ax.set_xticks(range(len(groups)), groups, fontsize=8, rotation=30 if len(groups) > 4 else 0)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(label.split(" (")[0] + " (0 to 1)")
        ax.set_title(label)
        ax.grid(axis="y", alpha=0.3)
    if len(ts) > 1 or not math.isnan(ts[0]):
        axes[-1].legend(title="T, images per location", loc="upper left", bbox_to_anchor=(1.01, 1))
    fig.suptitle("place recognition per method")
    return _svg(fig)


def failed_table(jobs: pd.DataFrame) -> str:
    """The failed jobs as an HTML table of job, attempts and error (escaped, preformatted)."""
    rows = [
        f"<tr><td>{html.escape(str(j.job))}</td><td class='num'>{format_cell(j.attempts)}</td>"
        f"<td><pre>{html.escape(j.error or 'no error message')}</pre></td></tr>"
        for j in jobs[jobs["failed"]].itertuples(index=False)
    ]
    return "<table><tr><th>job</th><th>attempts</th><th>error</th></tr>" + "".join(rows) + "</table>"


def results_table(table: pd.DataFrame) -> str:
    """The results as an HTML table: the main columns the table has (those not entirely empty), one
    row per table row, failed rows shaded; numbers right-aligned, missing values a dash."""
    columns = [c for c in TABLE_COLUMNS if c in table.columns and table[c].map(_present).any()]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for _, row in table.iterrows():
        cells = []
        for c in columns:
            v = row[c]
            number = isinstance(v, numbers.Real) and not isinstance(v, bool) and _present(v)
            cells.append(f"<td{' class=num' if number else ''}>{html.escape(format_cell(v))}</td>")
        failed = str(row.get("status", "")) == "failed"
        body.append(f"<tr{' class=failed' if failed else ''}>{''.join(cells)}</tr>")
    return f"<div class='scroll'><table><tr>{head}</tr>{''.join(body)}</table></div>"


def _section(key: str, title: str, caption: str, body: str) -> str:
    return f"<section id='{key}'><h2>{html.escape(title)}</h2><p>{html.escape(caption)}</p>{body}</section>"


def write_report(table: pd.DataFrame, path: str | Path, title: str = "slam batch") -> Path:
    """Write the batch's HTML report to ``path`` (a directory gets ``report.html``); returns the page.

    Parameters
    ----------
    table : pandas.DataFrame
        The results table of ``slam batch``: a row per ``slam run`` job and per (loops job, method,
        images per location); columns missing or NaN where they do not apply.
    path : str or Path
        Where the page goes; parent directories are made.
    title : str
        The page's heading and title.

    Returns
    -------
    Path
        The page written: one file, figures as inline SVG, nothing fetched from the network.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "report.html"
    table = _normalized(table)
    ok_rows = table["status"].astype(str).ne("failed")
    runs, loops = table[table["kind"].eq("run") & ok_rows], table[table["kind"].eq("loops") & ok_rows]
    jobs = _jobs(table)
    failed = int(jobs["failed"].sum())
    total = float(jobs["seconds"].sum(min_count=1))
    summary = (
        f"{len(jobs)} jobs: {len(jobs) - failed} ok, {failed} failed; total job time {_duration(total)}"
        + (f" ({len(table)} rows)" if len(table) != len(jobs) else "")
    )
    sections = []
    figures = [
        ("ate", "ATE per configuration", "ATE RMSE of each run's trajectory against ground truth, a box per "
         "configuration over the sequences, each sequence a point.", lambda: plot_ate(runs)),
        ("precision", "Precision against closures", "Each run's accepted loop closures and the fraction of "
         "them that are true.", lambda: plot_precision(runs)),
        ("time", "Time per job", "Wall time of each job, failed jobs in red.",
         lambda: plot_times(jobs)),
        ("recognition", "Place recognition per method", "slam loops: average precision and recall at "
         "100 % precision per method, a bar per images per location T.", lambda: plot_recognition(loops)),
    ]  # fmt: skip
    if len(table):
        for key, heading, caption, plot in figures:
            svg = plot()
            if svg is not None:
                sections.append(_section(key, heading, caption, f"<figure>{svg}</figure>"))
    if failed:
        caption = f"{failed} of {len(jobs)} jobs failed."
        sections.append(_section("failed", "Failed jobs", caption, failed_table(jobs)))
    if len(table):
        caption = f"The results table (results.csv); {MISSING} where a figure does not apply."
        sections.append(_section("results", "Results", caption, results_table(table)))
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title><style>{STYLE}</style></head>
<body><h1>{html.escape(title)}</h1>
<p class="summary">{html.escape(summary)}</p>
{chr(10).join(sections)}
</body></html>
"""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path
