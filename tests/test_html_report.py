"""`report --format html`: one self-contained page, rendered in a real headless Chromium, holding
every table and figure of the run."""
from __future__ import annotations

import base64
import io
import os
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from fewshotgait.results.run_folder import RunFolder
from fewshotgait.report.bundle import rebuild

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


@pytest.fixture(scope="module")
def page(api_example_run, tmp_path_factory):
    """The Python API example's run (docs/PYTHON_API.md), reported through the CLI as HTML."""
    from click.testing import CliRunner

    from fewshotgait.cli import main

    run_dir = api_example_run["run"].path
    out = tmp_path_factory.mktemp("html") / "report.html"
    result = CliRunner().invoke(main, ["report", str(run_dir), "--format", "html", "--out", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output
    return run_dir, out


def browser() -> str:
    found = next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)
    if found is None:
        message = "no headless browser (Debian package chromium) on PATH"
        if os.environ.get("CI") == "true":
            pytest.fail(f"{message}; .ci/run installs it, so CI must have it")
        pytest.skip(message)
    return found


class Inventory(HTMLParser):
    """The tables and figures of a page, and everything that would load from elsewhere."""

    def __init__(self):
        super().__init__()
        self.tables, self.figures, self.images, self.external, self.scripts = [], [], [], [], 0
        self.rows = {}
        self._table = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self._table = attrs.get("data-table")
            self.tables.append(self._table)
            self.rows[self._table] = 0
        if tag == "tr" and self._table is not None:
            self.rows[self._table] += 1
        if tag == "figure":
            self.figures.append(attrs.get("data-figure"))
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag == "script":
            self.scripts += 1
        for key in ("src", "href"):
            if key in attrs and not attrs[key].startswith("data:"):
                self.external.append(attrs[key])

    def handle_endtag(self, tag):
        if tag == "table":
            self._table = None


def test_page_holds_every_table_and_figure_of_the_run(page):
    run_dir, out = page
    bundle = rebuild(RunFolder(run_dir))
    inventory = Inventory()
    inventory.feed(out.read_text(encoding="utf-8"))
    expected_tables = set(bundle.tables) | {"summary", "deployment"} | {f"confusion-{m}" for m in bundle.confusion}
    assert expected_tables <= set(inventory.tables)
    assert set(inventory.tables) - expected_tables == set()
    # Every figure write_outputs draws for this run: the two curves and the confusion heatmaps.
    drawn = {p.stem.removeprefix("fig_") for p in run_dir.glob("fig_*.png")}
    assert drawn == {"s1", "s2", "confusion"} and set(inventory.figures) == drawn
    # Each result table has one row per metric and method (plus the header).
    for key, table in bundle.tables.items():
        assert inventory.rows[key] == 1 + len(table.cells) * len(table.methods)
    assert inventory.rows["deployment"] == 1 + len(bundle.deployment)
    # Self-contained: figures are embedded PNGs that decode, and nothing loads from elsewhere.
    assert inventory.external == [] and inventory.scripts == 0
    assert len(inventory.images) == len(drawn)
    for src in inventory.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"


def test_page_renders_in_headless_chromium(page, tmp_path):
    import matplotlib.image

    run_dir, out = page
    shot = tmp_path / "shot.png"
    command = [browser(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1280,2400", f"--screenshot={shot}",
               out.as_uri()]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    pixels = matplotlib.image.imread(io.BytesIO(shot.read_bytes()))[..., :3]
    assert pixels.shape[:2] == (2400, 1280)
    ink = (pixels.min(axis=-1) < 0.9).mean()  # anything not near white: text, rules, plots
    colour = (pixels.max(axis=-1) - pixels.min(axis=-1) > 0.25).mean()  # saturated: only the figures' lines/bands
    assert ink > 0.02, f"screenshot is (nearly) blank: {ink:.2%} non-white pixels"
    assert colour > 0.002, f"no coloured pixels ({colour:.3%}): the embedded figures did not render"
    assert float(np.std(pixels)) > 0.05
