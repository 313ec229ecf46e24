"""Report formats are a registry (fewshotgait.report.formats, and compare's in report.compare_render):
the command line and the API list and use the same entries, and a new format is one entry."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from fewshotgait.errors import FewShotGaitError
from fewshotgait.report.formats import RUN_FORMATS, ReportFormat, register
from fewshotgait.report.run import Run

OLD_RUN = Path(__file__).resolve().parent / "data" / "run_before_layout"


@pytest.fixture
def run(tmp_path) -> Run:
    shutil.copytree(OLD_RUN, tmp_path / "run")
    return Run(tmp_path / "run")


def test_the_command_line_offers_exactly_the_registered_formats(cli):
    from fewshotgait.cli.run import COMPARE_FORMAT_NAMES
    from fewshotgait.report.compare_render import COMPARE_FORMATS

    assert COMPARE_FORMAT_NAMES == list(COMPARE_FORMATS)
    help_text = cli("report", "--help").output
    for name, entry in RUN_FORMATS.items():
        assert name in help_text


def test_every_format_renders_the_runs_numbers(run, cli):
    mean = run.bundle.tables["s3_subjects"].cells["phase_accuracy"]["maml"]["Average"]["mean"]
    for name in RUN_FORMATS:
        if name in ("rich", "html"):
            continue
        text = run.render(name)
        assert f"{mean:.3f}" in text or str(mean) in text, name
    assert json.loads(run.render("json"))["tables"]["s3_subjects"]["cells"]["phase_accuracy"]["maml"]["Average"]["mean"] == mean
    result = cli("report", run.path, "--format", "csv", "--no-files")
    # The command prints the API's text (click's test runner reads CRLF as LF).
    assert result.exit_code == 0 and result.output == run.render("csv").replace("\r\n", "\n")


def test_a_registered_format_is_one_entry(run, cli):
    def means(handle, console, out):
        table = handle.bundle.tables["s3_subjects"]
        return "".join(f"{m} {table.cells['phase_accuracy'][m]['Average']['mean']:.4f}\n" for m in table.methods)

    register(RUN_FORMATS, ReportFormat("means", "each method's S3 gait-phase accuracy", means))
    try:
        assert run.render("means").splitlines()[0].startswith("maml 0.")
    finally:
        del RUN_FORMATS["means"]
    with pytest.raises(FewShotGaitError, match=r"--format 'means': not a report format \(available: rich, markdown"):
        run.render("means")
    with pytest.raises(FewShotGaitError, match="--out is for --format html"):
        run.render("markdown", out=run.path / "x.md")
