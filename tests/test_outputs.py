"""Output files: the figure format follows the file's suffix; `data show` refuses an empty range."""
from __future__ import annotations

import pytest

from fewshotgait.errors import DataError
from fewshotgait.report.plots import plot_trial

# What each format's file starts with (its magic bytes), independent of matplotlib.
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-", "svg": b"<?xml"}


@pytest.mark.parametrize("suffix", ["png", "pdf", "svg", "PDF"])
def test_figure_format_follows_the_suffix(tiny_dataset, tmp_path, suffix):
    out = plot_trial(tiny_dataset, "S01", "T0", tmp_path / f"trial.{suffix}")
    data = out.read_bytes()
    assert data.startswith(MAGIC[suffix.lower()])
    if suffix.lower() == "svg":
        assert b"<svg" in data[:2000]


@pytest.mark.parametrize("name", ["trial.jpg", "trial", "trial.png.txt"])
def test_an_unknown_figure_suffix_is_refused_before_plotting(tiny_dataset, tmp_path, name):
    with pytest.raises(DataError, match="a figure file must end in .png, .pdf, .svg"):
        plot_trial(tiny_dataset, "S01", "T0", tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_data_show_writes_the_format_of_its_suffix(cli, tmp_path):
    out = tmp_path / "trial.pdf"
    result = cli("data", "show", "--subject", "S01", "--trial", "LW_0deg_0.9mps_1", "--out", out, "--end", "2")
    assert result.exit_code == 0, result.output
    assert out.read_bytes().startswith(MAGIC["pdf"])


@pytest.mark.parametrize("window,expected", [
    (("--start", "3", "--end", "3"), "an empty time range"),
    (("--start", "5", "--end", "2"), "an empty time range"),
    (("--start", "1000", "--end", "1001"), "no frames between 1000 s and 1001 s"),
    # --end 0 after a --start: from there to the trial's end (it used to show the whole trial).
    (("--start", "1000", "--end", "0"), "no frames between 1000 s and inf s"),
])
def test_data_show_refuses_an_empty_time_range(tmp_path, window, expected):
    import subprocess
    import sys

    out = tmp_path / "trial.png"
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "data", "show", "--subject", "S01", "--trial",
                           "LW_0deg_0.9mps_1", "--out", str(out), *window], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fewshotgait: error: ") and expected in lines[0], proc.stderr
    assert not out.exists()

