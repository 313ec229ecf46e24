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


# ------------------------------------------------------------------------- a plugin's own settings
TINY = ROOT / "tests" / "suites" / "tiny.toml"
SCRATCH_RUN = ["--set", "run.methods=['scratch']", "--set", "run.folds=['S01','S02']", "--set", "run.repeats=1"]


@pytest.fixture
def scratch_site(tmp_path):
    """The plugin of docs/WRITING_A_METHOD.md ("A method's own settings"), installed as it is written."""
    from conftest import doc_block

    site = tmp_path / "site"
    fake_distribution(site, "scratch-plugin", {"scratch": "scratch_plugin:Scratch"}, "scratch_plugin",
                      doc_block("WRITING_A_METHOD.md", "## A method's own settings"))
    return site


def test_a_plugins_settings_are_declared_defaulted_and_printed_like_a_builtins(scratch_site, tmp_path):
    proc = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--print-config")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    table = lines[lines.index("[scratch]") + 1:]
    assert table[0] == "width = 3  # default: this plugin's choice" and table[1] == "heads_only = false"
    assert table[2].startswith("lr = 0.001  # source: the method's default (plugin scratch-plugin 0.1)")
    # A built-in's table is printed the same way: its keys, each default's stated source.
    maml = lines[lines.index("[maml]") + 1:]
    assert maml[0] == "meta_epochs = 2  # source: the suite file"
    assert maml[1] == 'outer = "algorithm1"  # default: the paper\'s Algorithm 1, line 9'
    set_width = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--set", "scratch.width=5", "--print-config")
    assert "width = 5  # source: --set" in set_width.stdout.splitlines()


@pytest.mark.parametrize("bad, message", [
    ("scratch.width=zero", "--set scratch.width=zero: scratch.width: expected an integer, got 'zero'"),
    ("scratch.width=0", "scratch.width: must be at least 1, got 0"),
    ("scratch.width=20", "scratch.width: at most 8, got 20"),  # the class's own rule
    ("scratch.depth=2", "--set scratch.depth=2: unknown key 'scratch.depth' (known here: heads_only, width)"),
])
def test_a_plugins_settings_are_checked_in_one_line(scratch_site, tmp_path, bad, message):
    proc = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--set", bad, "--out", tmp_path / "out")
    assert proc.returncode == 2 and proc.stderr.strip() == f"fewshotgait: error: {message}", proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_plugins_settings_reach_its_stages_and_its_identities(scratch_site, tmp_path):
    """The resolved settings reach pretrain (context.settings) and adapt (finetuning.settings); a field
    that affects pre-training keys the artifact, one that affects records only the run."""
    out = tmp_path / "run"
    proc = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--set", "scratch.heads_only=true",
                       "--out", out)
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["scratch"] == {"width": 3, "heads_only": True, "lr": 0.001, "bn_stats": "running"}
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert {r["method"] for r in records} == {"scratch"} and all(r["status"] == "ok" for r in records)
    artifacts = sorted(p.name for p in (out / "artifacts").iterdir())
    # heads_only (records only) resumes on the same artifacts; width (pre-training) needs others.
    again = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--out", out)
    assert again.returncode == 2 and "different configuration" in again.stderr  # records differ
    forced = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--out", out, "--force")
    assert forced.returncode == 0, forced.stderr
    assert sorted(p.name for p in (out / "artifacts").iterdir()) == artifacts
    wider = fewshotgait(scratch_site, "run", "--suite", TINY, *SCRATCH_RUN, "--set", "scratch.width=5", "--out", out,
                        "--force")
    assert wider.returncode == 0, wider.stderr
    assert len(list((out / "artifacts").iterdir())) == 2 * len(artifacts)
    # Adaptation read heads_only: with it, the trunk never moved (the heads-only records differ from the
    # all-layer ones above, which fine-tuned every parameter).
    heads = {(r["cell"], r["task"], r["calibration_seconds"], r["steps"]): r["metrics"] for r in records if r["steps"]}
    everything = {(r["cell"], r["task"], r["calibration_seconds"], r["steps"]): r["metrics"]
                  for r in (json.loads(line) for line in (out / "records.jsonl").read_text().splitlines())
                  if r["steps"]}
    assert set(heads) == set(everything) and heads != everything


def test_the_harness_knows_no_builtin_method_by_name():
    """The configuration, the harness, the results, the reports and tuning import no built-in method
    (fewshotgait_methods) and no built-in's settings class: they take every method's settings from the
    class it declares. (A workflow may run a procedure with its settings, as the within-subject
    reference runs supervised pre-training.)"""
    import ast

    offenders = []
    for part in ("config", "harness", "results", "report", "tuning"):
        for path in (ROOT / "fewshotgait" / part).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom):
                    names = [a.name for a in node.names]
                    if (node.module or "").startswith("fewshotgait_methods") or any(n.endswith("Settings") and n not in (
                            "Settings", "DictSettings") and (node.module or "").startswith("fewshotgait.training")
                            for n in names):
                        offenders.append(f"{path.relative_to(ROOT)}: from {node.module} import {', '.join(names)}")
                elif isinstance(node, ast.Import) and any(a.name.startswith("fewshotgait_methods") for a in node.names):
                    offenders.append(f"{path.relative_to(ROOT)}: import fewshotgait_methods")
    assert not offenders, offenders
