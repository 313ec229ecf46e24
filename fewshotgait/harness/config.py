"""Suites: declarative TOML files, resolved as defaults < suite file < --set overrides.

Every key a suite may set exists in the defaults (built from the core's settings and each
discovered method's settings block), so an unknown key or a value of the wrong type is refused
with a message naming it, whatever its source.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path

from fewshotgait.engine import device
from fewshotgait.engine.precision import PRECISIONS
from fewshotgait.errors import ConfigError
from fewshotgait.model import ModelConfig
from fewshotgait.util.toml import tomllib

# report.aggregate, report.interval and report.confusion; fewshotgait/report/tables.py implements them
# (docs/STATISTICS.md: what each means and where each default comes from).
AGGREGATIONS = ("per_condition", "mode_mean", "pooled", "per_task")
INTERVAL_KINDS = ("bootstrap", "t", "paper")
CONFUSION_WEIGHTINGS = ("per_condition", "windows")

def _suites_dir() -> Path:
    try:  # installed (wheel or editable): the package fewshotgait_suites is the folder suites/
        import fewshotgait_suites

        return Path(fewshotgait_suites.__file__).resolve().parent
    except ImportError:  # a source checkout on sys.path without an install
        return Path(__file__).resolve().parents[2] / "suites"


SUITES_DIR = _suites_dir()
PROTOCOLS = ("task", "subject")
ALL_METHODS = ["maml", "fomaml", "ri", "de", "tl", "sft"]


def core_defaults() -> dict:
    from fewshotgait.data.simulator import SimulatorConfig

    simulator = {f.name: f.default for f in dataclasses.fields(SimulatorConfig)}
    model = {f.name: f.default for f in dataclasses.fields(ModelConfig) if f.name not in ("channels", "window")}
    return {
        "suite": {"name": "", "description": ""},
        "data": {"source": "simulator", "window": 100, "seed": 0, "simulator": simulator},
        "run": {
            "methods": list(ALL_METHODS),
            "folds": "all",  # or a list of held-out subjects
            "protocol": "task",
            "repeats": 2,
            "seed": 0,
            "eval_stride": 1,  # score every s-th evaluation window
            "min_evaluation_seconds": 1.0,  # a trial must keep this much to evaluate on
            "calibration_offset": "random",  # or "start": the first seconds of every trial
            "precision": "fp32",  # or "bf16": matrix products under autocast (fewshotgait/engine/precision.py)
            # Which windows a calibration segment gives (docs/PROTOCOL.md): "reach_back" (one window per
            # labelled frame, the first reaching k-1 frames before the segment) or "inside" (only the
            # windows that lie wholly inside the segment: k-1 fewer).
            "calibration_windows": "reach_back",
            # A fine-tune is recorded as diverged beyond these bounds (docs/STATISTICS.md, "Diverged
            # points"): an incline RMSE (deg) on the evaluation windows above diverged_rmse_deg, or a
            # calibration loss above diverged_loss_ratio x the loss at 0 steps. inf: no bound.
            "diverged_rmse_deg": 90.0,
            "diverged_loss_ratio": 10.0,
            # "auto" (CUDA when there is one, else the CPU), "cpu" or "cuda" (fewshotgait/engine/device.py);
            # resolved when the configuration is, so the manifest names the device that ran.
            "device": "auto",
        },
        "grid": {"calibration_seconds": [3.5], "steps": [0, 1, 2, 3, 4]},
        "report": {"s1_steps": 4, "s2_calibration_seconds": 3.5, "s3_calibration_seconds": 3.5, "s3_steps": 4,
                   "confusion_steps": 2,
                   # Within a subject: "per_condition" (pooled within each condition unit, a treadmill
                   # mode x angle x speed or a stair trial, then the mean over units: the weights that
                   # reproduce the paper's Table I accuracy Averages from its Table II), "mode_mean"
                   # (pooled within each mode, then the mean over modes), "pooled" (correct / total over
                   # all its evaluation windows, RMSE pooled over them) or "per_task" (mean of per-trial
                   # values). fewshotgait/report/tables.py, docs/STATISTICS.md.
                   "aggregate": "per_condition",
                   # Across subjects: "bootstrap" (95% percentile, inside the values' range, so accuracy
                   # stays in [0, 1]), "t" (Student-t, symmetric), or "paper" (the paper's: a t-interval over
                   # the pooled subject x unit values, with the across-subject t-interval beside it).
                   # fewshotgait/report/statistics.py, fewshotgait/report/tables.py.
                   "interval": "bootstrap",
                   # Gait-phase confusion: "per_condition" (normalised within each condition unit, then the
                   # mean over units and subjects, as the averages weigh) or "windows" (counts summed).
                   "confusion": "per_condition"},
        "model": model,
        "loss": {"gait": 0.6, "incline": 0.2, "mode": 0.2},
        # What one fine-tuning step is (fewshotgait.method.FineTuning; the paper does not say):
        # "mean" one full-batch SGD update on the mean loss, "sum" on the summed loss, "minibatch" one
        # epoch of mini-batch SGD with `batch_size` windows per batch (200: the paper's stated batch
        # size, Sec. IV; folders before it hold 32). Every method's <name>.bn_stats sets its BatchNorm
        # statistics ("calibration" or "running"); MAML's inner step follows `step` by default.
        # "sum" is the default: the only reading under which the paper's stated RI and SFT lrs move the
        # model at all, chosen by the step-rule study's criterion written before it ran
        # (docs/results/2026-12-18-step-rule-study.md). Folders before it hold "mean".
        "finetune": {"step": "sum", "batch_size": 200},
        # `fewshotgait tune-lr` (`docs/TUNING.md`; the code: fewshotgait/tuning/).
        "tune": {
            "budget": 12,  # probes in all: the first `initial_points` random, the rest guided
            "initial_points": 3,  # stratified random probes over log10(lr) before the GP guides
            "xi": 0.01,  # expected-improvement exploration margin (objective units)
            "incline_weight": 0.0,  # objective -= weight * incline RMSE (deg, capped at 90)
            "outer_folds": 0,  # 0: every fold of run.folds; N: the first N of them
            "validation_subjects": 1,  # inner validation subjects per outer fold
            "repeats": 1,  # calibration draws per validation subject and probe
            "use_tuned": True,  # `run` uses a matching registered tuned lr (results/tuned/)
            # What tune-lr searches: "lr" (the fine-tuning lr), "inner_lr" (MAML/FOMAML's alpha) or
            # "meta_lr" (their beta); the last two meta-train at every probe (the fine-tuning lr follows
            # alpha only where <method>.lr = "inner_lr").
            "parameter": "lr",
            "meta_epochs": 0,  # > 0: meta-epochs inside tuning for parameter = "inner_lr"/"meta_lr" (cheaper probes)
            # What `reproduce` tunes on inner folds, run in the order alpha, beta, lr (docs/REPRODUCING.md).
            "reproduce": ["inner_lr", "meta_lr", "lr"],
        },
    }


# Keys added after run folders and tuned files already existed, with the value that behaves as
# their absence: a configuration hashes without them when they hold it, so those folders still
# resume and those tuned lrs still match. run.device is hashed once resolved: a CPU run hashes as
# before it existed, a CUDA run (whose records differ in their low bits) differently.
LATER_KEYS = {("run", "precision"): "fp32", ("run", "device"): "cpu", ("report", "aggregate"): "pooled",
              ("report", "interval"): "bootstrap", ("report", "confusion"): "windows",
              ("run", "calibration_windows"): "reach_back",
              # Before the bounds a finite fine-tune was never diverged: no bound.
              ("run", "diverged_rmse_deg"): math.inf, ("run", "diverged_loss_ratio"): math.inf,
              ("tune", "reproduce"): ["inner_lr", "meta_lr", "lr"],  # no record depends on it
              # MAML/FOMAML before issue 21: Adam on meta-batches, random support and query, the query
              # normalised with its own statistics.
              **{(section, key): value for section in ("maml", "fomaml")
                 for key, value in (("outer", "adam"), ("support", "random"), ("query_bn", "own"))}}
CALIBRATION_WINDOWS = ("reach_back", "inside")
# tune.parameter: what tune-lr can search, in the order reproduce tunes them (alpha, beta, then the
# fine-tuning lr); tuning one uses the registered values of those before it.
TUNED_PARAMETERS = ("inner_lr", "meta_lr", "lr")


# Built-in methods added after run folders and tuned files already existed (issue 24). Their settings
# sections are in every resolved configuration (the defaults hold every discovered method's), but
# enter its hash only where run.methods lists the method (or for_hashing's `keep` names it: tune-lr's
# tuned method), so those folders still resume and those tuned lrs still match.
LATER_METHODS = ("anil", "metasgd", "reptile", "maml_lslr")


def for_hashing(config: dict, keep: tuple[str, ...] = ()) -> dict:
    """A copy of `config` without the LATER_KEYS that hold their neutral value, nor the sections of
    LATER_METHODS that neither run.methods nor `keep` names."""
    hashed = copy.deepcopy(config)
    listed = set(hashed.get("run", {}).get("methods", [])) | set(keep)
    for name in LATER_METHODS:
        if name not in listed:
            hashed.pop(name, None)
    for (section, key), neutral in LATER_KEYS.items():
        if hashed.get(section, {}).get(key, neutral) == neutral:
            hashed.get(section, {}).pop(key, None)
    for section in hashed.values():
        # `<m>.lr = "inner_lr"` (fine-tune at the value of that key) was written null before it had a name.
        if isinstance(section, dict) and isinstance(section.get("lr"), str):
            section["lr"] = None
    simulator = hashed.get("data", {}).get("simulator")
    if isinstance(simulator, dict):  # the clean preset hashes as the simulator before presets
        from fewshotgait.data.simulator import for_hashing as simulator_for_hashing

        hashed["data"]["simulator"] = simulator_for_hashing(simulator)
    return hashed


def defaults(registry: dict) -> dict:
    """Core defaults plus each usable method's settings block and fine-tuning lr."""
    resolved = core_defaults()
    for name, entry in registry.items():
        method = entry.method
        if method is None:
            continue
        if method.settings_section:
            section = resolved.setdefault(method.settings_section, {})
            for key, value in method.settings_defaults.items():
                section.setdefault(key, value)
        section = resolved.setdefault(name, {})
        if method.fine_tunes:
            # The string `lr_follows` names the reading "the lr is that settings key's value" (see lr_of).
            section["lr"] = float(method.default_lr)
        section["bn_stats"] = getattr(method, "default_bn_stats", "running")
    return resolved


def lr_of(config: dict, name: str, method) -> float:
    """The fine-tuning lr of method `name`: `<name>.lr`, or the value of the settings key it follows
    where `<name>.lr` names that key (MAML: "inner_lr") or is null (folders written before the name)."""
    if not method.fine_tunes:
        return 0.0
    if lr_origin(config, name, method):
        return float(config[method.settings_section][method.lr_follows])
    return float(config[name]["lr"])


def lr_origin(config: dict, name: str, method) -> str | None:
    """'<section>.<key>' when the lr of `name` follows a setting, else None."""
    follows = getattr(method, "lr_follows", None)
    if method.fine_tunes and follows and config[name].get("lr") in (None, follows):
        return f"{method.settings_section}.{follows}"
    return None


def pretraining_settings(config: dict, method) -> dict:
    """The method's settings block as its pre-training reads it. An inner step that follows the
    fine-tuning step (inner_step = "finetune") becomes that rule; "minibatch" gets the batch size
    (inner_batch_size) or, where one batch holds the whole support set, becomes the mean rule it equals."""
    settings = dict(config.get(method.settings_section, {}))
    if settings.get("inner_step") == "finetune":
        settings["inner_step"] = config["finetune"]["step"]
    if settings.get("inner_step") == "minibatch":
        batch = config["finetune"]["batch_size"]
        if batch >= settings.get("n_support", batch):
            settings["inner_step"] = "mean"
        else:
            settings["inner_batch_size"] = batch
    return settings


