"""`data import`: foreign CSV/Parquet recordings into the contract, gait phases derived from
per-foot events or contact signals and checked against phases constructed independently."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from fewshotgait.data.importer import import_recordings
from fewshotgait.data.recordings import load_recordings
from fewshotgait.errors import DataError

CHANNELS = ("hip_l", "hip_r", "knee_l", "knee_r")


def gait(rng, frames: int, start_phase: int, start_fraction: float):
    """Phase labels of a walk built stride by stride (each phase a jittered number of frames),
    beginning `start_fraction` of the way into phase `start_phase`; and, from the same timeline,
    the events (left/right heel strike/toe-off) and the per-foot contact it implies.

    G1 starts at a left heel strike, G2 at a right toe-off, G3 at a right heel strike, G4 at a
    left toe-off (the definition in docs/RECORDINGS.md): each phase boundary IS one event."""
    labels, phase, first = [], start_phase, True
    while len(labels) < frames:
        length = int(rng.integers(8, 14)) if phase in (0, 2) else int(rng.integers(30, 45))
        if first:
            length = max(1, int(length * (1 - start_fraction)))
            first = False
        labels += [phase] * length
        phase = (phase + 1) % 4
    labels = np.array(labels[:frames], dtype=np.int8)
    boundary = np.concatenate([[False], labels[1:] != labels[:-1]])
    event = {"LHS": boundary & (labels == 0), "RTO": boundary & (labels == 1),
             "RHS": boundary & (labels == 2), "LTO": boundary & (labels == 3)}
    left_contact = labels != 3  # the left foot swings in G4 only
    right_contact = labels != 1  # the right foot swings in G2 only
    return labels, event, left_contact, right_contact


def expected_trim(labels: np.ndarray, source: str) -> int:
    """Frames at the start whose phase the source cannot tell, reasoned from the timeline.

    contact: a double support (G1/G3) already under way at frame 0 cannot say which foot struck
    last, until it ends. events: a foot's state is unknown until its first event; the later of the
    two feet's first events is a phase boundary, so the phase there (and after) is known."""
    if source == "contact":
        return int(np.argmax(labels != labels[0])) if labels[0] in (0, 2) else 0
    boundary = np.flatnonzero(np.concatenate([[False], labels[1:] != labels[:-1]]))
    left = next(i for i in boundary if labels[i] in (0, 3))  # LHS starts G1, LTO starts G4
    right = next(i for i in boundary if labels[i] in (1, 2))  # RTO starts G2, RHS starts G3
    return int(max(left, right))


def source_frames(rng, subject, trial, frames, start_phase, start_fraction):
    labels, event, left, right = gait(rng, frames, start_phase, start_fraction)
    sensors = rng.normal(size=(frames, 4)).astype(np.float32)
    return labels, event, left, right, sensors


@pytest.fixture
def event_csv(tmp_path):
    """One CSV, two subjects x two trials, events as 0/1 marker columns, labels in the lab's words."""
    rng = np.random.default_rng(4)
    rows, truth = [], {}
    for s, subject in enumerate(("01", "02")):  # numeric-looking: must stay text
        for t, (activity, slope) in enumerate((("walk", 0.0), ("stairs up", 32.7))):
            start = (0, 1, 2, 3)[(2 * s + t) % 4]
            frames = 400 + 30 * t
            labels, event, _, _, sensors = source_frames(rng, subject, t, frames, start, 0.4)
            for i in range(frames):
                rows.append({"participant": subject, "session": f"walk{t}", "activity": activity, "slope": slope,
                             "L_HS": int(event["LHS"][i]), "L_TO": int(event["LTO"][i]),
                             "R_HS": int(event["RHS"][i]), "R_TO": int(event["RTO"][i]),
                             **{f"cap{c}": float(sensors[i, c]) for c in range(4)}, "t": i / 100})
            truth[(subject, f"walk{t}")] = (labels, sensors, "LW" if t == 0 else "SA", slope)
    path = tmp_path / "src" / "lab.csv"
    path.parent.mkdir()
    pacsv.write_csv(pa.Table.from_pylist(rows), path)
    mapping = tmp_path / "map.toml"
    mapping.write_text('''
[dataset]
name = "lab-events"
fs_hz = 100
[columns]
subject = "participant"
trial = "session"
mode = "activity"
incline_deg = "slope"
time_s = "t"
[channels]
hip_l = "cap0"
hip_r = "cap1"
knee_l = "cap2"
knee_r = "cap3"
[labels.mode]
walk = "LW"
"stairs up" = "SA"
[phase]
from = "events"
left_heel_strike = "L_HS"
left_toe_off = "L_TO"
right_heel_strike = "R_HS"
right_toe_off = "R_TO"
''')
    return path, mapping, truth, rows


