"""``slam batch``'s HTML report: one self-contained page, a section only where the table has data."""

import json
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from slam.batch.report import format_cell, write_report

ROOT = Path(__file__).resolve().parents[1]
NASTY = "Traceback (most recent call last):\n  <script>alert(\"x\")</script> & 'quotes'\nValueError: a < b"
SEQUENCES = ("hall-0", "hall-1", "corridor")
CONFIGS = ("default", "no-walls")


def run_row(sequence: str, config: str, ate: float, **extra) -> dict:
    row = {
        "job": f"{sequence}/{config}", "kind": "run", "sequence": sequence, "config": config,
        "status": "ok", "error": "", "attempts": 1, "seconds": 4.0 + ate * 10, "frames": 400,
        "keyframes": 61, "landmarks": 812, "loop_closures_accepted": 7, "loop_precision": 6 / 7,
        "revisited_stretches": 3, "revisited_stretches_closed": 2, "ate_odometry_m": 3 * ate,
        "ate_optimized_m": ate, "rpe_trans_rmse_m": 0.021, "rpe_rot_rmse_deg": 0.31,
        "map": f"out/{sequence}/{config}/map.db", "frontend_stats.regions": 1234,
    }  # fmt: skip
    row.update(extra)
    return row


def loops_row(method: str, t: float, ap: float, r100: float, job: str = "loops/corridor") -> dict:
    return {"job": job, "kind": "loops", "sequence": job.split("/")[-1], "config": method, "status": "ok",
            "error": "", "attempts": 1, "seconds": 12.5, "method": method, "images_per_location": t,
            "correct": 40, "false": 3, "not_recognized": 7, "recall_at_100_precision": r100, "auc_pr": ap,
            "queries": 50}  # fmt: skip


def failed_row(job: str = "corridor/broken", error: str = NASTY) -> dict:
    sequence, config = job.split("/")
    return {"job": job, "kind": "run", "sequence": sequence, "config": config, "status": "failed",
            "error": error, "attempts": 3, "seconds": 0.7}  # fmt: skip


def batch_table() -> pd.DataFrame:
    """3 sequences x 2 configs with ground truth, and one failed job."""
    rows = [run_row(s, c, 0.05 * (i + 1) * (1 + j), loop_closures_accepted=5 + i + 3 * j)
            for i, s in enumerate(SEQUENCES) for j, c in enumerate(CONFIGS)]  # fmt: skip
    rows[0]["loop_precision"], rows[1]["loop_precision"] = 1.0, 0.75
    rows[4]["loop_closures_accepted"] = 0
    rows[4]["loop_precision"] = np.nan  # no closure accepted: no precision
    return pd.DataFrame([*rows, failed_row()])


class _Page(HTMLParser):
    """Section ids, the text of each section, svg count per section, and every tag's attributes."""

    def __init__(self):
        super().__init__()
        self.section: str | None = None
        self.text: dict[str, str] = {}
        self.svgs: dict[str, int] = {}
        self.attrs: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        self.attrs.append((tag, dict(attrs)))
        if tag == "section":
            self.section = dict(attrs)["id"]
            self.text[self.section], self.svgs[self.section] = "", 0
        elif tag == "svg" and self.section:
            self.svgs[self.section] += 1

    def handle_endtag(self, tag):
        if tag == "section":
            self.section = None

    def handle_data(self, data):
        if self.section:
            self.text[self.section] += data


def parse(path: Path) -> tuple[str, _Page]:
    page = path.read_text(encoding="utf-8")
    parser = _Page()
    parser.feed(page)
    return page, parser


def test_batch_page_has_the_figures_the_failed_job_escaped_and_the_table(tmp_path):
    out = write_report(batch_table(), tmp_path / "deep" / "report.html", title="nightly <batch>")
    assert out == tmp_path / "deep" / "report.html" and out.is_file()
    page, parsed = parse(out)
    assert list(parsed.text) == ["ate", "precision", "time", "failed", "results"]
    for section in ("ate", "precision", "time"):
        assert parsed.svgs[section] == 1, section
    assert "7 jobs: 6 ok, 1 failed; total job time" in page
    assert "<title>nightly &lt;batch&gt;</title>" in page
    # the error: escaped, kept whole in a <pre>, nothing of it live in the page
    assert "<script" not in page.lower()
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; &#x27;quotes&#x27;" in page
    assert "ValueError: a &lt; b" in page
    assert NASTY in parsed.text["failed"]
    assert "corridor/broken" in parsed.text["failed"] and "corridor/hall" not in parsed.text["failed"]
    assert "hall-0/default" not in parsed.text["failed"]
    # every configuration is named in the ATE box plot and the precision legend (SVG text is text)
    for config in CONFIGS:
        assert config in parsed.text["ate"] and config in parsed.text["precision"], config
    assert "ATE RMSE [m]" in parsed.text["ate"] and "odometry" in parsed.text["ate"]
    assert "wall time [s]" in parsed.text["time"] and "corridor/broken" in parsed.text["time"]
    assert "#d62728" in page.split("id='time'")[1].split("</section>")[0]  # tab:red: the failed bar
    # the table: the main columns, not the extra ones; NaN a dash; numbers to 4 significant digits
    table = parsed.text["results"]
    assert "ate_optimized_m" in table and "frontend_stats.regions" not in table and "auc_pr" not in table
    assert "0.8571" in table and "\u2013" in table
    assert sum(1 for tag, a in parsed.attrs if tag == "tr" and a.get("class") == "failed") == 1
    # self-contained: nothing to fetch
    assert not [a for tag, a in parsed.attrs if tag in ("script", "link", "img", "iframe")]
    assert not re.search(r"""(src|href)\s*=\s*["']?https?:""", page)