def list_suites(directory: Path = SUITES_DIR) -> dict[str, Path]:
    return {p.stem: p for p in sorted(directory.glob("*.toml"))}


def suite_descriptions(directory: Path = SUITES_DIR) -> dict[str, tuple[str, str | None]]:
    """Per declared suite: (its suite.description, None), or ("", the TOML error) for a broken file."""
    out = {}
    for name, path in list_suites(directory).items():
        try:
            out[name] = (tomllib.loads(path.read_text()).get("suite", {}).get("description", ""), None)
        except tomllib.TOMLDecodeError as exc:
            out[name] = ("", str(exc))
    return out


def read_suite(name_or_path: str, directory: Path = SUITES_DIR) -> tuple[dict, Path]:
    path = Path(name_or_path)
    if not (path.suffix == ".toml" and path.is_file()):
        suites = list_suites(directory)
        if name_or_path not in suites:
            raise ConfigError(f"unknown suite {name_or_path!r} (available: {', '.join(suites)}; or a path to a .toml file)")
        path = suites[name_or_path]
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")), path
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def parse_assignment(text: str) -> tuple[list[str], object]:
    """'maml.meta_epochs=50' -> (['maml', 'meta_epochs'], 50); values are TOML, bare words are strings."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. maml.meta_epochs=50")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw[:1] in "[{" and raw:
            # What a shell leaves of an unquoted list ([S01,S02] for ['S01','S02']): never a string.
            raise ConfigError(f"--set {text!r}: {raw!r} starts like a TOML list or table but is not valid"
                              " TOML; quote strings inside it and the whole argument,"
                              f" e.g. --set \"{key.strip()}=['S01','S02']\"") from None
        value = raw
    return key.strip().split("."), value


def _check_type(where: str, default, value):
    if where.endswith(".lr") and isinstance(value, str):
        return value  # a method's lr may name the key it follows (validate checks which)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(default, tuple):  # dataclass fields: TOML gives lists
        return tuple(_check_type(where, list(default), value))
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if default:
            return [_check_type(f"{where}[{i}]", default[0], v) for i, v in enumerate(value)]
        return value
    if isinstance(default, str):
        if where == "run.folds" and isinstance(value, list) and all(isinstance(v, str) for v in value):
            return value
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if default is None:
        return value
    raise ConfigError(f"{where}: unsupported value {value!r}")


def merge(base: dict, layer: dict, source: str, prefix: str = "") -> dict:
    """base updated with layer; every key of layer must exist in base with a compatible type."""
    out = copy.deepcopy(base)
    for key, value in layer.items():
        where = f"{prefix}{key}"
        if key not in out:
            known = ", ".join(sorted(out))
            raise ConfigError(f"{source}: unknown key {where!r} (known here: {known})")
        if isinstance(out[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: {where!r} is a table of settings, got {value!r}")
            out[key] = merge(out[key], value, source, f"{where}.")
        else:
            try:
                out[key] = _check_type(where, out[key], value)
            except ConfigError as exc:
                raise ConfigError(f"{source}: {exc}") from None
    return out


def nest(path: list[str], value) -> dict:
    layer: dict = value
    for part in reversed(path):
        layer = {part: layer}
    return layer


def resolve(suite: dict, overrides: list[str], registry: dict, source: str = "suite") -> dict:
    """The fully resolved configuration: defaults < suite < --set, then checked."""
    config = merge(defaults(registry), suite, source)
    layers = [suite]
    for text in overrides:
        path, value = parse_assignment(text)
        layers.append(nest(path, value))
        config = merge(config, layers[-1], f"--set {text}")
    _apply_simulator_preset(config, layers)
    config["run"]["device"] = device.resolve(config["run"]["device"])  # "auto" -> the device this machine has
    validate(config, registry)
    return config


def _apply_simulator_preset(config: dict, layers: list[dict]) -> None:
    """[data.simulator] keys no layer set take the value of the chosen preset (explicit beats
    preset), so the resolved config, and with it the manifest, holds the effective values."""
    from fewshotgait.data.simulator import apply_preset

    explicit: set[str] = set()
    for layer in layers:
        table = layer.get("data", {}) if isinstance(layer, dict) else {}
        table = table.get("simulator", {}) if isinstance(table, dict) else {}
        explicit.update(table if isinstance(table, dict) else {})
    config["data"]["simulator"] = apply_preset(config["data"]["simulator"], explicit)


def validate_run(run: dict) -> None:
    """The [run] section's values (methods are checked against the registry in validate)."""
    if run["protocol"] not in PROTOCOLS:
        raise ConfigError(f"run.protocol: expected one of {', '.join(PROTOCOLS)}, got {run['protocol']!r}")
    if run["calibration_offset"] not in ("random", "start"):
        raise ConfigError(f"run.calibration_offset: expected 'random' or 'start', got {run['calibration_offset']!r}")
    if run["precision"] not in PRECISIONS:
        raise ConfigError(f"run.precision: expected one of {', '.join(PRECISIONS)}, got {run['precision']!r}")
    if run["calibration_windows"] not in CALIBRATION_WINDOWS:
        raise ConfigError(f"run.calibration_windows: expected one of {', '.join(CALIBRATION_WINDOWS)},"
                          f" got {run['calibration_windows']!r}")
    for key in ("diverged_rmse_deg", "diverged_loss_ratio"):
        if not run[key] > 0:  # inf (no bound) passes; nan does not
            raise ConfigError(f"run.{key}: must be a number > 0 (inf: no bound), got {run[key]!r}")
    if not run["diverged_loss_ratio"] > 1:
        raise ConfigError("run.diverged_loss_ratio: must be > 1 (a ratio <= 1 calls every fine-tune that does not"
                          f" lower the calibration loss diverged), got {run['diverged_loss_ratio']!r}")
    if run["repeats"] < 1:
        raise ConfigError(f"run.repeats: must be at least 1, got {run['repeats']}")
    if run["eval_stride"] < 1:
        raise ConfigError(f"run.eval_stride: must be at least 1, got {run['eval_stride']}")


