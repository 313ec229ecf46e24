"""Tuned learning rates on disk: where tune-lr registers them and how `fewshotgait run` uses them.

A registered file is <tuned dir>/<suite>-<method>.json (tuned dir: --tuned-dir, else
$FEWSHOTGAIT_TUNED_DIR, else results/tuned), written by fewshotgait.tuning.job. `run` uses its lr when
the suite name, method, method version and data fingerprint match; precedence: --set <m>.lr= >
tuned > suite file > method default. `--set tune.use_tuned=false` turns the lookup off.
"""
from __future__ import annotations

import json
import os
from collections.abc import Collection, Iterable
from pathlib import Path

from fewshotgait.errors import FewShotGaitError, describe
from fewshotgait.config.sections import TUNED_PARAMETERS
from fewshotgait.config.suites import parse_assignment
from fewshotgait.config.tree import Config
from fewshotgait.results.run_folder import RESULTS_DIR

TUNED_ENV = "FEWSHOTGAIT_TUNED_DIR"
DEFAULT_TUNED_DIR = RESULTS_DIR / "tuned"


def tuned_dir(explicit: str | os.PathLike | None = None) -> Path:
    if explicit:
        return Path(explicit)
    return Path(os.environ[TUNED_ENV]) if os.environ.get(TUNED_ENV) else DEFAULT_TUNED_DIR


def tuned_path(directory: str | os.PathLike | None, suite: str, method: str, parameter: str = "lr") -> Path:
    """Where tune-lr registers `parameter` of `method`: <suite>-<method>.json for the fine-tuning lr,
    <suite>-<method>-<parameter>.json for a setting (inner_lr, meta_lr), so that each has its own file."""
    suffix = "" if parameter == "lr" else f"-{parameter}"
    return tuned_dir(directory) / f"{suite}-{method}{suffix}.json"


def pinned_methods(overrides: Iterable[str]) -> set[str]:
    """What a --set gives, so that a tuned value never replaces it: a method's lr (`--set tl.lr=1e-3` or
    `--set tl={lr=1e-3}`: "tl"), alpha or beta ("maml.inner_lr", "maml.meta_lr")."""
    pinned = set()
    for text in overrides:
        path, value = parse_assignment(text)
        for key in TUNED_PARAMETERS:
            if (len(path) == 2 and path[1] == key) or (len(path) == 1 and isinstance(value, dict) and key in value):
                pinned.add(path[0] if key == "lr" else f"{path[0]}.{key}")
    return pinned


