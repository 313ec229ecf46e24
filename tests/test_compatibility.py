"""A run folder written before the package moved into subpackages (commit 6024a1a, tests/data/README.md)
still reports, resumes and compares unchanged, and its configuration hash and tuned lr still match.

The folder's manifest says report.aggregate = "mode_mean" and has no report.confusion (it predates
the key, which then means "windows"). Since issue 22 the defaults are "per_condition" for both, and
report settings are part of the configuration hash (a new default changes the hash of a NEW run's
config, as it should). Report settings only turn records into tables, so `run` on the old folder
with today's defaults keeps its records and resumes; the hash check passes OLD_REPORT to recompute
the hash the folder was written with.

Issue 21 changed protocol defaults on purpose (MAML's fine-tuning lr 3e-4 instead of alpha, Algorithm 1's
outer step, a contiguous support, the query normalised with the support's statistics, the inner step
following [finetune] step, finetune.batch_size 200). Those change records, so the folder resumes when
`run` is given its settings (OLD_PROTOCOL): the new keys it lacks hash as their absence at the values
it meant (harness.config.LATER_KEYS), and `<m>.lr = "inner_lr"` as the null it holds.

The folder also predates the divergence bounds (run.diverged_rmse_deg, run.diverged_loss_ratio): a
finite fine-tune was then never diverged, which the bounds at inf (no bound) reproduce, so those
hash as their absence (config.LATER_KEYS). Today's defaults (90 deg, 10x) can turn an `ok` record
into a `diverged` one, so they are a different configuration: OLD_PROTOCOL includes NO_BOUNDS, and
the folder is refused with the protocol's old settings but today's bounds
(test_the_default_bounds_are_another_configuration).

Nothing on disk names a module (records and manifests are JSON, artifacts tensors and JSON), so a
move of code must leave all of this byte-for-byte as that commit wrote it.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data"
OLD_RUN = DATA / "run_before_layout"
EXPECTED = DATA / "run_before_layout_expected"
SUITE = Path(__file__).resolve().parent / "suites" / "tiny.toml"
ALL_SIX = ["--set", "run.methods=['maml','fomaml','ri','de','tl','sft']", "--set", "run.repeats=1"]
OLD_REPORT = ["--set", "report.aggregate=mode_mean", "--set", "report.confusion=windows"]  # the module docstring
OLD_PROTOCOL = [a for m in ("maml", "fomaml") for s in (f"{m}.lr=inner_lr", f"{m}.outer=adam", f"{m}.support=random",
                                                       f"{m}.query_bn=own", f"{m}.inner_step=mean",
                                                       f"{m}.inner_lr=0.01", f"{m}.meta_lr=0.001")
                for a in ("--set", s)] + ["--set", "finetune.batch_size=32", "--set", "finetune.step=mean"]  # the module docstring
# The folder predates the divergence bounds too (the module docstring).
NO_BOUNDS = ["--set", "run.diverged_rmse_deg=inf", "--set", "run.diverged_loss_ratio=inf"]
OLD_PROTOCOL += NO_BOUNDS
# Issue 25 added within-subject phenomena to the calibrated simulator and moved the stair label
# jitter from 15 to 8.8 ms: the folder's data come back with those off (the new fields at 0 hash as
# their absence: data.simulator.config.WITHIN_SUBJECT_FIELDS).
OLD_SIMULATOR = [a for s in ("stride_feature_timing_sd_pct=0", "double_support_cv=0",
                             "treadmill_label_threshold_delay_s=0", "treadmill_label_threshold_session_cv=0",
                             "stair_label_toe_off_extra_jitter_s=0", "stair_label_jitter_s=0.015")
                 for a in ("--set", f"data.simulator.{s}")]
OLD_PROTOCOL += OLD_SIMULATOR
REWRITTEN = ["summary.json", "table_s1.md", "table_s1.csv", "table_s1.tex", "table_s2.md", "table_s2.csv",
             "table_s2.tex", "table_s3_modes.md", "table_s3_modes.csv", "table_s3_modes.tex",
             "table_s3_subjects.md", "table_s3_subjects.csv", "table_s3_subjects.tex",
             "table_deployment.md", "deployment.json"]


@pytest.fixture
def old_run(tmp_path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(OLD_RUN, run)
    return run


def test_report_of_an_old_run_folder_is_unchanged(cli, old_run):
    result = cli("report", old_run, "--format", "markdown", "--no-files")
    assert result.exit_code == 0, result.output
    assert result.output == (EXPECTED / "report_md.txt").read_text(encoding="utf-8")
    result = cli("report", old_run)  # rewrites the tables and summary in the folder
    assert result.exit_code == 0, result.output
    changed = [name for name in REWRITTEN
               if (old_run / name).read_bytes() != (OLD_RUN / name).read_bytes()]
    assert not changed, f"the report rewrote these differently from commit 6024a1a: {changed}"


def test_compare_of_an_old_run_folder_is_unchanged(cli, old_run):
    result = cli("compare", old_run, "--paper", "--format", "json")
    assert result.exit_code == 0, result.output
    # The output names the run folder: the one written before sat in /tmp/oldrun/tiny.
    document = json.loads(result.output.replace(str(old_run), "/tmp/oldrun/tiny"))
    expected = json.loads((EXPECTED / "compare_paper.json").read_text(encoding="utf-8"))
    # Issue 22 changed three things on purpose: the claims were re-encoded from the paper's sentences
    # (twelve, paired tests, a third verdict: tests/test_claims.py checks them), each row gained the
    # run's interval drawn the paper's way beside its own, and the notes name both intervals and the
    # paper's aggregation. Every value that was there before is still there, unchanged.
    assert [c["number"] for c in document.pop("claims")] == list(range(1, 13))
    expected.pop("claims")
    rows, old_rows = document.pop("rows"), expected.pop("rows")
    assert len(rows) == len(old_rows)
    for row, old in zip(rows, old_rows):
        assert {k: row[k] for k in old} == old
        assert set(row) - set(old) == {"b_unit_interval", "reference_in_unit_ci"}
    notes, old_notes = document.pop("notes"), expected.pop("notes")
    assert set(old_notes) <= set(notes)
    assert document == expected


def cell_records(path: Path) -> dict[str, list[dict]]:
    cells: dict[str, list[dict]] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        record = json.loads(line)
        cells.setdefault(record["cell"], []).append(record)
    return cells


def test_an_old_run_folder_resumes_with_its_hash_and_artifacts(cli, old_run):
    """Two cells' records removed (as an interrupted run leaves them): `run` on the folder accepts it
    (same config_hash), recomputes just those from the saved pre-training artifacts, and leaves every
    other record as it was."""
    before = cell_records(OLD_RUN / "records.jsonl")
    dropped = {"S03/tl/0", "S03/maml/0"}
    assert dropped <= set(before)
    kept = "".join(line + "\n" for line in (OLD_RUN / "records.jsonl").read_text(encoding="utf-8").splitlines()
                   if json.loads(line)["cell"] not in dropped)
    (old_run / "records.jsonl").write_text(kept, encoding="utf-8")
    artifacts = sorted(p.name for p in (old_run / "artifacts").iterdir())

    result = cli("run", "--suite", SUITE, *ALL_SIX, *OLD_PROTOCOL, "--out", old_run)  # today's report defaults
    assert result.exit_code == 0, result.output
    assert "report.aggregate" in result.output and "its records do not depend on them" in result.output
    assert json.loads((old_run / "manifest.json").read_text())["config"]["report"]["aggregate"] == "per_condition"

    after = cell_records(old_run / "records.jsonl")
    assert set(after) == set(before)
    for cell in set(before) - dropped:
        assert after[cell] == before[cell], cell
    # No pre-training ran again: the old artifacts served the two cells.
    assert sorted(p.name for p in (old_run / "artifacts").iterdir()) == artifacts
    for cell in dropped:
        assert len(after[cell]) == len(before[cell])
        for new, old in zip(after[cell], before[cell]):
            assert {k: v for k, v in new.items() if k not in ("metrics", "timing")} == \
                   {k: v for k, v in old.items() if k not in ("metrics", "timing")}
            n = old["metrics"]["n"]
            assert new["metrics"]["n"] == n
            # The same computation; one window's worth of slack in case another CPU rounds differently.
            for metric in ("phase_accuracy", "mode_accuracy"):
                assert new["metrics"][metric] == pytest.approx(old["metrics"][metric], abs=1.0 / n + 1e-12)
            assert new["metrics"]["incline_rmse"] == pytest.approx(old["metrics"]["incline_rmse"], rel=1e-3)


def test_the_configuration_hash_and_a_tuned_lr_from_before_still_match(tmp_path):
    from fewshotgait.data.datasets import dataset_for
    from fewshotgait.harness.cells import data_fingerprint
    from fewshotgait.config import for_hashing, resolve_run
    from fewshotgait.harness.registry import discover
    from fewshotgait.results.run_folder import stable_hash
    from fewshotgait.harness.tuned_lrs import resolve_lrs

    manifest = json.loads((OLD_RUN / "manifest.json").read_text(encoding="utf-8"))
    registry = discover()
    config = resolve_run(str(SUITE), ALL_SIX[1::2] + OLD_REPORT[1::2] + OLD_PROTOCOL[1::2], None, None, registry)
    fingerprint = data_fingerprint(dataset_for(config))
    assert stable_hash({"config": for_hashing(config), "data": fingerprint}) == manifest["config_hash"]

    tuned = json.loads((EXPECTED / "tiny-tl.json").read_text(encoding="utf-8"))
    (tmp_path / "tiny-tl.json").write_text(json.dumps(tuned), encoding="utf-8")
    assert fingerprint == tuned["data"]["fingerprint"] == manifest["data"]["fingerprint"]
    block, note = resolve_lrs(config, registry, fingerprint, directory=tmp_path)
    assert block["tl"]["source"] == "tuned" and block["tl"]["value"] == tuned["lr"], (block["tl"], note)
    assert config["tl"]["lr"] == tuned["lr"]


def test_the_default_bounds_are_another_configuration(cli, old_run):
    old_protocol_today_bounds = OLD_PROTOCOL[:-len(NO_BOUNDS)]
    result = cli("run", "--suite", SUITE, *ALL_SIX, *old_protocol_today_bounds, "--out", old_run)
    assert result.exit_code == 2
    assert "holds a run with a different configuration" in result.output
    assert (old_run / "records.jsonl").read_bytes() == (OLD_RUN / "records.jsonl").read_bytes()


def test_a_folder_with_another_non_report_setting_is_still_refused(cli, old_run):
    result = cli("run", "--suite", SUITE, *ALL_SIX, *OLD_PROTOCOL, "--set", "run.eval_stride=5", "--out", old_run)
    assert result.exit_code == 2
    assert "holds a run with a different configuration" in result.output
    assert (old_run / "records.jsonl").read_bytes() == (OLD_RUN / "records.jsonl").read_bytes()