def validate(config: dict, registry: dict) -> None:
    run, grid = config["run"], config["grid"]
    validate_run(run)
    if config["report"]["aggregate"] not in AGGREGATIONS:
        raise ConfigError(f"report.aggregate: expected one of {', '.join(AGGREGATIONS)},"
                          f" got {config['report']['aggregate']!r}")
    if config["report"]["interval"] not in INTERVAL_KINDS:
        raise ConfigError(f"report.interval: expected one of {', '.join(INTERVAL_KINDS)},"
                          f" got {config['report']['interval']!r}")
    if config["report"]["confusion"] not in CONFUSION_WEIGHTINGS:
        raise ConfigError(f"report.confusion: expected one of {', '.join(CONFUSION_WEIGHTINGS)},"
                          f" got {config['report']['confusion']!r}")
    if not run["methods"]:
        raise ConfigError("run.methods: no method to run")
    for name in run["methods"]:
        # A registered but broken plugin is accepted here: its cells are recorded as failed.
        if name not in registry:
            usable = ", ".join(sorted(n for n, e in registry.items() if e.method is not None))
            raise ConfigError(f"run.methods: unknown method {name!r} (available: {usable})")
    if len(set(run["methods"])) != len(run["methods"]):
        raise ConfigError(f"run.methods: a method is listed twice: {run['methods']}")
    if not grid["steps"] or any(s < 0 for s in grid["steps"]):
        raise ConfigError(f"grid.steps: need one or more step counts >= 0, got {grid['steps']}")
    if not grid["calibration_seconds"] or any(c <= 0 for c in grid["calibration_seconds"]):
        raise ConfigError(f"grid.calibration_seconds: need one or more lengths > 0, got {grid['calibration_seconds']}")
    if config["data"]["window"] < 2:
        raise ConfigError(f"data.window: must be at least 2 frames, got {config['data']['window']}")
    from fewshotgait.training import BN_STATS, STEP_RULES

    for name in run["methods"]:
        section = config.get(name, {})
        lr = section.get("lr")
        follows = getattr(registry[name].method, "lr_follows", None)
        if isinstance(lr, str) and lr != follows:
            reading = f", or {follows!r} (fine-tune at {name}.{follows})" if follows else ""
            raise ConfigError(f"{name}.lr: must be a number > 0{reading}, got {lr!r}")
        if lr is not None and not isinstance(lr, str) and \
                (isinstance(lr, bool) or not isinstance(lr, (int, float)) or not lr > 0):
            raise ConfigError(f"{name}.lr: must be a number > 0, got {lr!r}")
        if "bn_stats" in section and section["bn_stats"] not in BN_STATS:
            raise ConfigError(f"{name}.bn_stats: expected one of {', '.join(BN_STATS)}, got {section['bn_stats']!r}")
        validate_meta_settings(name, section)
        method = registry[name].method
        if method is not None and "step_sizes_as" in config.get(method.settings_section, {}) and \
                pretraining_settings(config, method).get("inner_step") == "minibatch":
            # Learned step sizes (Meta-SGD, LSLR) belong to full-batch inner steps (engine.metagrad).
            raise ConfigError(f"{method.settings_section}.inner_step: {name} meta-learns step sizes of full-batch"
                              " inner steps, and the inner step resolves to 'minibatch' (finetune.step); set"
                              f" {method.settings_section}.inner_step to 'mean' or 'sum'")
    finetune = config["finetune"]
    if finetune["step"] not in STEP_RULES:
        raise ConfigError(f"finetune.step: expected one of {', '.join(STEP_RULES)}, got {finetune['step']!r}")
    if finetune["batch_size"] < 1:
        raise ConfigError(f"finetune.batch_size: must be at least 1, got {finetune['batch_size']}")
    tune = config["tune"]
    for key, low in (("budget", 1), ("initial_points", 1), ("outer_folds", 0), ("validation_subjects", 1),
                     ("repeats", 1)):
        if tune[key] < low:
            raise ConfigError(f"tune.{key}: must be at least {low}, got {tune[key]}")
    if tune["parameter"] not in TUNED_PARAMETERS:
        raise ConfigError(f"tune.parameter: expected one of {', '.join(TUNED_PARAMETERS)}, got {tune['parameter']!r}")
    unknown = [p for p in tune["reproduce"] if p not in TUNED_PARAMETERS]
    if unknown or len(set(tune["reproduce"])) != len(tune["reproduce"]):
        raise ConfigError(f"tune.reproduce: a list of distinct parameters among {', '.join(TUNED_PARAMETERS)},"
                          f" got {tune['reproduce']!r}")
    if tune["meta_epochs"] < 0:
        raise ConfigError(f"tune.meta_epochs: must be >= 0, got {tune['meta_epochs']}")
    for key in ("xi", "incline_weight"):
        if not tune[key] >= 0:
            raise ConfigError(f"tune.{key}: must be >= 0, got {tune[key]}")


