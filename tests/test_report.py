"""``slam inspect --report DIR``: an HTML page whose every image is a PNG that exists."""

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from test_export import small_map  # noqa: F401  (the fixture: a map with landmarks and a wall)


class _Images(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.tags = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.images.append(dict(attrs))


def test_report_page_links_valid_pngs(small_map, tmp_path):  # noqa: F811
    import cv2

    report = tmp_path / "report"
    res = subprocess.run(
        [sys.executable, "-m", "slam.cli", "inspect", str(small_map), "--report", str(report)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert f"report          {report / 'index.html'}" in res.stdout
    page = (report / "index.html").read_text()
    parser = _Images()
    parser.feed(page)
    assert parser.tags[:1] == ["html"] and "pre" in parser.tags
    names = [img["src"] for img in parser.images]
    # no loop hypotheses: no PR curve, and the page says so instead
    assert names == ["top_view.png", "map_3d.png", "verdicts.png", "residuals.png", "patches.png"]
    assert "No PR curve" in page and not (report / "pr_curve.png").exists()
    assert "Drawn by matplotlib" not in page, page  # Open3D's offscreen renderer works here
    for img in parser.images:
        data = (report / img["src"]).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and img.get("alt")
        image = cv2.imread(str(report / img["src"]))
        assert image is not None and image.shape[0] > 100 and image.std() > 0  # decodes, not blank
    assert "keyframes       3" in page  # the text summary is on the page


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium missing (scripts/setup.sh installs it): the report check must run in CI")
        pytest.skip("chromium is not installed (scripts/setup.sh installs Debian's chromium)")
    return exe


def _open_in_chromium(page: Path) -> tuple[dict, str]:
    """Load ``page`` in headless Chromium until it is idle; the <body> attributes the page's own
    script sets (``data-images`` loaded/total, ``data-errors``) and the DOM after load."""
    with tempfile.TemporaryDirectory() as profile:
        res = subprocess.run(
            [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    body = re.search(r"<body([^>]*)>", res.stdout)
    assert body, res.stdout[:2000]
    return dict(re.findall(r'([\w-]+)="([^"]*)"', body.group(1))), res.stdout


@pytest.mark.slow
def test_hallway_report_opens_in_headless_chromium_with_valid_pngs(small_hallway_map, tmp_path):
    import cv2

    from slam.map.report_html import loop_pr_curve
    from slam.map.store import load_map

    report = tmp_path / "report"
    res = subprocess.run(
        [sys.executable, "-m", "slam.cli", "inspect", str(small_hallway_map), "--json",
         "--report", str(report)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    json.loads(res.stdout)  # the renderer's chatter stays out of the JSON on stdout
    parser = _Images()
    parser.feed((report / "index.html").read_text())
    names = [img["src"] for img in parser.images]
    figures = ["top_view", "map_3d", "verdicts", "pr_curve", "residuals", "patches"]
    assert names == [f"{name}.png" for name in figures]
    for name in names:
        assert (report / name).read_bytes()[:8] == PNG_SIGNATURE, name
        image = cv2.imread(str(report / name))
        assert image is not None and image.std() > 5, name  # decodes, and is not a blank canvas
    attrs, dom = _open_in_chromium(report / "index.html")
    assert attrs.get("data-images") == f"{len(names)}/{len(names)}" and attrs.get("data-errors") == "0", attrs
    assert "Drawn by matplotlib" not in dom  # the 3D view is Open3D's rendering
    # the 3D view shows the map: its pixels are not all background
    render = cv2.imread(str(report / "map_3d.png"))
    assert (render.min(axis=2) < 200).mean() > 0.1
    # the PR curve's operating point is the run's own loop precision
    data = load_map(small_hallway_map)
    pr = loop_pr_curve(data)
    assert pr["operating_point"][1] == pytest.approx(data.summary["loop_precision"])
    assert pr["recall"][-1] == 1.0 and pr["precision"][-1] == pytest.approx(pr["true"] / pr["hypotheses"])
    assert np.all(np.diff(pr["recall"]) >= 0)

    # the check can fail: a report copied without one of its PNGs is reported as such
    broken = tmp_path / "broken"
    shutil.copytree(report, broken)
    (broken / "residuals.png").unlink()
    attrs, dom = _open_in_chromium(broken / "index.html")
    assert attrs.get("data-images") == f"{len(names) - 1}/{len(names)}" and attrs.get("data-errors") == "1"
    assert "could not be loaded: residuals.png" in dom


def test_a_hung_3d_renderer_is_killed_and_started_again(tmp_path, monkeypatch):
    from slam.map.report_html import render_map_3d_isolated

    out = tmp_path / "map_3d.png"
    calls = []

    def hang_twice(cmd, **kwargs):  # the child hangs on its first two starts, then renders
        calls.append(kwargs["timeout"])
        if len(calls) < 3:
            raise subprocess.TimeoutExpired(cmd, kwargs["timeout"])
        out.write_bytes(b"png")
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(subprocess, "run", hang_twice)
    assert render_map_3d_isolated("map.db", out, timeout_s=5.0) is None and calls == [5.0] * 3

    def always_hang(cmd, **kwargs):
        calls.append(kwargs["timeout"])
        raise subprocess.TimeoutExpired(cmd, kwargs["timeout"])

    calls.clear()
    monkeypatch.setattr(subprocess, "run", always_hang)
    why = render_map_3d_isolated("map.db", tmp_path / "none.png", timeout_s=5.0, attempts=2)
    assert why == "Open3D's offscreen renderer did not finish in 5 s (2 attempts)" and len(calls) == 2
