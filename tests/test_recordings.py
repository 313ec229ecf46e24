"""The recordings contract: exact round trips, and one clear line with exit 2 for every bad input."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fewshotgait.data.recordings import load_recordings, write_recordings
from fewshotgait.errors import DataError


def assert_same_dataset(a, b):
    assert (a.name, a.fs_hz, a.channels) == (b.name, b.fs_hz, b.channels)
    assert [(t.subject, t.trial) for t in a.trials] == [(t.subject, t.trial) for t in b.trials]
    for x, y in zip(a.trials, b.trials):
        for field in ("signals", "mode", "phase", "incline_deg", "speed_mps", "time_s"):
            ax, ay = getattr(x, field), getattr(y, field)
            assert ax.dtype == ay.dtype, field
            np.testing.assert_array_equal(ax, ay, err_msg=field)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_round_trip_is_exact(tiny_dataset, tmp_path, fmt):
    write_recordings(tiny_dataset, tmp_path, fmt=fmt)
    loaded = load_recordings(tmp_path, min_frames=100)
    assert_same_dataset(tiny_dataset, loaded)
    assert loaded.metadata == {"note": "test"}


def test_many_trials_in_one_file_and_optional_columns_absent(tiny_dataset, tmp_path):
    import pyarrow.csv as pacsv

    from fewshotgait.data.recordings import trial_table

    table = trial_table(tiny_dataset.trials, tiny_dataset.channels).drop_columns(["speed_mps", "time_s"])
    pacsv.write_csv(table, tmp_path / "all.csv")
    (tmp_path / "dataset.json").write_text(json.dumps({"name": "x", "fs_hz": 100, "channels": list(tiny_dataset.channels)}))
    loaded = load_recordings(tmp_path)
    assert len(loaded.trials) == len(tiny_dataset.trials)
    assert loaded.trials[0].speed_mps is None and loaded.trials[0].time_s is None
    np.testing.assert_array_equal(loaded.trials[4].signals, tiny_dataset.trials[4].signals)


# ------------------------------------------------------------------------------------- bad input
def write_good(tmp_path: Path, dataset) -> Path:
    write_recordings(dataset, tmp_path, fmt="csv")
    return tmp_path


def edit_csv(path: Path, line: int, column: str, value: str) -> None:
    """Set one cell; `line` is the 1-based line number in the file (line 1 is the header)."""
    lines = path.read_text().splitlines()
    header = [h.strip('"') for h in lines[0].split(",")]
    cells = lines[line - 1].split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def break_json(d, text):
    (d / "dataset.json").write_text(text)


def patch_json(d, **changes):
    meta = json.loads((d / "dataset.json").read_text())
    meta.update(changes)
    (d / "dataset.json").write_text(json.dumps(meta))


CASES = {
    "no dataset.json": (lambda d: (d / "dataset.json").unlink(), "dataset.json: not found"),
    "broken dataset.json": (lambda d: break_json(d, "{name: "), "not valid JSON"),
    "fs_hz zero": (lambda d: patch_json(d, fs_hz=0), "'fs_hz' must be a number > 0"),
    "fs_hz negative": (lambda d: patch_json(d, fs_hz=-100), "'fs_hz' must be a number > 0"),
    "channels not a list": (lambda d: patch_json(d, channels="hip_l"), "'channels' must be a non-empty list"),
    "missing channel column": (lambda d: patch_json(d, channels=["hip_l", "hip_r", "knee_l", "ankle_l"]),
                               "S01.csv: missing channel column 'ankle_l'"),
    "missing required column": (lambda d: drop_column(d / "S02.csv", "phase"), "S02.csv: missing required column 'phase'"),
    "unknown mode": (lambda d: edit_csv(d / "S01.csv", 5, "mode", "RUN"), "S01.csv row 4 (line 5): column 'mode' has unknown label 'RUN'"),
    "unknown phase": (lambda d: edit_csv(d / "S03.csv", 7, "phase", "G5"), "S03.csv row 6 (line 7): column 'phase' has unknown label 'G5'"),
    "NaN sensor": (lambda d: edit_csv(d / "S01.csv", 9, "knee_r", "nan"), "S01.csv row 8 (line 9): column 'knee_r' is nan"),
    "inf incline": (lambda d: edit_csv(d / "S01.csv", 3, "incline_deg", "inf"), "column 'incline_deg' is inf"),
    "NaN speed": (lambda d: edit_csv(d / "S02.csv", 3, "speed_mps", "NaN"), "column 'speed_mps' is nan"),
    "non-numeric sensor": (lambda d: edit_csv(d / "S01.csv", 12, "hip_l", "abc"), "S01.csv: malformed CSV"),
    "empty sensor value": (lambda d: edit_csv(d / "S01.csv", 12, "hip_l", ""), "S01.csv"),
    "malformed CSV": (lambda d: append_line(d / "S01.csv", "S01,T0,LW"), "S01.csv: malformed CSV"),
    "trial shorter than a window": (lambda d: truncate_trial(d / "S03.csv"), "shorter than one window (100 frames)"),
    "rows not contiguous": (lambda d: swap_blocks(d / "S02.csv"), "S02.csv: rows of trial S02/T0 are not contiguous"),
    "not in time order": (lambda d: edit_csv(d / "S01.csv", 20, "time_s", "0.01"), "not in time order"),
    "trial in two files": (lambda d: duplicate_trial(d), "also appears in"),
    "empty directory": (lambda d: [p.unlink() for p in d.glob("*.csv")], "no .csv or .parquet recordings found"),
    "empty subject": (lambda d: edit_csv(d / "S01.csv", 2, "subject", ""), "column 'subject' is empty"),
}


def drop_column(path: Path, column: str) -> None:
    lines = path.read_text().splitlines()
    index = [h.strip('"') for h in lines[0].split(",")].index(column)
    path.write_text("\n".join(",".join(c for i, c in enumerate(l.split(",")) if i != index) for l in lines) + "\n")


def append_line(path: Path, text: str) -> None:
    with open(path, "a") as handle:
        handle.write(text + "\n")


def truncate_trial(path: Path) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:51]) + "\n")  # header + 50 frames of the first trial


def swap_blocks(path: Path) -> None:
    lines = path.read_text().splitlines()
    body = lines[1:]
    # First trial T0 has 300 rows: move its last 10 rows after the next trial's rows.
    moved = body[:290] + body[300:637] + body[290:300] + body[637:]
    path.write_text("\n".join([lines[0]] + moved) + "\n")


def duplicate_trial(d: Path) -> None:
    lines = (d / "S01.csv").read_text().splitlines()
    (d / "S01b.csv").write_text("\n".join(lines[:301]) + "\n")


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_one_line_exit_2(tiny_dataset, tmp_path, cli, case):
    breaker, expected = CASES[case]
    directory = write_good(tmp_path / "rec", tiny_dataset)
    assert cli("data", "validate", directory).exit_code == 0
    breaker(directory)
    result = cli("data", "validate", directory)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("fewshotgait: error: ")
    assert expected in lines[0], lines[0]
    assert "Traceback" not in result.output


def test_validate_missing_directory_real_process(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "data", "validate", str(tmp_path / "nope")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"fewshotgait: error: {tmp_path / 'nope'}: no such directory"]
    assert proc.stdout == ""


def test_loader_raises_data_error_not_other(tmp_path):
    with pytest.raises(DataError):
        load_recordings(tmp_path)


def test_a_registered_data_source_is_one_entry_the_api_and_the_command_line_reach(tmp_path, harness_dataset):
    """A data source (fewshotgait.data.datasets) is one DataSource entry: what data.source values it
    serves and how it loads them; `data=`/`--data` and the manifest then name it as written."""
    import fewshotgait
    from fewshotgait.data import datasets

    loaded = []

    def load(data):
        loaded.append(data.source)
        return harness_dataset

    entry = datasets.DataSource("bench", "the harness fixture's recordings", lambda s: s.startswith("bench:"), load)
    datasets.register_source(entry)
    assert list(datasets.SOURCES)[-1] == "recordings"  # still the catch-all, last
    try:
        run = fewshotgait.run_suite(str(Path(__file__).parent / "suites" / "tiny.toml"), data="bench:fixture",
                                    out=tmp_path / "run", progress=False, write=False,
                                    overrides={"run.methods": ["de"], "run.folds": ["S01", "S02"], "run.repeats": 1})
        assert loaded == ["bench:fixture"] and run.config.data.source == "bench:fixture"
        assert datasets.source_of("bench:other") is entry and datasets.source_of(str(tmp_path)).name == "recordings"
    finally:
        del datasets.SOURCES["bench"]
