"""Reading a configuration back: the plain dict a manifest stores (config.tree.Config.to_dict) as the
typed tree. fewshotgait.config.upgrade.manifest_config brings an older manifest to the current schema
and calls this."""
from __future__ import annotations

from collections.abc import Mapping

from fewshotgait.config.methods import method_sections
from fewshotgait.config.tree import CORE_TYPES, Config
from fewshotgait.data.simulator import SimulatorConfig
from fewshotgait.errors import ConfigError
from fewshotgait.settings import coerce, type_hints


def core_from_dict(tables: Mapping) -> dict:
    """The core sections of a plain configuration dict, typed (values as a manifest holds them; a
    table absent takes its defaults). Not validated: a manifest was checked when it was written."""
    out = {}
    for name, cls in CORE_TYPES.items():
        table = dict(tables.get(name) or {})
        if name == "data":
            simulator = table.pop("simulator", None)
            section = cls().updated(table, name)
            if simulator is not None:
                section = section.replace(simulator=simulator_from_dict(simulator))
            out[name] = section
        else:
            out[name] = cls().updated(table, name)
    return out


def simulator_from_dict(values: Mapping) -> SimulatorConfig:
    """A [data.simulator] table as a SimulatorConfig: every field it names typed, the rest from the preset."""
    hints = type_hints(SimulatorConfig)
    typed = {}
    for key, value in values.items():
        if key not in hints:
            raise ConfigError(f"unknown key {f'data.simulator.{key}'!r} (known here: {', '.join(sorted(hints))})")
        typed[key] = coerce(value, hints[key], f"data.simulator.{key}")
    return SimulatorConfig(**typed)


def from_dict(tables: Mapping, registry: Mapping | None = None) -> Config:
    """A configuration dict (a manifest's) as the tree. With the registry each method's table is
    typed by its class; without (a report, which reads only the core), the tables stay as they are."""
    core = core_from_dict(tables)
    sections, adaptation, method_tables = method_sections(tables, registry)
    return Config(**core, sections=sections, adaptation=adaptation, tables=method_tables)