def test_without_ground_truth_there_is_no_ate_section(tmp_path):
    table = batch_table().drop(columns=["ate_odometry_m", "ate_optimized_m", "rpe_trans_rmse_m",
                                        "rpe_rot_rmse_deg"])  # fmt: skip
    page, parsed = parse(write_report(table, tmp_path / "r.html"))
    assert "ate" not in parsed.text and "ate_optimized_m" not in page
    assert {"precision", "time", "failed", "results"} <= set(parsed.text)
    # the columns there but empty (ground truth missing for every run) count as missing too
    nan = batch_table().assign(ate_optimized_m=np.nan, ate_odometry_m=np.nan)
    _, parsed = parse(write_report(nan, tmp_path / "nan.html"))
    assert "ate" not in parsed.text and "ate_optimized_m" not in parsed.text["results"]


def test_only_loops_rows_give_the_recognition_section_and_no_run_figures(tmp_path):
    rows = [loops_row(m, t, ap, r) for m, ap, r in (("orb-bow", 0.8, 0.4), ("salient", 0.9, 0.6))
            for t in (1, 3)]  # fmt: skip
    rows.append(loops_row("netvlad", np.nan, 0.7, 0.2, job="loops/hall"))  # a one-walk evaluation
    page, parsed = parse(write_report(pd.DataFrame(rows), tmp_path / "loops.html"))
    assert list(parsed.text) == ["time", "recognition", "results"]
    assert parsed.svgs["recognition"] == 1
    text = parsed.text["recognition"]
    for word in ("orb-bow", "salient", "netvlad", "T = 1", "T = 3", "one walk", "average precision (AP)",
                 "recall at 100 % precision"):  # fmt: skip
        assert word in text, word
    assert "2 jobs: 2 ok, 0 failed" in page and "(5 rows)" in page


def test_every_job_failed_gives_the_failed_jobs_table(tmp_path):
    table = pd.DataFrame([failed_row("a/x", "boom\nline 2"), failed_row("b/y", ""), failed_row()])
    page, parsed = parse(write_report(table, tmp_path))  # a directory: report.html inside
    assert (tmp_path / "report.html").is_file()
    assert "3 jobs: 0 ok, 3 failed" in page
    assert {"ate", "precision", "recognition"}.isdisjoint(parsed.text)
    failed = parsed.text["failed"]
    assert "boom\nline 2" in failed and "no error message" in failed and NASTY in failed
    assert "<pre>boom\nline 2</pre>" in page


def test_an_empty_table_and_a_table_of_only_the_contract_minimum(tmp_path):
    page, parsed = parse(write_report(pd.DataFrame(), tmp_path / "empty.html"))
    assert "0 jobs: 0 ok, 0 failed" in page and parsed.text == {}
    minimal = pd.DataFrame({"job": ["a", "b"], "status": ["ok", "ok"], "seconds": [1.0, 2.5]})
    page, parsed = parse(write_report(minimal, tmp_path / "min.html"))
    assert list(parsed.text) == ["time", "results"] and "total job time 3.5 s" in page


@pytest.mark.parametrize(
    ("value", "text"),
    [(np.nan, "\u2013"), (None, "\u2013"), ("", "\u2013"), (pd.NA, "\u2013"), (7, "7"), (np.int64(7), "7"),
     (61.0, "61"), (0.857142, "0.8571"), (12.3456, "12.35"), (0.000123456, "0.0001235"),
     (123456.7, "123457"), ("orb-bow", "orb-bow"), (True, "True")],
)  # fmt: skip
def test_cells_are_formatted_to_four_significant_digits(value, text):
    assert format_cell(value) == text


def test_importing_the_report_module_imports_nothing_heavy():
    heavy = ["numpy", "pandas", "matplotlib"]
    code = (
        f"import json, sys, slam.batch.report; print(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == []
