"""Method discovery through the entry-point group `fewshotgait.methods`.

Built-ins and plugins are found the same way. A plugin that fails to import or does not satisfy
the interface is listed as broken with the reason; it never stops the host (pluggy's habit).
Set FEWSHOTGAIT_DISABLE_PLUGIN_AUTOLOAD=1 to load only the built-ins (those shipped by the
fewshotgait distribution itself).
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points

from fewshotgait.errors import ConfigError, describe
from fewshotgait.training import interface_problem

GROUP = "fewshotgait.methods"
DISABLE_ENV = "FEWSHOTGAIT_DISABLE_PLUGIN_AUTOLOAD"
BUILTIN_DISTRIBUTION = "fewshotgait"


@dataclass
class MethodEntry:
    name: str
    package: str  # the distribution that registered it
    version: str
    target: str  # "module:attribute"
    method: object | None = None
    error: str | None = None

    @property
    def description(self) -> str:
        return self.method.description if self.method is not None else ""

    @property
    def source(self) -> str:
        """The paper the method follows (the optional Method.source; "" where a plugin has none)."""
        return str(getattr(self.method, "source", "") or "") if self.method is not None else ""

    @property
    def settings_section(self) -> str:
        return str(getattr(self.method, "settings_section", "") or "") if self.method is not None else ""

    def to_json(self) -> dict:
        """`fewshotgait methods --json`: one entry."""
        return {"name": self.name, "package": self.package, "version": self.version,
                "description": self.description, "source": self.source,
                "settings_section": self.settings_section, "target": self.target, "error": self.error}


def _load(ep: EntryPoint, package: str, version: str) -> MethodEntry:
    entry = MethodEntry(ep.name, package, version, ep.value)
    try:
        obj = ep.load()
        if isinstance(obj, type):
            obj = obj()
    except Exception as exc:  # a plugin's failure is reported, never fatal
        entry.error = f"failed to load: {describe(exc)}"
        return entry
    problem = interface_problem(obj)
    if problem:
        entry.error = f"does not satisfy the Method interface: {problem}"
        return entry
    obj.name = ep.name  # the registered name is the name
    entry.method = obj
    return entry


def discover(autoload: bool | None = None) -> dict[str, MethodEntry]:
    """Every registered method by name (broken ones included, with .error set)."""
    if autoload is None:
        autoload = os.environ.get(DISABLE_ENV, "").strip().lower() not in ("1", "true", "yes")
    found: dict[str, MethodEntry] = {}
    seen: set[tuple[str, str, str]] = set()
    for ep in sorted(entry_points(group=GROUP), key=lambda e: (e.dist.name != BUILTIN_DISTRIBUTION if e.dist else True, e.name)):
        package = ep.dist.metadata["Name"] if ep.dist else "?"
        version = ep.dist.version if ep.dist else "?"
        key = (ep.name, ep.value, package)
        if key in seen:  # the same distribution seen twice (e.g. an editable install) is one
            continue
        seen.add(key)
        if not autoload and package != BUILTIN_DISTRIBUTION:
            continue
        if ep.name in found:
            if found[ep.name].package == package and found[ep.name].target == ep.value:
                continue
            clash = MethodEntry(ep.name, package, version, ep.value,
                                error=f"name already registered by {found[ep.name].package}")
            found[f"{ep.name} ({package})"] = clash
            continue
        found[ep.name] = _load(ep, package, version)
    check_sections(found)
    return found


def _declared(method):
    """What a method declares for its settings section: its Settings class, its older dict, or None."""
    declared = getattr(method, "settings", None)
    return declared if declared is not None else (dict(getattr(method, "settings_defaults", {}) or {}) or None)


def section_conflict(method, first, first_name: str) -> str | None:
    """Why `method`'s declaration of a settings section that `first_name` declared first (as `first`)
    cannot share it, or None: the same class, or an older dict of that class's very defaults."""
    mine = _declared(method)
    if mine is None or mine is first:
        return None
    if isinstance(mine, dict) and isinstance(first, type) and mine == first().to_dict():
        return None  # a plugin written against the dict of before, e.g. SUPERVISED_DEFAULTS
    if isinstance(mine, dict) and isinstance(first, dict) and mine == first:
        return None
    what = first.__name__ if isinstance(first, type) else "a dict of defaults"
    return (f"its settings section {method.settings_section!r} is already declared by {first_name} as {what},"
            " and this method declares it differently; use a section of its own (settings_section)")


def check_sections(found: dict[str, MethodEntry]) -> None:
    """Mark broken, with the reason, a method whose settings section clashes: declared differently
    from the method that declared it first, or holding `lr` / `bn_stats` in a table of the method's own
    name (those keys are its fine-tuning lr and BatchNorm statistics there)."""
    first: dict[str, tuple] = {}
    for name, entry in found.items():
        method = entry.method
        if method is None:
            continue
        section = getattr(method, "settings_section", "") or ""
        declared = _declared(method)
        if declared is None:
            continue
        keys = set(declared) if isinstance(declared, dict) else {f.name for f in dataclasses.fields(declared)}
        if section == name and keys & {"lr", "bn_stats"}:
            entry.method, entry.error = None, (f"does not satisfy the Method interface: its settings declare"
                                               f" {sorted(keys & {'lr', 'bn_stats'})} in the table {name!r}, where"
                                               " they are its fine-tuning lr and BatchNorm statistics")
            continue
        if section in first:
            problem = section_conflict(method, first[section][1], first[section][0])
            if problem:
                entry.method, entry.error = None, f"does not satisfy the Method interface: {problem}"
            continue
        first[section] = (name, declared)


def get_method(name: str, registry: dict[str, MethodEntry] | None = None):
    registry = discover() if registry is None else registry
    entry = registry.get(name)
    if entry is None:
        usable = ", ".join(sorted(n for n, e in registry.items() if e.method is not None))
        raise ConfigError(f"unknown method {name!r} (available: {usable})")
    if entry.method is None:
        raise ConfigError(f"method {name!r} from {entry.package} is broken: {entry.error}")
    return entry.method
