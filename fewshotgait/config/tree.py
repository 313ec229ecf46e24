"""The resolved configuration: one frozen tree of typed sections (fewshotgait.config.sections, the
model's and the loss's, and each method's own), what every layer below the command line takes.

    config.run.methods, config.grid.steps, config.finetune.step    # core sections, as attributes
    config.settings_of(method)                                     # a method's settings (its class)
    config.adaptation_of("maml").bn_stats, config.lr_of("maml", method)

`to_dict` gives the plain nested dict a manifest stores and `--print-config` prints (each method's
table holds its settings and its lr and bn_stats, as a suite file writes them);
fewshotgait.config.stored.from_dict reads one back (fewshotgait.config.upgrade brings an older
manifest to the current schema first).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

from fewshotgait.config.sections import (
    Adaptation,
    DataSettings,
    FineTuneSettings,
    GridSettings,
    MetaBudget,
    ReportSettings,
    RunSettings,
    SuiteInfo,
    TuneSettings,
)
from fewshotgait.model import LossWeights, ModelSettings
from fewshotgait.settings import Settings

# The core tables in the order a suite file, a manifest and --print-config write them.
CORE = ("suite", "data", "run", "grid", "report", "model", "loss", "finetune", "tune", "meta")
CORE_TYPES = {"suite": SuiteInfo, "data": DataSettings, "run": RunSettings, "grid": GridSettings,
              "report": ReportSettings, "model": ModelSettings, "loss": LossWeights, "finetune": FineTuneSettings,
              "tune": TuneSettings, "meta": MetaBudget}
ADAPTATION_KEYS = ("lr", "bn_stats")  # the keys of a method's table that are its Adaptation


class Sections(Mapping):
    """A frozen, ordered, picklable name -> section mapping."""

    def __init__(self, items=()):
        self._items = tuple(items.items() if isinstance(items, Mapping) else items)
        self._index = dict(self._items)

    def __getitem__(self, key):
        return self._index[key]

    def __iter__(self) -> Iterator:
        return (k for k, _ in self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __eq__(self, other) -> bool:
        return isinstance(other, Sections) and self._items == other._items

    def __hash__(self) -> int:
        return hash(self._items)

    def __repr__(self) -> str:
        return f"Sections({dict(self._items)!r})"

    def __reduce__(self):
        return (Sections, (self._items,))

    def replace(self, key, value) -> Sections:
        """A copy with `key` set to `value` (added at the end if new)."""
        if key in self._index:
            return Sections((k, value if k == key else v) for k, v in self._items)
        return Sections((*self._items, (key, value)))


@dataclass(frozen=True)
class MethodTable:
    """What the tree knows of a discovered method: the settings section it reads (shared by methods
    whose pre-training is the same: DE, TL and SFT read "supervised")."""

    section: str


@dataclass(frozen=True)
class Config:
    suite: SuiteInfo = SuiteInfo()
    data: DataSettings = DataSettings()
    run: RunSettings = RunSettings()
    grid: GridSettings = GridSettings()
    report: ReportSettings = ReportSettings()
    model: ModelSettings = ModelSettings()
    loss: LossWeights = LossWeights()
    finetune: FineTuneSettings = FineTuneSettings()
    tune: TuneSettings = TuneSettings()
    meta: MetaBudget = MetaBudget()
    sections: Sections = Sections()  # settings section name -> its Settings (the method's class)
    adaptation: Sections = Sections()  # method name -> its Adaptation
    tables: Sections = Sections()  # method name -> MethodTable
    # (table, ..., key) -> where the value came from: "default", "suite", "--set", "[meta]", "tuned <file>";
    # for --print-config. Not compared: two configurations with the same values are the same.
    origins: Sections = field(default=Sections(), compare=False, repr=False)

    # ------------------------------------------------------------------------------ reading
    def settings_of(self, method) -> Settings:
        """The settings a method reads (its section's), or empty Settings() for one without."""
        section = getattr(method, "settings_section", "") or ""
        return self.sections.get(section, Settings())

    def section_name(self, name: str) -> str:
        table = self.tables.get(name)
        return table.section if table is not None else ""

    def setting_names(self, name: str) -> set[str]:
        """The keys of the settings section method `name` reads (empty for a method without one)."""
        section = self.sections.get(self.section_name(name))
        return set(section.to_dict()) if section is not None else set()

    def adaptation_of(self, name: str) -> Adaptation:
        return self.adaptation.get(name, Adaptation())

    def lr_follows(self, name: str) -> str | None:
        """'<section>.<key>' when method `name` fine-tunes at the value of a settings key, else None."""
        lr = self.adaptation_of(name).lr
        return f"{self.section_name(name)}.{lr}" if isinstance(lr, str) else None

    def lr_of(self, name: str) -> float:
        """The fine-tuning lr of method `name`: its lr, or the value of the settings key it names
        (MAML's `maml.lr = "inner_lr"`); 0 for a method that does not fine-tune."""
        lr = self.adaptation_of(name).lr
        if lr is None:
            return 0.0
        if isinstance(lr, str):
            return float(getattr(self.sections[self.section_name(name)], lr))
        return float(lr)

    def origin(self, *path: str) -> str:
        return self.origins.get(tuple(path), "default")

    # ---------------------------------------------------------------------------- changing
    def replace(self, **changes) -> Config:
        """A copy with whole core sections replaced (config.replace(grid=config.grid.replace(...)))."""
        return dataclasses.replace(self, **changes)

    def with_section(self, section: str, settings: Settings, origin: str | None = None, keys=()) -> Config:
        origins = self.origins
        for key in keys if origin else ():
            origins = origins.replace((section, key), origin)
        return dataclasses.replace(self, sections=self.sections.replace(section, settings), origins=origins)

    def with_lr(self, name: str, lr: float, origin: str | None = None) -> Config:
        adaptation = self.adaptation_of(name).replace(lr=float(lr))
        origins = self.origins.replace((name, "lr"), origin) if origin else self.origins
        return dataclasses.replace(self, adaptation=self.adaptation.replace(name, adaptation), origins=origins)

    # ------------------------------------------------------------------------------- as data
    def to_dict(self) -> dict:
        """The nested dict of a suite file: core tables, then each method's table (its settings
        section and its lr / bn_stats; a shared section once, before the first method reading it)."""
        out = {name: getattr(self, name).to_dict() for name in CORE}
        for name, table in self.method_tables().items():
            out[name] = table
        return out

    def method_tables(self) -> dict[str, dict]:
        out: dict[str, dict] = {}
        for name, table in self.tables.items():
            if table.section and table.section in self.sections and table.section not in out:
                out[table.section] = self.sections[table.section].to_dict()
            out.setdefault(name, {}).update(self.adaptation_of(name).to_dict())
        for section, settings in self.sections.items():  # read back for a method not installed here
            out.setdefault(section, settings.to_dict())
        return out
