"""`fewshotgait reproduce` end to end on the tiny suite: it tunes every fine-tuning method on each
outer fold's inner folds (nested selection), runs the suite with each fold's own values, prints and
writes `compare --paper`; a second call finds everything done and prints the same; an interrupted one
resumes to the uninterrupted result."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from conftest import CHANNELS, make_trial

from fewshotgait.cli import main
from fewshotgait.data.recordings import write_recordings
from fewshotgait.harness import cells as harness_module
from fewshotgait.harness import tuned_lrs as tuned
from fewshotgait.config import read_suite, resolve
from fewshotgait.harness.registry import discover
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.tuning import objective as tuning
from fewshotgait.workflows.reproduce import tuning_stages, unpinned_methods

TINY = Path(__file__).parent / "suites" / "tiny.toml"
TUNED = ("maml", "ri", "tl")  # the tiny suite's fine-tuning methods (de has no lr)
FOLDS = ("S01", "S02", "S03")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """3 subjects x 4 trials (the conftest's harness dataset), long enough for 3.5 s of calibration."""
    from fewshotgait.data.schema import Dataset

    trials = [make_trial(f"S0{s}", f"T{t}", 800 + 50 * t, mode=t % 5, seed=100 * s + t)
              for s in range(1, 4) for t in range(4)]
    directory = tmp_path_factory.mktemp("rec") / "rec"
    write_recordings(Dataset(name="harness", fs_hz=100.0, channels=CHANNELS, trials=trials), directory)
    return directory


def command(recordings, out) -> list[str]:
    return ["reproduce", "--suite", str(TINY), "--data", str(recordings), "--budget", "2",
            "--set", "run.repeats=1", "--out", str(out), "--format", "markdown"]


def invoke(args):
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny models, and tests share cores
    try:
        return CliRunner().invoke(main, args, catch_exceptions=False)
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="module")
def straight(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "straight"
    result = invoke(command(recordings, out))
    assert result.exit_code == 0, result.stderr
    return out, result


def test_reproduce_tunes_each_fold_runs_with_its_own_values_and_compares(straight):
    out, result = straight
    manifest = json.loads((out / "run" / "manifest.json").read_text())
    records = RunFolder(out / "run").read_records()
    assert manifest["selection"].startswith("nested")
    for name in TUNED:
        document = json.loads((out / "tuned" / f"tiny-{name}.json").read_text())
        assert document["selection"] == "nested" and sorted(document["folds"]) == list(FOLDS)
        for fold in FOLDS:
            assert len((out / "tune" / f"probes-{name}-{fold}.jsonl").read_text().splitlines()) == 2  # --budget 2
            item = document["folds"][fold]
            # Chosen on the fold's own training subjects only: the held-out subject is in no role.
            assert fold not in item["provenance"]["train"] + item["provenance"]["validation"]
            assert item["provenance"]["validation"] and item["provenance"]["train"]
            used = manifest["lr"][name]["folds"][fold][f"{name}.lr"]
            assert used["value"] == item["value"] and used["selection"] == "nested"
            assert used["file"] == str(out / "tuned" / f"tiny-{name}.json")
            fold_records = [r for r in records if r["method"] == name and r["fold"] == fold]
            assert fold_records and {r["lr"] for r in fold_records} == {item["value"]}
            assert {r["values"][f"{name}.lr"]["source"] for r in fold_records} == {
                f"tuned (nested) {out / 'tuned' / f'tiny-{name}.json'}"}
            assert f"tuned {name} fold {fold}: lr {item['value']:.4g}" in result.stdout
    assert not list((out / "tune").glob("probes-de*")) and "de" not in manifest["lr"]
    assert not any("values" in r for r in records if r["method"] == "de")
    # MAML's alpha, then its beta, were tuned first on each fold (the paper reports neither), and each
    # fold's run meta-trained at its own.
    for parameter in ("inner_lr", "meta_lr"):
        document = json.loads((out / "tuned" / f"tiny-maml-{parameter}.json").read_text())
        for fold in FOLDS:
            assert len((out / f"tune-{parameter}" / f"probes-maml-{fold}.jsonl").read_text().splitlines()) == 2
            value = document["folds"][fold]["value"]
            assert manifest["lr"]["maml"]["folds"][fold][f"maml.{parameter}"]["value"] == value
            assert {r["values"][f"maml.{parameter}"]["value"] for r in records
                    if r["method"] == "maml" and r["fold"] == fold} == {value}
            assert f"tuned maml fold {fold}: {parameter} {value:.4g}" in result.stdout
        assert not list((out / f"tune-{parameter}").glob("probes-ri*"))  # RI has no alpha or beta
    # The report's table of the values selected per fold, with their spread.
    values = (out / "values.md").read_text()
    assert values in result.stdout and values in (out / "compare.md").read_text()
    assert "| tl | lr |" in values and "spread (decades)" in values and all(f in values for f in FOLDS)
    # The suite ran whole: 3 folds x 4 methods x 1 repeat, no cell failed. Under the summed-loss step
    # (the default) a fine-tune at a 2-probe lr may diverge: a scored result, with its bound named.
    assert len({r["cell"] for r in records}) == 12 and all(r["status"] in ("ok", "diverged") for r in records)
    assert all(r["divergence"]["rule"] for r in records if r["status"] == "diverged")
    # What it prints and writes is `compare RUN --paper`.
    compared = invoke(["compare", str(out / "run"), "--paper", "--format", "markdown"])
    assert compared.exit_code == 0 and (out / "compare.md").read_text() == values + "\n" + compared.stdout
    assert compared.stdout in result.stdout
    assert "Procedure: tuned values' selection nested" in compared.stdout
    document = json.loads((out / "compare.json").read_text())
    assert document["kind"] == "paper" and len(document["claims"]) == 14
    assert (out / "run" / "table_s3_subjects.md").is_file() and (out / "run" / "fig_s2.png").is_file()


def test_reproduce_again_finds_everything_done(straight, recordings, monkeypatch):
    out, first = straight
    calls = []
    real_score, real_cell = tuning.score, harness_module.Harness.cell_records
    monkeypatch.setattr(tuning, "score", lambda *a, **k: calls.append("probe") or real_score(*a, **k))
    monkeypatch.setattr(harness_module.Harness, "cell_records",
                        lambda self, *a, **k: calls.append("cell") or real_cell(self, *a, **k))
    again = invoke(command(recordings, out))
    assert again.exit_code == 0, again.stderr
    assert calls == []
    assert again.stdout == first.stdout
    assert "2 of 2 probes replayed" in again.stderr and "12 of 12 cells already done" in again.stderr


def test_reproduce_on_a_dataset_in_memory_equals_its_recordings_read_from_disk(straight, recordings, tmp_path):
    """workflows.reproduce.reproduce(dataset=...) (a script's subset of a dataset, e.g. every subject
    but one) tunes and runs on exactly that data: the same recordings handed over in memory give the
    CLI's tuned values and records."""
    from test_harness import metric_view

    from fewshotgait.api import load_recordings
    from fewshotgait.config import resolve_run
    from fewshotgait.util.progress import Progress
    from fewshotgait.workflows.reproduce import reproduce

    out, _ = straight
    registry = discover()
    sets = ["tune.budget=2", "run.repeats=1"]
    dataset = load_recordings(recordings)
    config = resolve_run(str(TINY), sets, str(recordings), None, registry)
    config = config.replace(data=config.data.replace(source=f"memory:{dataset.name}"))
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # as invoke() ran the CLI's
    try:
        result = reproduce(config, registry, tmp_path / "memory", overrides=sets, progress=Progress(enabled=False),
                           dataset=dataset)
    finally:
        torch.set_num_threads(before)

    def view(folder: Path) -> list:
        records = [json.loads(json.dumps(r).replace(str(folder), "OUT")) for r in RunFolder(folder / "run").read_records()]
        return metric_view(records)

    def values(folder: Path) -> dict:
        return {p.name: {fold: item["value"] for fold, item in json.loads(p.read_text())["folds"].items()}
                for p in sorted((folder / "tuned").glob("*.json"))}

    assert values(tmp_path / "memory") == values(out) and values(out)
    assert view(tmp_path / "memory") == view(out)


def test_an_interrupted_reproduce_resumes_to_the_uninterrupted_result(straight, recordings, tmp_path, monkeypatch):
    out = tmp_path / "interrupted"
    calls = []
    real_score, real_cell = tuning.score, harness_module.Harness.cell_records

    def cell_records(self, *args, **kwargs):
        calls.append("cell")
        if interrupt and len([c for c in calls if c == "cell"]) == 5:
            raise KeyboardInterrupt  # Ctrl-C in the run stage, after 4 cells
        return real_cell(self, *args, **kwargs)

    monkeypatch.setattr(tuning, "score", lambda *a, **k: calls.append("probe") or real_score(*a, **k))
    monkeypatch.setattr(harness_module.Harness, "cell_records", cell_records)
    interrupt = True
    assert invoke(command(recordings, out)).exit_code == 130
    # 2 probes per fold of each lr, and of MAML's alpha and beta.
    assert calls.count("probe") == 2 * len(FOLDS) * (len(TUNED) + 2) and len(RunFolder(out / "run").read_records()) > 0
    assert not (out / "compare.md").exists()
    interrupt, calls[:] = False, []
    resumed = invoke(command(recordings, out))
    assert resumed.exit_code == 0, resumed.stderr
    assert calls == ["cell"] * (12 - 4)  # no probe again; only the cells not done
    reference = straight[0]
    def probes(folder, name):
        return [(fold, p["log10_lr"], p["objective"]) for fold, item in
                json.loads((folder / "tuned" / f"tiny-{name}.json").read_text())["folds"].items()
                for p in item["probes"]]

    for name in TUNED:
        assert probes(out, name) == probes(reference, name)

    def without_paths(document):
        return {k: v for k, v in document.items() if k not in ("a", "b")}

    assert (without_paths(json.loads((out / "compare.json").read_text()))
            == without_paths(json.loads((reference / "compare.json").read_text())))


def test_a_pinned_lr_is_not_tuned():
    registry = discover()
    config = resolve(read_suite(str(TINY))[0], ["tl.lr=0.003"], registry)
    names, skipped = unpinned_methods(config, registry, tuned.pinned_methods(["tl.lr=0.003"]))
    assert names == ["maml", "ri"] and skipped == {"tl": "its lr is set with --set"}


def test_tuning_stages_run_alpha_then_beta_then_the_lrs():
    registry = discover()
    config = resolve(read_suite(str(TINY))[0], [], registry)
    assert tuning_stages(config, registry, ["maml", "ri", "tl"]) == [("tune-inner_lr", "inner_lr", ["maml"]),
                                                                     ("tune-meta_lr", "meta_lr", ["maml"]),
                                                                     ("tune", "lr", ["maml", "ri", "tl"])]
    # tune.reproduce picks the parameters; they still run in that order.
    config = resolve(read_suite(str(TINY))[0], ["tune.reproduce=['lr','inner_lr']"], registry)
    assert tuning_stages(config, registry, ["maml", "ri", "tl"]) == [("tune-inner_lr", "inner_lr", ["maml"]),
                                                                     ("tune", "lr", ["maml", "ri", "tl"])]
    config = resolve(read_suite(str(TINY))[0], ["tune.reproduce=['lr']"], registry)
    assert tuning_stages(config, registry, ["maml", "ri", "tl"]) == [("tune", "lr", ["maml", "ri", "tl"])]


def test_reproduce_refuses_tune_parameter(tmp_path):
    result = invoke(["reproduce", "--suite", str(TINY), "--set", "tune.parameter=inner_lr", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "tune.parameter" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_reproduce_refuses_bad_input_before_writing(tmp_path):
    result = invoke(["reproduce", "--suite", str(TINY), "--set", "maml.no_such_key=1", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "unknown key" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_export_adapts_a_fold_at_that_folds_own_values(straight):
    """`export` of a nested run adapts the subject at its own fold's tuned lr and alpha/beta (the
    artifact it loads is the one its fold meta-trained at them)."""
    from fewshotgait.workflows.export import adapted

    out, _ = straight
    for fold in FOLDS:
        for name in ("maml", "tl"):
            *_, info = adapted(out / "run", name, fold)
            assert info["lr"] == json.loads((out / "tuned" / f"tiny-{name}.json").read_text())["folds"][fold]["value"]
