"""Plugins are discovered through entry points; broken ones are warnings, never fatal."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import fake_distribution

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "heads_only_plugin"
BUILTINS = {"maml", "fomaml", "ri", "de", "tl", "sft", "anil", "metasgd", "reptile", "maml_lslr"}


def fewshotgait(site: Path, *args, env_extra=None):
    env = {**os.environ, "PYTHONPATH": str(site), **(env_extra or {})}
    return subprocess.run([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], capture_output=True,
                          text=True, env=env)


@pytest.fixture
def site(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    shutil.copy(EXAMPLE / "fewshotgait_heads.py", site)
    fake_distribution(site, "fewshotgait-heads", {"heads": "fewshotgait_heads:HeadsOnly"})
    fake_distribution(site, "broken-import", {"kaput": "kaput_plugin:Method"}, "kaput_plugin",
                      "raise RuntimeError('plugin exploded at import')\n")
    fake_distribution(site, "wrong-shape", {"shapeless": "shapeless_plugin:Thing"}, "shapeless_plugin",
                      "class Thing:\n    name = 'shapeless'\n")
    return site


def test_methods_lists_builtins_plugins_and_broken_ones(site):
    proc = fewshotgait(site, "methods", "--json")
    assert proc.returncode == 0, proc.stderr
    raw = json.loads(proc.stdout)
    entries = {e["name"]: e for e in raw}
    assert BUILTINS <= set(entries)
    assert all(entries[n]["package"] == "fewshotgait" and entries[n]["error"] is None for n in BUILTINS)
    assert entries["heads"]["package"] == "fewshotgait-heads" and entries["heads"]["error"] is None
    # A plugin without the optional `source` still lists (an empty source), with its settings section.
    assert entries["heads"]["source"] == "" and entries["heads"]["settings_section"] == "supervised"
    assert entries["maml"]["source"].startswith("Finn")
    assert "plugin exploded at import" in entries["kaput"]["error"]
    assert "does not satisfy the Method interface" in entries["shapeless"]["error"]
    # One entry per method in what is printed (counted in the raw list: the dict above would hide a duplicate).
    assert sorted(e["name"] for e in raw) == sorted(entries) and [e["name"] for e in raw].count("maml") == 1


def test_a_second_package_registering_a_taken_name_is_a_broken_entry_beside_the_first(tmp_path):
    site = tmp_path / "site"
    fake_distribution(site, "maml-again", {"maml": "fewshotgait_methods.maml:MAML"})
    proc = fewshotgait(site, "methods", "--json")
    assert proc.returncode == 0, proc.stderr
    maml = [e for e in json.loads(proc.stdout) if e["name"] == "maml"]
    assert [(e["package"], e["error"]) for e in maml] == [("fewshotgait", None),
                                                         ("maml-again", "name already registered by fewshotgait")]


def test_broken_plugin_is_a_warning_without_traceback(site):
    proc = fewshotgait(site, "methods")
    assert proc.returncode == 0
    assert "Traceback" not in proc.stderr
    warnings = [l for l in proc.stderr.splitlines() if l.startswith("fewshotgait: warning:")]
    assert len(warnings) == 2 and any("kaput" in w for w in warnings)
    for name in ("maml", "sft", "heads"):
        assert name in proc.stdout


OLD_SIGNATURE = """from fewshotgait.training import Method


class Old(Method):
    name, description, default_lr, pretraining, settings_section = "old", "old", 1e-3, "supervised", "supervised"

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        raise AssertionError("never called")
"""


def test_a_plugin_with_the_old_adapt_signature_is_one_warning_naming_the_new_one(site):
    fake_distribution(site, "old-signature", {"old": "old_plugin:Old"}, "old_plugin", OLD_SIGNATURE)
    entries = {e["name"]: e for e in json.loads(fewshotgait(site, "methods", "--json").stdout)}
    assert entries["old"]["error"] == (
        "does not satisfy the Method interface: adapt_many(pretrained, calibrations, steps, lr, seed) does not"
        " take `finetuning`; the signature is adapt_many(pretrained, calibrations, steps, lr, seed, finetuning)")
    proc = fewshotgait(site, "methods")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    (warning,) = [line for line in proc.stderr.splitlines() if "old" in line]
    assert warning.startswith("fewshotgait: warning:") and "finetuning)" in warning
    assert "heads" in proc.stdout and "maml" in proc.stdout  # the host goes on


def test_autoload_can_be_disabled(site):
    proc = fewshotgait(site, "methods", "--json", env_extra={"FEWSHOTGAIT_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert {e["name"] for e in json.loads(proc.stdout)} == BUILTINS


def test_a_run_uses_the_plugin(site, tmp_path):
    tiny = ROOT / "tests" / "suites" / "tiny.toml"
    proc = fewshotgait(site, "run", "--suite", tiny, "--set", "run.methods=['heads','de']", "--set", "run.folds=['S01']",
                       "--set", "run.repeats=1", "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(l) for l in (tmp_path / "out" / "records.jsonl").read_text().splitlines()]
    assert {r["method"] for r in records} == {"heads", "de"}
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["methods"]["heads"]["package"] == "fewshotgait-heads"
    # The plugin shares the supervised artifact with DE: one supervised model for the fold.
    assert len(list((tmp_path / "out" / "artifacts").glob("supervised-*.pt"))) == 1
    heads = [r for r in records if r["method"] == "heads" and r["steps"] == 4]
    assert heads and all(r["lr"] == 1e-3 for r in heads)


def test_unknown_method_in_a_run_is_one_line_exit_2(site, tmp_path):
    proc = fewshotgait(site, "run", "--suite", ROOT / "tests" / "suites" / "tiny.toml", "--set", "run.methods=['nope']",
                       "--out", tmp_path / "out")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "run.methods: unknown method 'nope'" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_readme_example_is_the_tested_file():
    readme = (ROOT / "README.md").read_text()
    assert (EXAMPLE / "fewshotgait_heads.py").read_text().strip() in readme