@pytest.fixture
def contact_parquet(tmp_path):
    """Parquet files, one per trial (trial = the file's name), contact as force plates in newtons."""
    rng = np.random.default_rng(9)
    truth = {}
    (tmp_path / "pq").mkdir()
    for t, start in enumerate((0, 1, 2)):
        frames = 350
        labels, _, left, right, sensors = source_frames(rng, "S1", t, frames, start, 0.5)
        force = lambda c: np.where(c, rng.uniform(150, 700, frames), rng.uniform(0, 15, frames))  # noqa: E731
        table = pa.table({"who": ["S1"] * frames, "mode": ["LW"] * frames,
                          "fz_left": force(left), "fz_right": force(right),
                          **{f"ch{c}": sensors[:, c] for c in range(4)}})
        pq.write_table(table, tmp_path / "pq" / f"trial{t}.parquet")
        truth[("S1", f"trial{t}")] = (labels, sensors, "LW", 0.0)
    mapping = tmp_path / "contact.toml"
    mapping.write_text('''
[dataset]
name = "lab-contact"
fs_hz = 200
[columns]
subject = "who"
mode = "mode"
[values]
incline_deg = 0.0
[channels]
hip_l = "ch0"
hip_r = "ch1"
knee_l = "ch2"
knee_r = "ch3"
[phase]
from = "contact"
left = "fz_left"
right = "fz_right"
threshold = 20.0
''')
    return tmp_path / "pq", mapping, truth


def check_against_truth(out, truth, source):
    data = load_recordings(out)
    assert {(t.subject, t.trial) for t in data.trials} == set(truth)
    trimmed = json.loads((out / "dataset.json").read_text())["imported_from"]["leading_frames_trimmed"]
    for trial in data.trials:
        labels, sensors, mode, slope = truth[(trial.subject, trial.trial)]
        cut = expected_trim(labels, source)
        assert trimmed.get(f"{trial.subject}/{trial.trial}", 0) == cut
        np.testing.assert_array_equal(trial.phase, labels[cut:])
        np.testing.assert_array_equal(trial.signals, sensors[cut:])
        assert trial.main_mode == mode and np.all(trial.incline_deg == np.float32(slope))
    return data


def test_events_csv_becomes_the_contract_with_the_constructed_phases(event_csv, tmp_path):
    path, mapping, truth, _ = event_csv
    done = import_recordings(path.parent, mapping, tmp_path / "out")
    data = check_against_truth(tmp_path / "out", truth, "events")
    assert data.name == "lab-events" and data.fs_hz == 100 and data.channels == CHANNELS
    assert done["trials"] == 4 and done["trimmed_frames"] > 0
    assert all(t.time_s is not None for t in data.trials)


def test_contact_parquet_becomes_the_contract_with_the_constructed_phases(contact_parquet, tmp_path):
    src, mapping, truth = contact_parquet
    import_recordings(src, mapping, tmp_path / "out", fmt="parquet")
    data = check_against_truth(tmp_path / "out", truth, "contact")
    assert data.fs_hz == 200 and sorted(p.suffix for p in (tmp_path / "out").iterdir()) == [".json", ".parquet"]
    # Every trial runs G1 -> G2 -> G3 -> G4 in order.
    for trial in data.trials:
        changes = trial.phase[1:][trial.phase[1:] != trial.phase[:-1]]
        previous = trial.phase[:-1][trial.phase[1:] != trial.phase[:-1]]
        assert np.all(changes == (previous + 1) % 4)


