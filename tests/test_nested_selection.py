"""Nested selection (tune.selection = "nested", the default): every tuned value is chosen on inner
folds of its own outer fold's training subjects and used for that fold only, and the harness refuses
a value whose provenance holds the fold's held-out subject.

The independent truth is the data itself: which subjects' frames were read while each fold's values
were chosen (a spy on the windowed data, every frame mapped to its owner by the trial order)."""
from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from fewshotgait.data.windows import WindowedData
from fewshotgait.harness import cells
from fewshotgait.harness.registry import discover
from fewshotgait.config import read_suite, resolve
from fewshotgait.util.progress import Progress
from fewshotgait.workflows import reproduce as reproduce_module

TINY = Path(__file__).parent / "suites" / "tiny.toml"
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tune_tl(cli, recordings, tmp_path, *extra):
    result = cli("tune-lr", "--method", "tl", "--suite", TINY, "--data", recordings, "--budget", 2,
                 "--set", "tune.outer_folds=1", *extra, "--out", tmp_path / "tune", "--tuned-dir", tmp_path / "tuned")
    assert result.exit_code == 0, result.stderr
    return tmp_path / "tuned" / "tiny-tl.json"


def run_tl(cli, recordings, tmp_path, fold, *extra):
    return cli("run", "--suite", TINY, "--data", recordings, "--set", "run.methods=['tl']", "--set",
               f"run.folds=['{fold}']", "--set", "run.repeats=1", *extra, "--tuned-dir", tmp_path / "tuned",
               "--out", tmp_path / "run")


def test_a_value_tuned_where_subject_x_validated_is_refused_for_fold_x(tmp_path, cli, recordings):
    registered = tune_tl(cli, recordings, tmp_path)
    document = json.loads(registered.read_text())
    item = document["folds"]["S01"]
    (x,) = item["provenance"]["validation"]  # S01's value was chosen with subject x validating it
    # Hand the same value, with its true provenance, to fold x: x's data chose it.
    document["folds"][x] = item
    registered.write_text(json.dumps(document))
    result = run_tl(cli, recordings, tmp_path, x)
    assert result.exit_code == 2 and "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert str(registered) in line and "tl.lr" in line and f"subject {x} as a validation subject" in line
    assert f"fold {x}" in line
    assert not (tmp_path / "run").exists()  # nothing half-written
    # Its own fold uses it.
    assert run_tl(cli, recordings, tmp_path, "S01").exit_code == 0


def test_a_pooled_value_is_refused_where_its_validation_subject_is_held_out_unless_read_as_pooled(
        tmp_path, cli, recordings):
    registered = tune_tl(cli, recordings, tmp_path, "--set", "tune.selection=pooled")
    document = json.loads(registered.read_text())
    assert document["selection"] == "pooled"
    (x,) = [f["validation"] for f in document["inner_folds"]]
    result = run_tl(cli, recordings, tmp_path, x)
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1
    assert f"subject {x} as a validation subject" in result.stderr and "pooled" in result.stderr
    # The named, non-default reading runs it, and its records say so.
    pooled = run_tl(cli, recordings, tmp_path, x, "--set", "tune.selection=pooled")
    assert pooled.exit_code == 0, pooled.stderr
    records = [json.loads(line) for line in (tmp_path / "run" / "records.jsonl").read_text().splitlines()]
    assert records and {r["values"]["tl.lr"]["source"] for r in records} == {
        f"tuned (pooled: one value for every fold) {registered}"}
    assert json.loads((tmp_path / "run" / "manifest.json").read_text())["selection"].startswith("pooled")


def test_the_nested_default_never_uses_a_value_on_a_subject_whose_data_chose_it(tmp_path, harness_dataset,
                                                                                  monkeypatch):
    """The whole of reproduce on every fold of the tiny suite (alpha, beta, then every lr): while a
    fold's values are chosen, no frame of its held-out subject is read; the provenance each file
    records is exactly the subjects whose frames were read; and every record of a fold carries that
    fold's own values."""
    registry = discover()
    config = resolve(read_suite(str(TINY))[0], ["tune.budget=2", "run.repeats=1", "suite.name=tiny"], registry)
    real_run = reproduce_module.run_config
    monkeypatch.setattr(reproduce_module, "run_config", lambda *a, **k: (now.update(phase="run"), real_run(*a, **k))[1])
    owner = np.concatenate([np.full(t.frames, t.subject, dtype=object) for t in harness_dataset.trials])
    k = config.data.window
    now = {"phase": "tune", "scope": None}
    read: dict[str, set] = {}  # outer fold -> subjects whose frames were read while its values were chosen
    outside: list = []

    def note(subjects):
        if now["phase"] != "tune":
            return
        (read.setdefault(now["scope"], set()) if now["scope"] else outside.append(subjects) or set()).update(subjects)

    def spy(original):
        def wrapper(self, ends):
            ends = np.asarray(ends).reshape(-1)
            note(set(owner[ends[:, None] - np.arange(k)[None, :]].ravel()))
            return original(self, ends)
        return wrapper

    def stats(original):
        def wrapper(self, tasks):
            note({t.subject for t in tasks})
            return original(self, tasks)
        return wrapper

    real_scoped = cells.Harness.scoped

    @contextlib.contextmanager
    def scoped(self, held_out):
        before = now["scope"]
        now["scope"] = held_out
        try:
            with real_scoped(self, held_out):
                yield
        finally:
            now["scope"] = before

    monkeypatch.setattr(WindowedData, "inputs", spy(WindowedData.inputs))
    monkeypatch.setattr(WindowedData, "labels", spy(WindowedData.labels))
    monkeypatch.setattr(WindowedData, "channel_stats", stats(WindowedData.channel_stats))
    monkeypatch.setattr(cells.Harness, "scoped", scoped)
    out = tmp_path / "reproduce"
    result = reproduce_module.reproduce(config, registry, out, progress=Progress(enabled=False), dataset=harness_dataset)
    folds = ["S01", "S02", "S03"]
    assert sorted(read) == folds and not outside  # every tuning read happened for one outer fold
    for fold in folds:
        assert fold not in read[fold], f"choosing fold {fold}'s values read {fold}'s frames"
    documents = {path.name: json.loads(path.read_text()) for path in (out / "tuned").glob("*.json")}
    assert sorted(documents) == ["tiny-maml-inner_lr.json", "tiny-maml-meta_lr.json", "tiny-maml.json",
                                 "tiny-ri.json", "tiny-tl.json"]
    for document in documents.values():
        for fold in folds:
            provenance = document["folds"][fold]["provenance"]
            assert set(provenance["train"]) | set(provenance["validation"]) == read[fold]
    records = result.folder.read_records()
    for record in records:
        if record["method"] == "de":
            assert "values" not in record
            continue
        for key, used in record["values"].items():
            name = key.split(".")[0]
            parameter = key.split(".")[1]
            file = f"tiny-{name}.json" if parameter == "lr" else f"tiny-{name}-{parameter}.json"
            assert used["value"] == documents[file]["folds"][record["fold"]]["value"]
            assert used["source"] == f"tuned (nested) {out / 'tuned' / file}"
    assert {r["fold"] for r in records} == set(folds)
