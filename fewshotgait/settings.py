"""Typed settings: each section of a configuration is a frozen dataclass whose fields carry their
default, where that default comes from, what the field changes, and its checks.

    @dataclass(frozen=True)
    class ReptileSettings(Settings):
        meta_epochs: int = setting(200, source="this package's MAML budget", affects="pretraining",
                                   at_least=0, inherit="meta_epochs")

- `source`: where the default comes from, in words (`--print-config` prints it beside the value).
- `affects`: what a change of the field changes, which is what decides the identities derived from
  a configuration (fewshotgait.config.identity): "pretraining" (a pre-trained model, and so every
  record after it), "records" (the records, not the pre-trained models), "report" (only how records
  become tables), "tuning" (what tune-lr searches and scores), "none" (nothing computed: a label, a
  budget that a resumed search may extend).
- `choices`, `at_least`, `above`: the checks every field gets the same one-line error for; a class
  adds rules across its fields in `check`.
- `inherit`: the [meta] key whose value the field takes when no layer sets it (suite-level budgets
  that every meta-learner inherits, fewshotgait.config.sections.MetaBudget).
- `settable=False`: derived by the resolver (e.g. a mini-batch size from [finetune]), never set.

The resolver (fewshotgait.config.resolve) turns TOML tables into instances with `updated` (types,
one line per error), then calls `validate` once. Methods declare such a class (Method.settings) and a plugin's
settings are checked, defaulted and printed exactly as a built-in's. A plugin that still declares a
plain dict (the older `settings_defaults`) gets a `DictSettings`, typed by its defaults' types.
"""
from __future__ import annotations

import dataclasses
import functools
import types
import typing
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field

from fewshotgait.errors import ConfigError

AFFECTS = ("pretraining", "records", "report", "tuning", "none")


def setting(default, *, source: str = "", affects: str = "records", choices: tuple | None = None,
            at_least: float | None = None, above: float | None = None, inherit: str | None = None,
            settable: bool = True, doc: str = ""):
    """A dataclass field with its source, what it affects and its checks (module docstring)."""
    if affects not in AFFECTS:
        raise ValueError(f"affects must be one of {AFFECTS}, got {affects!r}")
    if isinstance(default, (list, dict, set)):
        raise TypeError("a setting's default must be immutable: use a tuple")
    return field(default=default, metadata={"source": source, "affects": affects, "choices": choices,
                                            "at_least": at_least, "above": above, "inherit": inherit,
                                            "settable": settable, "doc": doc})


def meta(f: dataclasses.Field, key: str, default=None):
    """A field's setting metadata (fields declared without `setting` have none: records, no checks)."""
    return f.metadata.get(key, {"affects": "records", "settable": True}.get(key, default))


@functools.lru_cache(maxsize=None)
def type_hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _kind(value) -> str:
    return "true or false" if isinstance(value, bool) else repr(value)


def coerce(value, hint, where: str):
    """`value` (as TOML or JSON gives it) as the type `hint` says: lists become tuples, integers
    floats where a float is wanted; anything else is one ConfigError naming `where`."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        problem = None
        for option in (o for o in options if o is not type(None)):
            try:
                return coerce(value, option, where)
            except ConfigError as exc:
                problem = problem or exc
        raise problem
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if hint is type(None):
        if value is not None:
            raise ConfigError(f"{where}: expected nothing, got {value!r}")
        return None
    if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(value, hint):
        return value
    if hint is typing.Any:
        return value
    raise ConfigError(f"{where}: unsupported value {value!r}")


def coerce_like(value, default, where: str):
    """`value` typed as `default` is (a DictSettings key: no annotation, only the default's type)."""
    if isinstance(default, bool):
        return coerce(value, bool, where)
    if isinstance(default, float):
        return coerce(value, float, where)
    if isinstance(default, int):
        return coerce(value, int, where)
    if isinstance(default, str):
        return coerce(value, str, where)
    if isinstance(default, (tuple, list)):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return tuple(coerce_like(v, default[0], f"{where}[{i}]") for i, v in enumerate(value)) if default else tuple(value)
    return value


@dataclass(frozen=True)
class Settings:
    """The base of every settings section: typed, frozen, checked once by the resolver."""

    @classmethod
    def settable(cls) -> list[dataclasses.Field]:
        return [f for f in dataclasses.fields(cls) if meta(f, "settable")]

    def updated(self, table: Mapping, where: str) -> Settings:
        """A copy with `table`'s keys set, each typed; an unknown or derived key is refused, naming
        the keys that are known."""
        known = {f.name for f in self.settable()}
        hints = type_hints(type(self))
        values = {}
        for key, value in table.items():
            if key not in known:
                raise ConfigError(f"unknown key {f'{where}.{key}'!r} (known here: {', '.join(sorted(known))})")
            values[key] = coerce(value, hints[key], f"{where}.{key}")
        return dataclasses.replace(self, **values) if values else self

    def validate(self, where: str) -> None:
        """Every field's own checks (choices, at_least, above), then the class's rules (`check`)."""
        for f in dataclasses.fields(self):
            check_value(getattr(self, f.name), f, f"{where}.{f.name}")
        self.check(where)

    def check(self, where: str) -> None:
        """Rules across fields (a subclass's); raise ConfigError with `where.<key>: ...`."""

    def to_dict(self) -> dict:
        """The section as TOML and JSON hold it (tuples as lists; an unset derived field left out)."""
        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)
                if meta(f, "settable") or getattr(self, f.name) is not None}

    def replace(self, **changes) -> Settings:
        return dataclasses.replace(self, **changes)

    def field_meta(self, key: str, what: str):
        """One field's setting metadata (its source, affects, inherit, ...)."""
        return meta(next(f for f in dataclasses.fields(self) if f.name == key), what)

    def for_pretraining(self, finetune) -> Settings:
        """The settings as pre-training reads them, given the suite's [finetune] section (a rule that
        follows it, such as MAML's inner_step = "finetune", resolved); `self` where nothing follows."""
        return self

    def __getitem__(self, key: str):
        # Plugins written against the dict settings of before (context.settings["n_support"]) keep working.
        warnings.warn(f"settings[{key!r}] is deprecated: settings are typed, read settings.{key}",
                      DeprecationWarning, stacklevel=2)
        try:
            return getattr(self, key)
        except AttributeError:
            raise KeyError(key) from None


