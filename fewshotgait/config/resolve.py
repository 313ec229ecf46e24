"""The resolver: defaults < suite file < --set overrides, into the typed Config, checked once.

Every key a layer may set exists in the defaults (the core sections and each discovered method's
table), so an unknown key or a value of the wrong type is refused with one line naming it and the
layer it came from. A method's key that no layer sets takes its [meta] value where it inherits one
(fewshotgait.settings, `inherit`), else its default; [data.simulator] keys no layer sets take the
chosen preset's values. What each value's source is goes into Config.origins for --print-config.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from fewshotgait.config.methods import default_tables
from fewshotgait.config.suites import nest, parse_assignment, read_suite
from fewshotgait.config.tree import ADAPTATION_KEYS, CORE, Config, Sections
from fewshotgait.data.datasets import source_of
from fewshotgait.data.simulator import SimulatorConfig
from fewshotgait.engine import device
from fewshotgait.errors import ConfigError
from fewshotgait.settings import DictSettings, coerce, meta, type_hints
from fewshotgait.training import settings_for_pretraining


def defaults(registry) -> Config:
    """The configuration before any layer: the core defaults and every usable method's table."""
    sections, adaptation, tables = default_tables(registry)
    return Config(sections=sections, adaptation=adaptation, tables=tables)


class _Layers:
    """The configuration being resolved, layer by layer, and which keys a layer set."""

    def __init__(self, registry):
        self.config = defaults(registry)
        self.simulator: dict = {}  # [data.simulator] keys a layer set, typed
        self.set_by: dict[tuple, str] = {}  # (table, key) or ("data", "simulator", key) -> "suite" | "--set"

    def apply(self, layer: dict, source: str, label: str) -> None:
        for name, table in layer.items():
            if not isinstance(table, dict):
                if name in CORE or name in self.config.sections or name in self.config.adaptation:
                    raise ConfigError(f"{source}: {name!r} is a table of settings, got {table!r}")
                self._unknown(source, name)
            try:
                if name in CORE:
                    self._core(name, table, label)
                elif name in self.config.sections or name in self.config.adaptation:
                    self._method_table(name, table, label)
                else:
                    self._unknown(source, name)
            except ConfigError as exc:
                if str(exc).startswith(source):
                    raise
                raise ConfigError(f"{source}: {exc}") from None

    def _unknown(self, source: str, name: str) -> None:
        known = ", ".join(sorted({*CORE, *self.config.sections, *self.config.adaptation}))
        raise ConfigError(f"{source}: unknown key {name!r} (known here: {known})")

    def _core(self, name: str, table: dict, label: str) -> None:
        table = dict(table)
        if name == "data" and "simulator" in table:
            simulator = table.pop("simulator")
            if not isinstance(simulator, dict):
                raise ConfigError(f"'data.simulator' is a table of settings, got {simulator!r}")
            hints = type_hints(SimulatorConfig)
            for key, value in simulator.items():
                if key not in hints:
                    raise ConfigError(f"unknown key {f'data.simulator.{key}'!r} (known here: {', '.join(sorted(hints))})")
                self.simulator[key] = coerce(value, hints[key], f"data.simulator.{key}")
                self.set_by[("data", "simulator", key)] = label
        section = getattr(self.config, name).updated(table, name)
        self.config = self.config.replace(**{name: section})
        self.set_by.update({(name, key): label for key in table})

    def _method_table(self, name: str, table: dict, label: str) -> None:
        config = self.config
        # A method's own keys: bn_stats, and lr where it fine-tunes (its default lr is not None).
        mine = [k for k in ADAPTATION_KEYS if name in config.adaptation and (k != "lr" or config.adaptation[name].lr is not None)]
        own = {k: v for k, v in table.items() if k in mine}
        rest = {k: v for k, v in table.items() if k not in own}
        if rest and name not in config.sections:
            raise ConfigError(f"unknown key {f'{name}.{next(iter(rest))}'!r} (known here: {', '.join(mine)})")
        if own:
            config = dataclasses.replace(config, adaptation=config.adaptation.replace(
                name, config.adaptation[name].updated(own, name)))
        if rest:
            config = dataclasses.replace(config, sections=config.sections.replace(
                name, config.sections[name].updated(rest, name)))
        self.config = config
        self.set_by.update({(name, key): label for key in table})

    def inherit_meta(self) -> None:
        """Each method key that inherits a [meta] budget and that no layer set takes [meta]'s value."""
        config, budget = self.config, self.config.meta
        for section_name, settings in config.sections.items():
            if isinstance(settings, DictSettings):
                continue
            changes = {}
            for f in dataclasses.fields(settings):
                key = meta(f, "inherit")
                if key and (section_name, f.name) not in self.set_by and getattr(budget, key) is not None:
                    changes[f.name] = getattr(budget, key)
                    self.set_by[(section_name, f.name)] = f"[meta] {key}"
            if changes:
                config = config.with_section(section_name, settings.replace(**changes))
        self.config = config

    def finish(self) -> Config:
        """The simulator from its preset and the keys set, the device resolved, the origins kept."""
        simulator = SimulatorConfig(**self.simulator)  # explicit beats preset beats default
        data = self.config.data.replace(simulator=simulator)
        run = self.config.run.replace(device=device.resolve(self.config.run.device))  # "auto" -> this machine's
        origins = Sections(self.set_by)
        return dataclasses.replace(self.config, data=data, run=run, origins=origins)


