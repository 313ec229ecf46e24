"""The recordings contract: a directory of CSV/Parquet frames plus dataset.json, in and out.

Contract (`docs/RECORDINGS.md`, "The file contract"):
- DIR/dataset.json: {"name": str, "fs_hz": number > 0, "channels": [sensor columns, in model-input
  order]}; any other key is kept as metadata.
- DIR/*.csv and DIR/*.parquet: one row per frame; required columns subject, trial, mode, phase,
  incline_deg and one float column per channel; optional speed_mps, time_s. The rows of a trial
  are contiguous and in time order, and a trial lives in one file.

pyarrow reads both formats (multi-threaded CSV parsing, dictionary encoding of the label
columns), which is what makes a paper-scale directory (~3.3 M frames) load in seconds; numpy's
text readers are an order of magnitude slower on mixed string/float rows.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from fewshotgait.data.schema import MODES, OPTIONAL_COLUMNS, PHASES, REQUIRED_COLUMNS, Dataset, Trial
from fewshotgait.errors import DataError, one_line
from fewshotgait.util.atomic import atomic_write_text, atomic_write_with

LABEL_COLUMNS = ("subject", "trial", "mode", "phase")
RECORDING_SUFFIXES = (".csv", ".parquet")


def read_dataset_json(directory: Path) -> dict:
    path = directory / "dataset.json"
    if not path.is_file():
        raise DataError(f"{path}: not found (a recordings directory needs a dataset.json)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DataError(f"{path}: must hold a JSON object, got {type(meta).__name__}")
    name = meta.get("name")
    if not isinstance(name, str) or not name.strip():
        raise DataError(f"{path}: 'name' must be a non-empty string")
    fs_hz = meta.get("fs_hz")
    if isinstance(fs_hz, bool) or not isinstance(fs_hz, (int, float)) or not math.isfinite(fs_hz) or fs_hz <= 0:
        raise DataError(f"{path}: 'fs_hz' must be a number > 0, got {fs_hz!r}")
    channels = meta.get("channels")
    if not isinstance(channels, list) or not channels or not all(isinstance(c, str) and c for c in channels):
        raise DataError(f"{path}: 'channels' must be a non-empty list of sensor column names, got {channels!r}")
    if len(set(channels)) != len(channels):
        raise DataError(f"{path}: 'channels' lists a column twice: {channels!r}")
    clash = sorted(set(channels) & set(REQUIRED_COLUMNS + OPTIONAL_COLUMNS))
    if clash:
        raise DataError(f"{path}: 'channels' may not name label columns: {clash}")
    return meta


def load_recordings(directory: str | Path, min_frames: int = 1) -> Dataset:
    """Load and check a recordings directory; raise DataError naming the first problem found.

    min_frames: the shortest acceptable trial (the window length), so that a trial that cannot
    give a single model input is reported instead of silently dropped.
    """
    directory = Path(directory)
    if not directory.exists():
        raise DataError(f"{directory}: no such directory")
    if not directory.is_dir():
        raise DataError(f"{directory}: not a directory (expected a recordings directory)")
    meta = read_dataset_json(directory)
    channels = tuple(meta["channels"])
    files = sorted(p for p in directory.iterdir() if p.is_file() and p.suffix.lower() in RECORDING_SUFFIXES)
    if not files:
        raise DataError(f"{directory}: no .csv or .parquet recordings found")
    trials: list[Trial] = []
    seen: dict[tuple[str, str], Path] = {}
    for path in files:
        for trial in _trials_from_table(_read_table(path, channels), path, channels, min_frames):
            key = (trial.subject, trial.trial)
            if key in seen:
                raise DataError(
                    f"{path}: trial {trial.subject}/{trial.trial} also appears in {seen[key].name}"
                    " (the rows of a trial must be contiguous, in one file)")
            seen[key] = path
            trials.append(trial)
    extra = {k: v for k, v in meta.items() if k not in ("name", "fs_hz", "channels")}
    return Dataset(name=meta["name"], fs_hz=float(meta["fs_hz"]), channels=channels, trials=trials,
                   metadata=extra)


def _read_table(path: Path, channels: tuple[str, ...]) -> pa.Table:
    float_columns = ("incline_deg",) + OPTIONAL_COLUMNS + channels
    if path.suffix.lower() == ".csv":
        types = {c: pa.string() for c in LABEL_COLUMNS}
        types.update({c: pa.float64() for c in float_columns})
        try:
            table = pacsv.read_csv(
                path, convert_options=pacsv.ConvertOptions(column_types=types, null_values=[""], strings_can_be_null=False))
        except pa.ArrowInvalid as exc:
            raise DataError(f"{path}: malformed CSV: {one_line(exc)}") from None
    else:
        try:
            table = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as exc:
            raise DataError(f"{path}: unreadable Parquet file: {one_line(exc)}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        raise DataError(f"{path}: missing required column {missing[0]!r}")
    missing = [c for c in channels if c not in table.column_names]
    if missing:
        raise DataError(f"{path}: missing channel column {missing[0]!r} (listed in dataset.json 'channels')")
    if table.num_rows == 0:
        raise DataError(f"{path}: no rows")
    return table


def _float_column(table: pa.Table, name: str, path: Path) -> np.ndarray:
    column = table[name]
    if not (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
        raise DataError(f"{path}: column {name!r} must be numeric, found {column.type}")
    if column.null_count:
        row = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
        raise DataError(f"{path} {_row(path, row)}: column {name!r} is empty")
    values = column.to_numpy().astype(np.float64, copy=False)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DataError(f"{path} {_row(path, row)}: column {name!r} is {float(values[row])} (NaN/inf not allowed)")
    return values


def _row(path: Path, row: int) -> str:
    """Name a data row the way a person finds it: CSV counts the header line."""
    if path.suffix.lower() == ".csv":
        return f"row {row + 1} (line {row + 2})"
    return f"row {row + 1}"


def _codes(table: pa.Table, name: str, path: Path, allowed: tuple[str, ...] | None):
    """Dictionary-encode a string column: (codes per row, dictionary values)."""
    column = table[name]
    if column.null_count:
        row = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
        raise DataError(f"{path} {_row(path, row)}: column {name!r} is empty")
    if not pa.types.is_string(column.type) and not pa.types.is_large_string(column.type):
        column = pc.cast(column, pa.string())
    encoded = pc.dictionary_encode(column).combine_chunks()
    codes = encoded.indices.to_numpy().astype(np.int64)
    values = [str(v) for v in encoded.dictionary.to_pylist()]
    for index, value in enumerate(values):
        if value.strip() == "" or (allowed is not None and value not in allowed):
            row = int(np.flatnonzero(codes == index)[0])
            what = "is empty" if value.strip() == "" else f"has unknown label {value!r} (expected one of {', '.join(allowed)})"
            raise DataError(f"{path} {_row(path, row)}: column {name!r} {what}")
    return codes, values


def _trials_from_table(table: pa.Table, path: Path, channels: tuple[str, ...], min_frames: int) -> list[Trial]:
    subject_codes, subjects = _codes(table, "subject", path, None)
    trial_codes, trial_names = _codes(table, "trial", path, None)
    mode_codes, mode_values = _codes(table, "mode", path, MODES)
    phase_codes, phase_values = _codes(table, "phase", path, PHASES)
    mode = np.array([MODES.index(v) for v in mode_values], dtype=np.int8)[mode_codes]
    phase = np.array([PHASES.index(v) for v in phase_values], dtype=np.int8)[phase_codes]
    incline = _float_column(table, "incline_deg", path).astype(np.float32)
    signals = np.stack([_float_column(table, c, path) for c in channels], axis=1).astype(np.float32)
    speed = _float_column(table, "speed_mps", path).astype(np.float32) if "speed_mps" in table.column_names else None
    time_s = _float_column(table, "time_s", path) if "time_s" in table.column_names else None

    key = subject_codes * len(trial_names) + trial_codes
    starts = np.concatenate([[0], np.flatnonzero(np.diff(key)) + 1])
    stops = np.concatenate([starts[1:], [len(key)]])
    run_keys = key[starts]
    unique, first, counts = np.unique(run_keys, return_index=True, return_counts=True)
    if (counts > 1).any():
        k = int(unique[counts > 1][0])
        runs = np.flatnonzero(run_keys == k)
        name = f"{subjects[k // len(trial_names)]}/{trial_names[k % len(trial_names)]}"
        raise DataError(
            f"{path}: rows of trial {name} are not contiguous ({_row(path, int(starts[runs[0]]))}"
            f" to {_row(path, int(stops[runs[0]] - 1))}, then again from {_row(path, int(starts[runs[1]]))})")
    trials = []
    for start, stop, k in zip(starts, stops, run_keys):
        subject, trial = subjects[k // len(trial_names)], trial_names[k % len(trial_names)]
        if stop - start < min_frames:
            raise DataError(f"{path}: trial {subject}/{trial} has {stop - start} frames, shorter than one window"
                            f" ({min_frames} frames)")
        if time_s is not None:
            steps = np.diff(time_s[start:stop])
            if (steps <= 0).any():
                row = int(start + np.flatnonzero(steps <= 0)[0] + 1)
                raise DataError(f"{path} {_row(path, row)}: trial {subject}/{trial} is not in time order (time_s does not increase)")
        trials.append(Trial(
            subject=subject, trial=trial, signals=signals[start:stop], mode=mode[start:stop],
            phase=phase[start:stop], incline_deg=incline[start:stop],
            speed_mps=None if speed is None else speed[start:stop],
            time_s=None if time_s is None else time_s[start:stop], source=str(path)))
    return trials


def trial_table(trials: list[Trial], channels: tuple[str, ...]) -> pa.Table:
    """The contract's row layout for some trials (float32 sensors written exactly)."""
    def column(get, dtype):
        return np.concatenate([get(t) for t in trials]).astype(dtype, copy=False)

    data = {
        "subject": pa.array(np.concatenate([np.full(t.frames, t.subject, dtype=object) for t in trials])),
        "trial": pa.array(np.concatenate([np.full(t.frames, t.trial, dtype=object) for t in trials])),
        "mode": pa.DictionaryArray.from_arrays(column(lambda t: t.mode, np.int32), pa.array(MODES)).cast(pa.string()),
        "phase": pa.DictionaryArray.from_arrays(column(lambda t: t.phase, np.int32), pa.array(PHASES)).cast(pa.string()),
        "incline_deg": column(lambda t: t.incline_deg, np.float32),
    }
    if all(t.speed_mps is not None for t in trials):
        data["speed_mps"] = column(lambda t: t.speed_mps, np.float32)
    if all(t.time_s is not None for t in trials):
        data["time_s"] = column(lambda t: t.time_s, np.float64)
    for index, name in enumerate(channels):
        data[name] = column(lambda t: t.signals[:, index], np.float32)
    return pa.table(data)


def write_recordings(dataset: Dataset, directory: str | Path, fmt: str = "csv") -> list[Path]:
    """Export a dataset in the contract: one file per subject plus dataset.json, each atomically."""
    if fmt not in ("csv", "parquet"):
        raise DataError(f"unknown format {fmt!r} (expected csv or parquet)")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for subject in dataset.subjects:
        table = trial_table(dataset.trials_of(subject), dataset.channels)
        path = directory / f"{subject}.{fmt}"
        if fmt == "csv":
            atomic_write_with(path, lambda tmp: pacsv.write_csv(table, tmp))
        else:
            atomic_write_with(path, lambda tmp: pq.write_table(table, tmp))
        written.append(path)
    meta = {"name": dataset.name, "fs_hz": dataset.fs_hz, "channels": list(dataset.channels), **dataset.metadata}
    atomic_write_text(directory / "dataset.json", json.dumps(meta, indent=2, default=str) + "\n")
    written.append(directory / "dataset.json")
    return written
