"""The one fit the simulator allows: its cross-subject and cross-session shift, set so that the
zero-shot baseline (DE: supervised pre-training on eight subjects, no adaptation) scores on the
held-out subject about as the paper's DE row of S3 does. No adapted method's numbers are used.

`fit(out)` (CLI: `fewshotgait data fit-simulator --out DIR`; `data calibrate` was its former name) runs DE through the ordinary harness at the
paper's scale (FIT_SCALE: the `paper` suite, DE only, one grid point) for every candidate of a small
grid over FREE_PARAMETERS, scores each with the paper's metrics (`pooled_de`), and writes
`simulator-fit.json` (FIT_FILE: every candidate, its metrics and loss, and the best). Each candidate is a normal run folder under DIR, so an
interrupted fit resumes. docs/SIMULATOR.md ("Calibration") has the result and the reasoning.
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path

from fewshotgait.data.schema import MODES
from fewshotgait.errors import ConfigError
from fewshotgait.util.atomic import atomic_write_text

FIT_FILE = "simulator-fit.json"  # what a fit writes in its folder

def paper_de() -> dict:
    """The paper's DE row of S3 (3.5 s calibration, 4 steps) from fewshotgait/reference/paper_results.json:
    {"average": the S3 averages (Table I), "modes": {metric: the per-mode values (Table II)}}, means
    only, incline RMSE in degrees."""
    from fewshotgait.report import paper

    results = paper.load()
    modes = results.tables["modes"]
    return {"average": {m: results.s3_average(m, "de")["mean"] for m in paper.PAPER_METRICS},
            "modes": {m: {c: modes.cell(m, "de", c)["mean"] for c in modes.columns} for m in paper.PAPER_METRICS}}


#: The scale of one fit evaluation: the `paper` suite as it is (all nine subjects and folds, 120 s
#: treadmill trials, every stair trial, the full supervised budget), DE only, at the one grid point
#: the paper's DE row reports (3.5 s, 4 steps; DE scores every step count alike) and one calibration
#: draw. A first fit at a reduced scale (30 s trials, 4 epochs of 15,000 windows) underestimated DE
#: at the paper's scale by about 0.03 in gait phase and several degrees of incline
#: (docs/SIMULATOR.md, "Calibration"), so the fit now evaluates at the scale it is judged at.
FIT_SCALE = [
    "run.methods=['de']",
    "run.repeats=1",
    "run.eval_stride=5",
    "grid.calibration_seconds=[3.5]",
    "grid.steps=[4]",
]

#: The parameters the fit may move: ASSUMPTION values that set how far a held-out subject (and its
#: other day) lies from the training subjects. Candidate values per parameter. c0_cv and the style
#: scale keep the values the first (reduced-scale) fit chose over a 2 x 2 x 2 grid. The refit at the
#: paper's scale adds the subject's event lag, the one shift that moves where the gait events fall on
#: the subject's joint curves (the others leave gait phase nearly untouched: docs/SIMULATOR.md), at
#: the value a first paper-scale pass pointed to, and tries the per-subject stair style again.
FREE_PARAMETERS: dict[str, tuple[float, ...]] = {
    "c0_cv": (0.03,),
    "subject_style_scale": (1.5,),
    "subject_event_lag_sd_pct": (5.0,),
    "subject_stair_style_rms_deg": (0.0, 6.0),
}

#: "subject_style_scale" is not a simulator field: it multiplies these ASSUMPTION SDs together (each
#: subject's own curve shape and peak timing), from their values before the fit (the clean preset's).
STYLE_SCALED = ("subject_shape_rms_deg", "subject_timing_sd_pct")

#: Loss: squared distance in these units (about the paper's 95 % half-widths), averages weighted 1,
#: the 15 per-mode values 1/5 each (their pattern matters, their noise is larger).
LOSS_SCALE = {"phase_accuracy": 0.03, "mode_accuracy": 0.05, "incline_rmse": 1.5}
MODE_WEIGHT = 0.2


def pooled_de(records: list[dict], method: str = "de", how: str = "mode_mean") -> dict:
    """The paper's aggregation (`aggregation.aggregate`, report.aggregate `how`): per held-out subject,
    accuracy = correct / total over its evaluation windows of a mode and incline RMSE pooled over
    them; a subject's average is, by the default "mode_mean", the mean over its modes ("pooled": over
    all its windows); then the plain mean across subjects, per mode and on average. Records of other
    methods, failed records and duplicate step counts (DE scores every step count the same) are
    ignored: one step count, the largest, is used."""
    from fewshotgait.report.aggregation import aggregate

    chosen = [r for r in records if r.get("method") == method and r.get("status") == "ok"]
    if not chosen:
        raise ConfigError(f"no ok records of method {method!r} to score")
    step = max(r["steps"] for r in chosen)
    chosen = [r for r in chosen if r["steps"] == step]
    subjects = sorted({r["subject"] for r in chosen})

    def across(rows, rule):
        values = {k: [] for k in LOSS_SCALE}
        for subject in subjects:
            mine = [r for r in rows if r["subject"] == subject]
            if mine:
                for k in LOSS_SCALE:
                    values[k].append(aggregate(mine, k, rule))
        return {k: sum(v) / len(v) for k, v in values.items()} if values["phase_accuracy"] else None

    out = {"average": across(chosen, how), "modes": {k: {} for k in LOSS_SCALE}, "subjects": subjects,
           "step": step, "aggregate": how}
    for mode in MODES:
        values = across([r for r in chosen if r["mode"] == mode], "pooled")
        if values:
            for k, v in values.items():
                out["modes"][k][mode] = v
    return out


def loss(pooled: dict, target: dict | None = None) -> float:
    """The fit's loss: squared distances to `target` (the paper's DE row by default) in LOSS_SCALE
    units, the per-mode terms weighted by MODE_WEIGHT."""
    target = paper_de() if target is None else target
    total = sum(((pooled["average"][k] - target["average"][k]) / s) ** 2 for k, s in LOSS_SCALE.items())
    for k, s in LOSS_SCALE.items():
        for mode, want in target["modes"][k].items():
            if mode in pooled["modes"][k]:
                total += MODE_WEIGHT * ((pooled["modes"][k][mode] - want) / s) ** 2
    return float(total)


def candidate_overrides(candidate: dict) -> list[str]:
    """--set lines for one candidate (subject_style_scale expanded onto STYLE_SCALED)."""
    from fewshotgait.data.simulator import preset_values

    before = preset_values("clean")
    lines = []
    for name, value in candidate.items():
        if name == "subject_style_scale":
            lines += [f"data.simulator.{p}={before[p] * value!r}" for p in STYLE_SCALED]
        else:
            lines.append(f"data.simulator.{name}={float(value)!r}")
    return lines


def grid(parameters: dict = FREE_PARAMETERS) -> list[dict]:
    names = list(parameters)
    return [dict(zip(names, values)) for values in itertools.product(*(parameters[n] for n in names))]


def resolve_candidate(candidate: dict, extra=(), registry: dict | None = None):
    """The resolved `paper` suite configuration of one candidate at FIT_SCALE (+ `extra`)."""
    from fewshotgait.config import resolve_run
    from fewshotgait.harness.registry import discover

    return resolve_run("paper", FIT_SCALE + candidate_overrides(candidate) + list(extra), None, None,
                       registry or discover())


def evaluate(candidate: dict, out: Path, extra: list[str] = (), progress=None) -> dict:
    """DE at FIT_SCALE on the simulator with `candidate`, in run folder `out` (resumes)."""
    from fewshotgait.harness.registry import discover
    from fewshotgait.util.progress import Progress
    from fewshotgait.workflows.run import run_config

    registry = discover()
    config = resolve_candidate(candidate, extra, registry)
    folder, failures = run_config(config, registry, out, progress=progress or Progress(enabled=False),
                                 pinned_lr=("de",))
    if failures:
        raise ConfigError(f"{out}: {len(failures)} DE cells failed during the simulator fit")
    return pooled_de(folder.read_records())


def fit(out: str | Path, parameters: dict = FREE_PARAMETERS, extra: list[str] = (), log=print) -> dict:
    """Evaluate every grid candidate; write DIR/simulator-fit.json (FIT_FILE); return it."""
    out = Path(out)
    for candidate in grid(parameters):  # refuse a bad --set before anything is written
        resolve_candidate(candidate, extra)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, candidate in enumerate(grid(parameters)):
        # named by its values, so a grid grown later reuses the candidates already run
        pooled = evaluate(candidate, out / ",".join(f"{k}={v:g}" for k, v in candidate.items()), extra)
        row = {"candidate": candidate, "overrides": candidate_overrides(candidate), "loss": loss(pooled),
               "pooled": pooled}
        rows.append(row)
        a = pooled["average"]
        log(f"[{i + 1}/{len(grid(parameters))}] {candidate}: phase {a['phase_accuracy']:.3f}"
            f" mode {a['mode_accuracy']:.3f} incline {a['incline_rmse']:.2f} deg  loss {row['loss']:.1f}")
        result = {"scale": FIT_SCALE + list(extra), "target": paper_de(), "loss_scale": LOSS_SCALE,
                  "mode_weight": MODE_WEIGHT, "candidates": rows,
                  "best": min(rows, key=lambda r: r["loss"])}
        atomic_write_text(out / FIT_FILE, json.dumps(result, indent=2) + "\n")
    return result
