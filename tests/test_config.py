"""The typed configuration (fewshotgait.config): a frozen tree, [meta] budgets every meta-learner
inherits, each value's origin, identities derived from what each field affects, plugins' settings
of the older dict form, and clashes between methods' declarations of one section."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from conftest import fake_distribution, stored_manifest

from fewshotgait.config import read_suite, resolve
from fewshotgait.config.identity import identity
from fewshotgait.errors import ConfigError
from fewshotgait.harness.registry import discover
from fewshotgait.settings import DictSettings

TINY = Path(__file__).resolve().parent / "suites" / "tiny.toml"
META_LEARNERS = ("maml", "fomaml", "anil", "metasgd", "maml_lslr", "reptile")


def test_the_tree_is_frozen():
    config = resolve({}, [], discover())
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.run = None
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.run.repeats = 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.sections["maml"].meta_epochs = 1
    with pytest.raises(TypeError):
        config.sections["maml"] = None
    changed = config.replace(run=config.run.replace(repeats=5))
    assert changed.run.repeats == 5 and config.run.repeats == 2  # a copy; the original unchanged


def test_every_meta_learner_inherits_the_meta_budgets_unless_its_table_sets_them():
    registry = discover()
    config = resolve({"meta": {"meta_epochs": 7, "meta_batch": 4}, "anil": {"meta_epochs": 3}},
                     ["reptile.meta_batch=9"], registry)
    epochs = {m: config.sections[m].meta_epochs for m in META_LEARNERS}
    assert epochs == {"maml": 7, "fomaml": 7, "anil": 3, "metasgd": 7, "maml_lslr": 7, "reptile": 7}
    batches = {m: config.sections[m].meta_batch for m in META_LEARNERS}
    assert batches == {"maml": 4, "fomaml": 4, "anil": 4, "metasgd": 4, "maml_lslr": 4, "reptile": 9}
    assert config.origin("maml", "meta_epochs") == "[meta] meta_epochs"
    assert config.origin("anil", "meta_epochs") == "suite" and config.origin("reptile", "meta_batch") == "--set"
    # Unset [meta] keys leave each method's own default: MAML-LSLR keeps its 5 inner steps, MAML its 1.
    assert config.sections["maml_lslr"].inner_steps == 5 and config.sections["maml"].inner_steps == 1
    assert config.sections["supervised"].bn_stat_windows == 20_000  # not a meta-learner's
    with pytest.raises(ConfigError, match="meta.meta_batch: must be at least 1, got 0"):
        resolve({}, ["meta.meta_batch=0"], registry)


def test_meta_enters_no_identity_but_what_it_resolves_to_does():
    registry = discover()
    by_meta = resolve({}, ["run.methods=['maml']", "meta.meta_epochs=10"], registry)
    by_table = resolve({}, ["run.methods=['maml']", "maml.meta_epochs=10"], registry)
    assert by_meta.meta != by_table.meta
    assert identity(by_meta, "run") == identity(by_table, "run")
    assert identity(by_meta, "run") != identity(resolve({}, ["run.methods=['maml']"], registry), "run")


def test_each_identity_holds_what_its_fields_affect():
    registry = discover()
    base = resolve(read_suite(str(TINY))[0], [], registry)

    def differs(*sets):
        other = resolve(read_suite(str(TINY))[0], list(sets), registry)
        return {kind for kind in ("run", "records", "probe") if identity(other, kind) != identity(base, kind)}

    assert differs("report.aggregate=pooled") == {"run", "probe"}  # tables only (tuning scores with it)
    assert differs("run.eval_stride=2") == {"run", "records", "probe"}
    assert differs("tune.xi=0.5") == {"probe"}
    assert differs("tune.budget=30", "suite.description='x'") == set()  # a budget, a label
    assert differs("sft.lr=0.5") == set()  # sft is not in the suite's run.methods
    assert differs("tl.lr=0.5") == {"run", "records", "probe"}


def test_a_dict_declared_plugin_section_is_typed_by_its_defaults_and_read_by_key(tmp_path):
    """A plugin of before the typed settings (settings_defaults, a dict) still resolves, is checked by
    its defaults' types and reads its settings by key, without a deprecation warning."""
    source = '''
from fewshotgait.training import Method, random_init, finetune_many


class Old(Method):
    name, description, default_lr, pretraining = "old", "an older plugin", 1e-3, "old"
    settings_section = "old"
    settings_defaults = {"width": 3, "names": ["a", "b"]}

    def pretrain(self, context):
        assert context.settings["width"] == context.settings.width
        artifact = random_init(context)
        artifact.info["width"] = context.settings["width"]
        return artifact

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        return finetune_many(pretrained, calibrations, steps, lr, finetuning)
'''
    site = tmp_path / "site"
    fake_distribution(site, "old-plugin", {"old": "old_plugin:Old"}, "old_plugin", source)
    env = {**os.environ, "PYTHONPATH": str(site), "PYTHONWARNINGS": "error::DeprecationWarning"}

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "fewshotgait.cli", "run", "--suite", str(TINY),
                               "--set", "run.methods=['old']", "--set", "run.folds=['S01','S02']",
                               "--set", "run.repeats=1", *map(str, args)], capture_output=True, text=True, env=env)

    printed = cli("--set", "old.width=5", "--print-config")
    assert printed.returncode == 0, printed.stderr
    assert "width = 5  # source: --set" in printed.stdout and 'names = ["a", "b"]' in printed.stdout
    bad = cli("--set", "old.width=wide", "--out", tmp_path / "bad")
    assert bad.returncode == 2 and "old.width: expected an integer, got 'wide'" in bad.stderr
    run = cli("--set", "old.width=4", "--out", tmp_path / "run")
    assert run.returncode == 0, run.stderr


