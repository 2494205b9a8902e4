"""``slam inspect --report DIR``: an HTML page whose every image is a PNG that exists."""

import subprocess
import sys
from html.parser import HTMLParser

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
    assert names == ["top_view.png", "verdicts.png", "residuals.png", "patches.png"]
    for img in parser.images:
        data = (report / img["src"]).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and img.get("alt")
        image = cv2.imread(str(report / img["src"]))
        assert image is not None and image.shape[0] > 100 and image.std() > 0  # decodes, not blank
    assert "keyframes       3" in page  # the text summary is on the page
