"""Run a model written by `fewshotgait export` on recordings, with nothing but torch, numpy and pyarrow.

    fewshotgait export results/my-run --method tl --subject S03 --out tl-S03.pt
    python examples/run_exported_model.py tl-S03.pt path/to/recordings --subject S03

Reads the model's metadata (channel order, window length, label names), slides the window over
every trial of the subject in the recordings directory (the contract of docs/RECORDINGS.md: CSV or
Parquet plus dataset.json), and prints per trial and overall the gait-phase and locomotion-mode accuracy and
the incline RMSE against the recorded labels, over every window (the calibration segments the model
was adapted on included). A window's estimate is for its last frame.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import torch


def read_frames(directory: Path, subject: str, columns: list[str]):
    """Every row of `subject` in the directory's files, as numpy columns."""
    parts = []
    for path in sorted(directory.iterdir()):
        if path.suffix == ".csv":
            table = pacsv.read_csv(path)
        elif path.suffix == ".parquet":
            table = pq.read_table(path)
        else:
            continue
        rows = {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}
        keep = rows["subject"].astype(str) == subject
        if keep.any():
            parts.append({c: v[keep] for c, v in rows.items()})
    if not parts:
        raise SystemExit(f"no rows of subject {subject!r} in {directory}")
    return {c: np.concatenate([p[c] for p in parts]) for c in columns}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("recordings")
    parser.add_argument("--subject", required=True)
    args = parser.parse_args()

    extra = {"fewshotgait.json": ""}
    model = torch.jit.load(args.model, _extra_files=extra)
    info = json.loads(extra["fewshotgait.json"])
    k, channels = info["window"], info["channels"]
    frames = read_frames(Path(args.recordings), args.subject,
                         ["subject", "trial", "mode", "phase", "incline_deg", *channels])
    total = {"phase": 0, "mode": 0, "sq": 0.0, "n": 0}
    trials = list(dict.fromkeys(frames["trial"].astype(str)))
    for trial in trials:
        rows = frames["trial"].astype(str) == trial
        signals = np.stack([frames[c][rows] for c in channels], axis=1).astype(np.float32)
        if len(signals) < k:
            continue
        x = torch.from_numpy(np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(signals, k, axis=0)))
        with torch.no_grad():
            mode_logits, phase_logits, incline = model(x)
        phase = np.array(info["phases"])[phase_logits.argmax(-1).numpy()]
        mode = np.array(info["modes"])[mode_logits.argmax(-1).numpy()]
        truth = {key: frames[key][rows][k - 1:] for key in ("phase", "mode", "incline_deg")}
        hits_phase, hits_mode = int((phase == truth["phase"].astype(str)).sum()), int((mode == truth["mode"].astype(str)).sum())
        sq = float(((incline.double().numpy() - truth["incline_deg"]) ** 2).sum())
        n = len(phase)
        print(f"{trial}: {n} windows, gait-phase accuracy {hits_phase / n:.4f}, mode accuracy {hits_mode / n:.4f},"
              f" incline RMSE {np.sqrt(sq / n):.3f} deg")
        for key, value in (("phase", hits_phase), ("mode", hits_mode), ("sq", sq), ("n", n)):
            total[key] += value
    n = total["n"]
    print(f"all {len(trials)} trials of {args.subject} ({info['method']}, {info['steps']} steps): {n} windows,"
          f" gait-phase accuracy {total['phase'] / n:.6f}, mode accuracy {total['mode'] / n:.6f},"
          f" incline RMSE {np.sqrt(total['sq'] / n):.4f} deg")


if __name__ == "__main__":
    main()
