"""A batch's results as one table: ``results.csv`` and ``results.parquet``.

One row per ``slam run`` job, and one per (job, method, images per location) of a ``slam loops``
job.  The first columns are the same for every batch (:data:`COLUMNS`); then every figure the
commands print with ``--json``, under the same keys (nested ones joined with a dot:
``frontend_stats.regions``), and evo's RPE of the map against its ground truth.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

# The columns every table starts with, in this order.  `seconds` is the job's wall time (its
# process, start to end); a run's own timing is `run_seconds` (`seconds` of `slam run --json`), a
# loops evaluation's time per query `seconds_per_query` (`seconds` of `slam loops --json`).
COLUMNS = [
    "job", "kind", "sequence", "config", "status", "error", "attempts", "seconds",
    "frames", "keyframes", "landmarks", "loop_closures_accepted", "loop_precision",
    "revisited_stretches", "revisited_stretches_closed", "ate_odometry_m", "ate_optimized_m",
    "rpe_trans_rmse_m", "rpe_rot_rmse_deg", "map",
    "method", "images_per_location", "correct", "false", "not_recognized",
    "recall_at_100_precision", "auc_pr", "queries",
]  # fmt: skip
# the run's keys that say where files are, not what happened (the map's path is `map`)
_NOT_FIGURES = ("map", "plot", "report")
# loops figures that are curves, not numbers
_CURVES = ("pr_curve",)


def _flat(values: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, f"{name}."))
        elif isinstance(value, list):
            out[name] = json.dumps(value)  # a bootstrap interval [lo, hi]: one cell
        else:
            out[name] = value
    return out


def rows(record: dict) -> list[dict[str, Any]]:
    """The table rows of one job's record (``result.json``)."""
    base = {k: record.get(k) for k in ("job", "kind", "sequence", "config", "status", "error", "attempts",
                                       "seconds")}  # fmt: skip
    output = record.get("output") or {}
    if record.get("status") != "ok":
        return [base]
    if record.get("kind") == "run":
        figures = {k: v for k, v in output.items() if k not in _NOT_FIGURES}
        figures["run_seconds"] = figures.pop("seconds", None)
        trajectory = record.get("trajectory") or {}
        extra = {k: v for k, v in trajectory.items() if k.startswith("rpe_")}
        return [{**base, **_flat(figures), **extra, "map": record.get("map")}]
    out = []
    methods = []
    for method, result in (output.get("methods") or {}).items():
        methods.append((method, {k: v for k, v in result.items() if k != "after_walk_checks"}))
        if "after_walk_checks" in result:  # a walk: the same recognizer after the walk checks, its own row
            methods.append((f"{method} +walk", result["after_walk_checks"]))
    for method, result in methods:
        by_t = result.get("by_images_per_location") or {None: result}
        for t, figures in by_t.items():
            figures = {k: v for k, v in figures.items() if k not in _CURVES and k != "by_images_per_location"}
            # a loops job's `seconds` is per query: the job's wall time keeps the name
            figures["seconds_per_query"] = figures.pop("seconds", None)
            row = {**base, "config": method, "method": method, **_flat(figures)}
            row["images_per_location"] = None if t is None else int(t)
            out.append(row)
    return out or [base]


def results_table(records: Iterable[dict]) -> pd.DataFrame:
    """The rows of every record as a DataFrame, :data:`COLUMNS` first (those that occur)."""
    import pandas as pd

    table = pd.DataFrame([r for record in records for r in rows(record)])
    first = [c for c in COLUMNS if c in table.columns]
    table = table[first + [c for c in table.columns if c not in first]]
    for column in ("attempts", "images_per_location"):
        if column in table.columns:
            table[column] = table[column].astype("Int64")
    return table


def write_tables(table: pd.DataFrame, out: str | Path) -> tuple[Path, Path]:
    """``OUT/results.csv`` and ``OUT/results.parquet``; NaN is an empty cell in the CSV."""
    out = Path(out)
    csv, parquet = out / "results.csv", out / "results.parquet"
    table.to_csv(csv, index=False)

    # a column of text, or of booleans, with gaps (NaN where a row has no such figure): the gaps
    # become nulls; one holding values of several types (text and numbers) is stored as text
    def null(v: Any) -> bool:
        return v is None or (isinstance(v, float) and math.isnan(v))

    mixed = {}
    for c in table.columns:
        if table[c].dtype == object:
            several = len({type(v) for v in table[c] if not null(v)}) > 1
            mixed[c] = table[c].map(lambda v, s=several: None if null(v) else str(v) if s else v)
    table.assign(**mixed).to_parquet(parquet, index=False)
    return csv, parquet
