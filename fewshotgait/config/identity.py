"""One way to derive every identity from a configuration: from the fields that the settings classes
mark with what they affect (fewshotgait.settings, `affects`).

- "run": a run folder's (its manifest's config_hash): everything that changes records or tables.
- "records": what a run's records depend on: "run" less the report settings, so a folder whose
  report settings changed keeps its records.
- "probe": what one tune-lr probe's value depends on (its log resumes only under the same): "records"
  with the report settings (they choose the scored point) and the tuning settings, without the budget.
- an artifact's (`artifact_identity`): what a method's pre-training reads, the fields marked
  "pretraining" of its own settings, the model, the loss, and what the harness derives (the training
  subjects, the data, the seed).

A method's table enters only where run.methods lists the method, so installing a plugin changes no
other run's identity. The hash is of the typed values, under the schema version
(fewshotgait.config.upgrade.SCHEMA_VERSION): an older folder is brought to this schema first.
"""
from __future__ import annotations

import dataclasses

from fewshotgait.config.tree import CORE, Config
from fewshotgait.config.upgrade import SCHEMA_VERSION
from fewshotgait.settings import DictSettings, Settings, meta, plain
from fewshotgait.util.hashing import stable_hash

KINDS = {
    "run": {"pretraining", "records", "report"},
    "records": {"pretraining", "records"},
    "probe": {"pretraining", "records", "report", "tuning"},
}


def marked(section, affects: set[str]) -> dict:
    """The fields of `section` whose `affects` is one of `affects`, as plain data (a DictSettings, a
    plugin's dict, counts as pre-training throughout, as its keys cannot say)."""
    if isinstance(section, DictSettings):
        return section.to_dict() if "pretraining" in affects else {}
    out = {}
    for f in dataclasses.fields(section):
        if meta(f, "affects") in affects:
            value = getattr(section, f.name)
            out[f.name] = plain(value)
    return out


def identity_document(config: Config, kind: str) -> dict:
    """What the `kind` identity hashes (KINDS): each core section's marked fields, then each method of
    run.methods with its adaptation and its settings section's."""
    affects = KINDS[kind]
    document: dict = {"schema": SCHEMA_VERSION}
    for name in CORE:
        fields = marked(getattr(config, name), affects)
        if fields:
            document[name] = fields
    methods = {}
    for name in config.run.methods:
        section = config.section_name(name)
        methods[name] = {"adaptation": marked(config.adaptation_of(name), affects),
                         "section": section,
                         "settings": marked(config.sections[section], affects) if section in config.sections else {}}
    document["methods"] = methods
    return document


def identity(config: Config, kind: str, **extra) -> str:
    """The `kind` identity of a configuration; `extra` (the data fingerprint, a method's version) joins it,
    apart from the configuration's own sections."""
    return stable_hash({"configuration": identity_document(config, kind), "with": extra})


def artifact_identity(*, pretraining: str, settings: Settings, config: Config, train: tuple[str, ...] | list[str],
                      data: str, seed: int) -> str:
    """A pre-training artifact's: the method's pre-training key and resolved settings (their
    "pretraining" fields), the model, the loss, the window, precision and device, the training
    subjects, the data fingerprint and the seed."""
    pretraining_fields = {"pretraining"}
    return stable_hash({"schema": SCHEMA_VERSION, "pretraining": pretraining,
                        "settings": marked(settings, pretraining_fields),
                        "model": marked(config.model, pretraining_fields), "loss": marked(config.loss, pretraining_fields),
                        "data": marked(config.data, pretraining_fields), "run": marked(config.run, pretraining_fields),
                        "train": list(train), "fingerprint": data, "seed": seed})