def test_a_typed_settings_read_by_key_warns_once_and_still_answers():
    from fewshotgait.training import MetaSettings

    settings = MetaSettings()
    with pytest.warns(DeprecationWarning, match=r"settings\['n_support'\] is deprecated"):
        assert settings["n_support"] == 80
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert DictSettings.declared({"a": 1})["a"] == 1  # a dict-declared section is read by key


def test_a_plugin_declaring_a_shared_section_differently_is_broken_with_the_reason(tmp_path):
    source = '''
from fewshotgait.training import Method, supervised_pretrain


class Clash(Method):
    name, description, default_lr, pretraining = "clash", "a clash", 1e-3, "supervised"
    settings_section = "supervised"
    settings_defaults = {"lr": 0.5}

    def pretrain(self, context):
        return supervised_pretrain(context)

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        return []
'''
    site = tmp_path / "site"
    fake_distribution(site, "clash-plugin", {"clash": "clash_plugin:Clash"}, "clash_plugin", source)
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "methods", "--json"], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(site)})
    assert proc.returncode == 0, proc.stderr
    import json

    clash = next(e for e in json.loads(proc.stdout) if e["name"] == "clash")
    assert "settings section 'supervised' is already declared by de as SupervisedSettings" in clash["error"]


def test_a_schema1_manifest_reads_as_the_run_it_was():
    """What the upgrade fills, in one place: a schema-1 manifest without the keys added during schema
    1 reads as the values that behaved as their absence."""
    from fewshotgait.config.upgrade import manifest_config

    registry = discover()
    config = resolve({}, [], registry)
    drop = [("run", k) for k in ("precision", "device", "calibration_windows", "diverged_rmse_deg",
                                 "diverged_loss_ratio")] + [("report", k) for k in ("aggregate", "interval", "confusion")]
    old = manifest_config(stored_manifest(config, schema=1, drop=drop + [("meta",)]), registry)
    assert (old.run.precision, old.run.device, old.run.calibration_windows) == ("fp32", "cpu", "reach_back")
    assert old.run.diverged_rmse_deg == float("inf") and old.run.diverged_loss_ratio == float("inf")
    assert (old.report.aggregate, old.report.interval, old.report.confusion) == ("pooled", "bootstrap", "windows")
    with pytest.raises(Exception, match="newer fewshotgait"):
        manifest_config({**stored_manifest(config), "schema_version": 99})


SHIPPED = sorted((Path(__file__).parents[1] / "suites").glob("*.toml"))


def ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_a_shipped_suite_says_where_it_leaves_the_papers_budget_and_scoring(path, cli):
    """The paper meta-trains 200 epochs and scores every window: a suite that does otherwise says so in
    its description (what `suites` lists), with the numbers it runs."""
    suite, _ = read_suite(str(path))
    config = resolve(suite, [], discover())
    description = config.suite.description
    stride = config.run.eval_stride
    assert stride == 1 or f"every {ordinal(stride)} evaluation window" in description, description
    budgets = {config.sections[m].meta_epochs for m in config.run.methods
               if m in config.sections and hasattr(config.sections[m], "meta_epochs")}
    assert all(b == 200 or f"{b} meta-epochs" in description for b in budgets), (budgets, description)
    if path.stem in ("S1", "S2", "S3"):  # named after the paper's scenarios: they say they are not its budget
        assert "not the paper's budget" in description
    listed = cli("suites").stdout
    assert path.stem in listed


@pytest.mark.parametrize("value, problem", [("0", "got 0"), ("'two'", "got 'two'"), ("1.5", "got 1.5")])
def test_run_threads_is_auto_or_a_count(cli, value, problem):
    """One line, exit 2, for anything but "auto" or a whole count >= 1; a count sets the resolved key."""
    bad = cli("run", "--suite", "quick", "--set", f"run.threads={value}", "--print-config")
    assert bad.exit_code == 2 and "run.threads" in bad.output and problem in bad.output, bad.output
    assert len(bad.output.strip().splitlines()) == 1
    good = cli("run", "--suite", "quick", "--threads", "2", "--print-config")
    assert good.exit_code == 0 and "threads = 2  # source: --set" in good.output
    assert 'threads = 1  # default' in cli("run", "--suite", "quick", "--print-config").output
    assert 'threads = "auto"' in cli("run", "--suite", "quick", "--threads", "auto", "--print-config").output
