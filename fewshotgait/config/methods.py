"""Each discovered method's part of a configuration: its settings section (an instance of the class it
declares, Method.settings), its Adaptation (lr, bn_stats) and which section it reads. The harness
knows no built-in by name: every method, built-in or plugin, enters the tree through here alike."""
from __future__ import annotations

from collections.abc import Mapping

from fewshotgait.config.sections import Adaptation
from fewshotgait.config.tree import ADAPTATION_KEYS, CORE, MethodTable, Sections
from fewshotgait.settings import DictSettings, Settings


def settings_default(method) -> Settings | None:
    """The method's settings section at its defaults: its `settings` class, else a DictSettings of the
    older `settings_defaults` dict, else None (a method without settings, such as RI)."""
    declared = getattr(method, "settings", None)
    if declared is not None:
        return declared()
    defaults = getattr(method, "settings_defaults", None) or {}
    return DictSettings.declared(defaults) if defaults else None


def adaptation_default(method) -> Adaptation:
    """lr = the method's default_lr (None for a method that never fine-tunes), bn_stats its default."""
    lr = float(method.default_lr) if method.default_lr is not None else None
    return Adaptation(lr=lr, bn_stats=getattr(method, "default_bn_stats", "running"))


def default_tables(registry: Mapping) -> tuple[Sections, Sections, Sections]:
    """(settings sections, adaptations, method tables) of every usable method, in registry order. A
    section several methods read (DE, TL and SFT: "supervised") is built from the first; the registry
    refused a method whose declaration of it differs (harness.registry.section_conflict)."""
    sections: dict[str, Settings] = {}
    adaptation: dict[str, Adaptation] = {}
    tables: dict[str, MethodTable] = {}
    for name, entry in registry.items():
        method = entry.method
        if method is None:
            continue
        section = getattr(method, "settings_section", "") or ""
        settings = settings_default(method)
        if settings is not None and section not in sections:
            sections[section] = settings
        adaptation[name] = adaptation_default(method)
        tables[name] = MethodTable(section)
    return Sections(sections), Sections(adaptation), Sections(tables)


def method_sections(tables: Mapping, registry: Mapping | None) -> tuple[Sections, Sections, Sections]:
    """The method tables of a configuration dict (a manifest's), typed by the registry's classes; a table
    no installed method declares stays as it is (DictSettings), and without a registry all do."""
    if registry is None:
        rest = Sections((k, DictSettings(tuple(v.items()))) for k, v in tables.items()
                        if k not in CORE and isinstance(v, Mapping))
        return rest, Sections(), Sections()
    sections, adaptation, method_tables = default_tables(registry)
    for key, table in tables.items():
        if key in CORE or not isinstance(table, Mapping):
            continue
        own = {k: v for k, v in table.items() if k in ADAPTATION_KEYS and key in adaptation}
        rest = {k: v for k, v in table.items() if k not in own}
        if own:
            adaptation = adaptation.replace(key, adaptation[key].updated(own, key))
        if key in sections:
            sections = sections.replace(key, sections[key].updated(rest, key))
        elif rest or key not in adaptation:
            sections = sections.replace(key, DictSettings(tuple(rest.items())))
    return sections, adaptation, method_tables