def resolve(suite: dict, overrides: list[str], registry, source: str = "suite") -> Config:
    """The fully resolved configuration: defaults < suite < --set, then checked."""
    layers = _Layers(registry)
    layers.apply(suite, source, "suite")
    for text in overrides:
        path, value = parse_assignment(text)
        layers.apply(nest(path, value), f"--set {text}", "--set")
    layers.inherit_meta()
    config = layers.finish()
    validate(config, registry)
    return config


def resolve_run(suite: str, overrides: list[str], data_dir: str | None, seed: int | None, registry) -> Config:
    """The configuration of a `run` or `tune-lr` command: a suite (name or path) with its --set,
    --data and --seed options, resolved and checked."""
    suite_config, path = read_suite(suite)
    extra = list(overrides)
    if seed is not None:
        extra.append(f"run.seed={seed}")
    if data_dir is not None:
        # A recordings directory by its absolute path; another source's name (a registered one's prefix)
        # as it is written.
        source = str(Path(data_dir).resolve()) if source_of(str(data_dir)).name == "recordings" else str(data_dir)
        extra.append(f"data.source={json.dumps(source)}")
    config = resolve(suite_config, extra, registry, source=str(path))
    if not config.suite.name:
        config = config.replace(suite=config.suite.replace(name=path.stem))
    return config


def validate(config: Config, registry) -> None:
    """Every core section's checks, then each method of run.methods: known, its lr, its settings."""
    for name in CORE:
        getattr(config, name).validate(name)
    for name in config.run.methods:
        # A registered but broken plugin is accepted here: its cells are recorded as failed.
        if name not in registry:
            usable = ", ".join(sorted(n for n, e in registry.items() if e.method is not None))
            raise ConfigError(f"run.methods: unknown method {name!r} (available: {usable})")
    for name in config.run.methods:
        method = registry[name].method
        if method is None:
            continue
        check_lr(name, config.adaptation_of(name).lr, getattr(method, "lr_follows", None))
        config.adaptation_of(name).validate(name)
        section = config.section_name(name)
        if section in config.sections:
            settings = config.sections[section]
            settings.validate(section)
            try:
                settings_for_pretraining(settings, config.finetune)
            except ConfigError as exc:
                raise ConfigError(f"{section}.{exc}") from None


def check_lr(name: str, lr, follows: str | None) -> None:
    if isinstance(lr, str) and lr != follows:
        reading = f", or {follows!r} (fine-tune at {name}.{follows})" if follows else ""
        raise ConfigError(f"{name}.lr: must be a number > 0{reading}, got {lr!r}")
    if lr is not None and not isinstance(lr, str) and not lr > 0:
        raise ConfigError(f"{name}.lr: must be a number > 0, got {lr!r}")


__all__ = ["resolve", "resolve_run", "validate", "defaults"]