def read_tuned(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        float(document["lr"])
        return document
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise FewShotGaitError(f"{path}: not a tuned-lr file ({describe(exc)}); delete it or re-run"
                               " tune-lr") from None


def mismatch(document: dict, suite: str, method: str, version: str, fingerprint: str) -> str | None:
    for what, theirs, ours in (("suite", document.get("suite"), suite), ("method", document.get("method"), method),
                               ("method version", document.get("method_version"), version),
                               ("data", (document.get("data") or {}).get("fingerprint"), fingerprint)):
        if theirs != ours:
            return f"tuned for {what} {theirs}, this run has {ours}"
    return None


def registered(directory, suite: str, name: str, parameter: str) -> tuple[Path, dict | None]:
    """The registered file of `parameter` of method `name` and its document (None: none registered).
    An alpha tuned before each parameter had its own file sits at the lr's path, marked "inner_lr"."""
    paths = [tuned_path(directory, suite, name, parameter)]
    if parameter == "inner_lr":
        paths.append(tuned_path(directory, suite, name))
    for path in paths:
        document = read_tuned(path)
        if document is not None and document.get("parameter", "lr") == parameter:
            return path, document
    return paths[0], None


def apply_settings(config: Config, registry: dict, name: str, fingerprint: str, pinned: Collection[str], directory,
                   parameters: Collection[str], used: list, ignored: list) -> tuple[Config, dict]:
    """The configuration with the matching registered alpha / beta (parameters other than "lr") of
    method `name` in its settings section, and {"<section>.<key>": {"value", "file", "objective"}} of
    those applied."""
    suite, applied = config.suite.name, {}
    section_name = config.section_name(name)
    section = config.sections.get(section_name)
    for parameter in parameters:
        if parameter == "lr" or section is None or parameter not in section.to_dict():
            continue
        key = f"{section_name}.{parameter}"
        path, document = registered(directory, suite, name, parameter)
        if document is None:
            continue
        why = mismatch(document, suite, name, registry[name].version, fingerprint)
        if why is None and key in pinned:
            why = f"--set pins {key}"
        if why is not None:
            ignored.append(f"{path} ({why})")
            continue
        section = section.updated({parameter: float(document["lr"])}, section_name)
        config = config.with_section(section_name, section, origin=f"tuned {path}", keys=(parameter,))
        applied[key] = {"value": float(document["lr"]), "file": str(path), "objective": document.get("objective")}
        used.append(f"{name} {parameter}={document['lr']:.3g}")
    return config, applied


def resolve_lrs(config: Config, registry: dict, fingerprint: str, pinned: Collection[str] = (),
                directory: str | os.PathLike | None = None, parameters: Collection[str] = TUNED_PARAMETERS,
                methods: Collection[str] | None = None) -> tuple[Config, dict, str | None]:
    """The configuration with each matching tuned value of `parameters` put in for `methods` (default
    run.methods), the manifest's "lr" block ({method: {"value", "source": "set"|"tuned"|"suite"|
    "default"|"follows <key>", "file"}}, plus "settings": the tuned alpha / beta applied) and a one-line note."""
    block, used, ignored = {}, [], []
    suite = config.suite.name
    for name in config.run.methods if methods is None else methods:
        entry = registry[name]
        if entry.method is None or not entry.method.fine_tunes:
            continue
        settings = {}
        if config.tune.use_tuned:
            config, settings = apply_settings(config, registry, name, fingerprint, pinned, directory, parameters,
                                              used, ignored)
        item = lr_item(config, name, entry, pinned, settings)
        if config.tune.use_tuned and "lr" in parameters and name not in pinned:
            path, document = registered(directory, suite, name, "lr")
            why = None if document is None else mismatch(document, suite, name, entry.version, fingerprint)
            if document is not None and why is None:
                config = config.with_lr(name, float(document["lr"]), origin=f"tuned {path}")
                item = {"value": float(document["lr"]), "source": "tuned", "file": str(path),
                        "objective": document.get("objective")}
                used.append(f"{name}={document['lr']:.3g}")
            elif document is not None:
                item["ignored"] = {"file": str(path), "reason": why}
                ignored.append(f"{path} ({why})")
        if settings:
            item["settings"] = settings
        block[name] = item
    parts = []
    if used:
        parts.append(f"using tuned learning rates {', '.join(used)} from {tuned_dir(directory)}")
    if ignored:
        parts.append(f"ignoring {'; '.join(ignored)}")
    return config, block, ("; ".join(parts) if parts else None)


def lr_item(config: Config, name: str, entry, pinned: Collection[str], applied: dict) -> dict:
    """Where method `name`'s lr comes from before any registered lr: a --set, a tuned alpha it follows,
    the key it follows, its default, or the suite."""
    value, follows = config.lr_of(name), config.lr_follows(name)
    if name in pinned:
        return {"value": value, "source": "set", "file": None}
    if follows in applied:  # the lr is a tuned alpha
        return {"value": value, "source": "tuned", "file": applied[follows]["file"],
                "objective": applied[follows]["objective"]}
    if follows:  # it is the inner step size (MAML), itself from the defaults or the suite
        return {"value": value, "source": f"follows {follows}", "file": None}
    return {"value": value, "source": "default" if value == float(entry.method.default_lr) else "suite", "file": None}