def validate_meta_settings(name: str, section: dict) -> None:
    """MAML-style settings (training.MAML_DEFAULTS) where the section has them."""
    from fewshotgait.training import INNER_PARAMS, STEP_SIZES_AS
    from fewshotgait.training import INNER_STEPS, OUTERS, QUERY_BNS, SUPPORTS

    for key, allowed in (("inner_step", INNER_STEPS), ("outer", OUTERS), ("support", SUPPORTS),
                         ("query_bn", QUERY_BNS), ("inner_params", INNER_PARAMS), ("step_sizes_as", STEP_SIZES_AS)):
        if key in section and section[key] not in allowed:
            raise ConfigError(f"{name}.{key}: expected one of {', '.join(allowed)}, got {section[key]!r}")


def resolve_run(suite: str, overrides: list[str], data_dir: str | None, seed: int | None, registry: dict) -> dict:
    """The configuration of a `run` or `tune-lr` command: a suite (name or path) with its --set,
    --data and --seed options, resolved and checked."""
    suite_config, path = read_suite(suite)
    extra = list(overrides)
    if seed is not None:
        extra.append(f"run.seed={seed}")
    if data_dir is not None:
        extra.append(f"data.source={json.dumps(str(Path(data_dir).resolve()))}")
    config = resolve(suite_config, extra, registry, source=str(path))
    config["suite"]["name"] = config["suite"]["name"] or path.stem
    return config
