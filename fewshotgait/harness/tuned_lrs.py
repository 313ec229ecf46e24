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
from fewshotgait.harness.config import lr_of, lr_origin, parse_assignment
from fewshotgait.harness.run_folder import RESULTS_DIR

TUNED_ENV = "FEWSHOTGAIT_TUNED_DIR"
DEFAULT_TUNED_DIR = RESULTS_DIR / "tuned"


def tuned_dir(explicit: str | os.PathLike | None = None) -> Path:
    if explicit:
        return Path(explicit)
    return Path(os.environ[TUNED_ENV]) if os.environ.get(TUNED_ENV) else DEFAULT_TUNED_DIR


def tuned_path(directory: str | os.PathLike | None, suite: str, method: str) -> Path:
    return tuned_dir(directory) / f"{suite}-{method}.json"


def pinned_methods(overrides: Iterable[str]) -> set[str]:
    """Methods whose lr a --set gives (`--set tl.lr=1e-3` or `--set tl={lr=1e-3}`): a tuned value never replaces it."""
    pinned = set()
    for text in overrides:
        path, value = parse_assignment(text)
        for key in ("lr", "inner_lr"):  # "maml" pins its lr, "maml.inner_lr" its alpha
            if (len(path) == 2 and path[1] == key) or (len(path) == 1 and isinstance(value, dict) and key in value):
                pinned.add(path[0] if key == "lr" else f"{path[0]}.inner_lr")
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


def resolve_lrs(config: dict, registry: dict, fingerprint: str, pinned: Collection[str] = (),
                directory: str | os.PathLike | None = None) -> tuple[dict, str | None]:
    """Put each matching tuned lr into `config` (in place); return the manifest's "lr" block
    ({method: {"value", "source": "set"|"tuned"|"suite"|"default", "file"}}) and a one-line note."""
    block, used, ignored = {}, [], []
    suite = config["suite"]["name"]
    for name in config["run"]["methods"]:
        entry = registry[name]
        if entry.method is None or not entry.method.fine_tunes:
            continue
        value = lr_of(config, name, entry.method)
        if name in pinned:
            block[name] = {"value": value, "source": "set", "file": None}
            continue
        follows = lr_origin(config, name, entry.method)
        if follows:  # unset: it is the inner step size (MAML), itself from the defaults or the suite
            item = {"value": value, "source": f"follows {follows}", "file": None}
        else:
            item = {"value": value, "source": "default" if value == float(entry.method.default_lr) else "suite",
                    "file": None}
        if config["tune"]["use_tuned"]:
            path = tuned_path(directory, suite, name)
            document = read_tuned(path)
            if document is not None:
                why = mismatch(document, suite, name, entry.version, fingerprint)
                if why is None and document.get("parameter", "lr") == "inner_lr" and \
                        f"{entry.method.settings_section}.inner_lr" in pinned:
                    why = f"--set pins {entry.method.settings_section}.inner_lr"
                    item["ignored"] = {"file": str(path), "reason": why}
                    ignored.append(f"{path} ({why})")
                elif why is None and document.get("parameter", "lr") == "inner_lr":
                    # A tuned alpha: meta-training uses it, and the fine-tuning lr follows it when unset.
                    config[entry.method.settings_section]["inner_lr"] = float(document["lr"])
                    item = {"value": lr_of(config, name, entry.method), "source": "tuned", "file": str(path),
                            "objective": document.get("objective"),
                            "tuned": f"{entry.method.settings_section}.inner_lr={float(document['lr']):.3g}"}
                    used.append(f"{name} inner_lr={document['lr']:.3g}")
                elif why is None:
                    config[name]["lr"] = float(document["lr"])
                    item = {"value": float(document["lr"]), "source": "tuned", "file": str(path),
                            "objective": document.get("objective")}
                    used.append(f"{name}={document['lr']:.3g}")
                else:
                    item["ignored"] = {"file": str(path), "reason": why}
                    ignored.append(f"{path} ({why})")
        block[name] = item
    parts = []
    if used:
        parts.append(f"using tuned learning rates {', '.join(used)} from {tuned_dir(directory)}")
    if ignored:
        parts.append(f"ignoring {'; '.join(ignored)}")
    return block, ("; ".join(parts) if parts else None)