def check_value(value, f: dataclasses.Field, where: str) -> None:
    choices = meta(f, "choices")
    if choices is not None and value is not None and value not in choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    low = meta(f, "at_least")
    if low is not None and value is not None and not value >= low:
        raise ConfigError(f"{where}: must be at least {low:g}, got {value}")
    above = meta(f, "above")
    if above is not None and value is not None and not value > above:
        raise ConfigError(f"{where}: must be a number > {above:g}, got {value!r}")


def plain(value):
    """A value as TOML and JSON hold it: tuples as lists, dataclasses (sections) as tables."""
    if isinstance(value, tuple):
        return [plain(v) for v in value]
    if isinstance(value, Settings):
        return value.to_dict()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    return value


@dataclass(frozen=True)
class DictSettings(Settings):
    """A section declared as a plain dict of defaults (a plugin's older `settings_defaults`), or read
    back from a manifest for a method this installation does not have: each value typed as its
    default is, and read by key as that plugin always read it."""

    values: tuple = ()  # ((key, value), ...): the section, frozen
    defaults: tuple = ()  # the declared defaults, the same way; () for a section only read back

    @classmethod
    def declared(cls, defaults: Mapping) -> DictSettings:
        frozen = tuple((k, _frozen(v)) for k, v in defaults.items())
        return cls(frozen, frozen)

    def updated(self, table: Mapping, where: str) -> DictSettings:
        defaults, values = dict(self.defaults), dict(self.values)
        for key, value in table.items():
            if self.defaults and key not in defaults:
                raise ConfigError(f"unknown key {f'{where}.{key}'!r} (known here: {', '.join(sorted(defaults))})")
            values[key] = coerce_like(value, defaults[key], f"{where}.{key}") if key in defaults else _frozen(value)
        return DictSettings(tuple(values.items()), self.defaults)

    def to_dict(self) -> dict:
        return {k: plain(v) for k, v in self.values}

    def field_meta(self, key: str, what: str):
        return meta(dataclasses.field(), what)

    def __getitem__(self, key: str):
        return dict(self.values)[key]

    def get(self, key: str, default=None):
        return dict(self.values).get(key, default)

    def __contains__(self, key: str) -> bool:
        return key in dict(self.values)

    def keys(self):
        return dict(self.values).keys()

    def __getattr__(self, key: str):
        # Read by attribute too, as the built-in procedures read their typed settings.
        if key.startswith("__") or key in ("values", "defaults"):
            raise AttributeError(key)
        values = dict(object.__getattribute__(self, "values"))
        if key not in values:
            raise AttributeError(key)
        return values[key]


def _frozen(value):
    if isinstance(value, list):
        return tuple(_frozen(v) for v in value)
    if isinstance(value, dict):
        return tuple((k, _frozen(v)) for k, v in value.items())
    return value


__all__ = ["Settings", "DictSettings", "setting", "plain", "meta", "coerce", "coerce_like", "check_value", "AFFECTS",
           "type_hints"]