def rewrite(rows, path, change):
    rows = [dict(r) for r in rows]
    change(rows)
    pacsv.write_csv(pa.Table.from_pylist(rows), path)


def test_two_heel_strikes_without_a_toe_off_names_the_row(event_csv, tmp_path):
    path, mapping, _, rows = event_csv
    lto = [i for i, r in enumerate(rows) if r["L_TO"]]
    strikes = [i for i, r in enumerate(rows) if r["L_HS"] and r["participant"] == rows[lto[1]]["participant"]
               and r["session"] == rows[lto[1]]["session"] and i > lto[1]]
    rewrite(rows, path, lambda rs: rs[lto[1]].update(L_TO=0))  # drop one toe-off
    second = strikes[0]  # the heel strike after the dropped toe-off is the second in a row
    with pytest.raises(DataError, match=rf"row {second + 1} \(line {second + 2}\): two left heel strikes without a"
                                        " left toe-off"):
        import_recordings(path.parent, mapping, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_overlapping_swings_name_the_row(contact_parquet, tmp_path):
    src, mapping, _ = contact_parquet
    table = pq.read_table(src / "trial1.parquet")
    left = table["fz_left"].to_numpy().copy()
    right = table["fz_right"].to_numpy()
    swing = int(np.flatnonzero(right < 20)[5])  # a right-swing frame: lift the left foot there too
    left[swing] = 3.0
    pq.write_table(table.set_column(table.column_names.index("fz_left"), "fz_left", pa.array(left)),
                   src / "trial1.parquet")
    with pytest.raises(DataError, match=rf"trial1.parquet row {swing + 1}: left and right swings overlap"):
        import_recordings(src, mapping, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_imports_and_refuses_in_one_line(event_csv, tmp_path):
    path, mapping, truth, rows = event_csv
    cli = [sys.executable, "-m", "fewshotgait.cli", "data", "import"]
    proc = subprocess.run([*cli, str(path), "--map", str(mapping), "--out", str(tmp_path / "ok")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 4 trials of 2 subjects" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "data", "validate", str(tmp_path / "ok"),
                           "--window", "50"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    rewrite(rows, path, lambda rs: rs[3].update(activity="jog"))
    proc = subprocess.run([*cli, str(path), "--map", str(mapping), "--out", str(tmp_path / "bad")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "row 4 (line 5): mode value 'jog' is not mapped" in proc.stderr
    assert not (tmp_path / "bad").exists()
    proc = subprocess.run([*cli, str(path), "--map", str(mapping), "--out", str(tmp_path / "ok")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "is not an empty directory" in proc.stderr


def test_a_phase_column_is_mapped_and_an_event_pair_on_one_frame_is_refused(event_csv, tmp_path):
    path, mapping, truth, rows = event_csv
    names = {0: "LR", 1: "MSt", 2: "PSw", 3: "Sw"}  # a lab's own four phase names
    for (subject, session), (labels, *_rest) in truth.items():
        mine = [r for r in rows if (r["participant"], r["session"]) == (subject, session)]
        for r, code in zip(mine, labels):
            r["ph"] = names[int(code)]
    pacsv.write_csv(pa.Table.from_pylist(rows), path)
    text = mapping.read_text()
    column_map = tmp_path / "column.toml"
    column_map.write_text(text[:text.index("[phase]")] + '[labels.phase]\nLR = "G1"\nMSt = "G2"\nPSw = "G3"\nSw = "G4"\n'
                          '[phase]\nfrom = "column"\ncolumn = "ph"\n')
    import_recordings(path, column_map, tmp_path / "col")
    for trial in load_recordings(tmp_path / "col").trials:
        np.testing.assert_array_equal(trial.phase, truth[(trial.subject, trial.trial)][0])  # nothing trimmed
    first_strike = next(i for i, r in enumerate(rows) if r["L_HS"])
    rewrite(rows, path, lambda rs: rs[first_strike].update(L_TO=1))
    with pytest.raises(DataError, match=rf"row {first_strike + 1} \(line {first_strike + 2}\): left heel strike and"
                                        " left toe-off on the same frame"):
        import_recordings(path, mapping, tmp_path / "out")
