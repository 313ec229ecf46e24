"""Reference joint-angle curves and gait timing for the simulator, read from reference/kinematics.json.

Everything here is population-level (no randomness): the mean hip and knee sagittal angle over one
gait cycle of one leg for a mode, incline and speed, the stance share, and the cadence. The
simulator adds subjects (population.py), strides (gait.py) and the sensor (sensor.py) on top.

Conventions (those of the reference file): the cycle runs 0-100 % from ipsilateral heel strike to
the next ipsilateral heel strike; hip flexion and knee flexion are positive, in degrees. Templates
are stored on GRID (0, 1, ..., 99 %) and are periodic with period 100: evaluate them with
``np.interp(pct, GRID, curve, period=100)``.

Where the reference has gaps the curves are derived here, and docs/SIMULATOR.md says how:
- ramps: the level-walking curve plus an incline-dependent correction from the UM21 4-phase
  envelope midpoints (RA or RD minus LW, same dataset and angle convention), scaled linearly with
  the incline magnitude relative to the 7.5 deg mean of the pooled +/-5 and +/-10 deg envelopes;
- stair hip: no curve exists; a periodic monotone (PCHIP) curve through key points taken from the
  reference's numeric statements (see STAIR_HIP_KEYPOINTS);
- level walking at a given speed: a blend of Winter's slow / normal / fast cadence curves.
"""
from __future__ import annotations

import json
from functools import lru_cache
from importlib.resources import files

import numpy as np
from scipy.interpolate import PchipInterpolator

GRID = np.arange(100.0)  # cycle %, periodic

#: Reference speed of each Winter cadence category. The file gives no speeds for its categories;
#: ASSUMPTION: the protocol's three level-walking speeds map onto slow / normal / fast.
WINTER_VARIANT_SPEEDS = (0.9, 1.1, 1.3)

#: Mean incline (deg) of the UM21 ramp envelopes, which pool +5 and +10 (or -5 and -10) deg.
UM21_POOLED_INCLINE_DEG = 7.5

#: Stair hip key points (cycle %, hip flexion deg); the reference has no stair hip curve.
#: SA: at 0 % 48 deg (heuristic heel-strike band 35-50 deg, upper part because the leading limb lands
#:     on the step near its peak flexion); the maximum 58.1 deg = SD maximum hip flexion 30 deg
#:     (n=101 stair-descent dataset) + 28.1 deg greater in ascent than descent (Protopapadaki 2007),
#:     placed at 88 % (late swing, after the Riener knee maximum at 84 %); the minimum 5 deg at 55 %
#:     (ASSUMPTION: the hip extends with the knee during the push-up, knee minimum at 51 %, and stays
#:     slightly flexed because the trunk leans forward on stairs; no number found).
#: SD: at 0 % 20 deg (heuristic heel-strike band 15-30 deg); minimum -8 deg (8 deg hip extension,
#:     n=101 dataset) at 40 %, late single support; maximum 30 deg (same dataset) at 82 %, in swing
#:     after the Riener knee maximum at 67 %.
STAIR_HIP_KEYPOINTS = {
    "SA": ((0.0, 48.0), (55.0, 5.0), (88.0, 58.1)),
    "SD": ((0.0, 20.0), (40.0, -8.0), (82.0, 30.0)),
}

#: The stance share (% of cycle) for which each template's shape holds; the simulator time-warps a
#: stride so that its own toe-off lands on this point of the template.
#: LW/RA/RD: 59 (Beaulieu et al. 2008, modes.LW.stance_pct.value); SA: 66 (secondary claim, low
#: trust, the only figure); SD: 67.5 (middle of Beaulieu's 65-70).
TEMPLATE_STANCE_PCT = {"LW": 59.0, "RA": 59.0, "RD": 59.0, "SA": 66.0, "SD": 67.5}


@lru_cache(maxsize=1)
def reference() -> dict:
    """The reference file shipped as package data (fewshotgait/reference/kinematics.json: the curves and
    timing, each with its source)."""
    text = files("fewshotgait").joinpath("reference/kinematics.json").read_text(encoding="utf-8")
    return json.loads(text)


def _periodic(curve101) -> np.ndarray:
    """A 101-point 0..100 % curve as a 100-point periodic one: the small mismatch between the 0 % and
    100 % values (the files are ensemble means, not exactly closed) is removed by a linear ramp."""
    c = np.asarray(curve101, dtype=float)
    if c.shape != (101,):
        raise ValueError(f"expected 101 points, got {c.shape}")
    c = c - (c[-1] - c[0]) * np.linspace(0.0, 1.0, 101)
    return c[:100]


def _trig4(values4) -> np.ndarray:
    """The lowest-order trigonometric interpolant through values at 0, 25, 50, 75 % (mean, first
    harmonic and cos of the second), evaluated on GRID; smooth and periodic."""
    v0, v1, v2, v3 = (float(v) for v in values4)
    w = 2 * np.pi * GRID / 100.0
    return ((v0 + v1 + v2 + v3) / 4 + (v0 - v2) / 2 * np.cos(w) + (v1 - v3) / 2 * np.sin(w)
            + (v0 - v1 + v2 - v3) / 4 * np.cos(2 * w))


def _periodic_pchip(points) -> np.ndarray:
    """A periodic shape-preserving (PCHIP) curve through (pct, value) key points, on GRID."""
    p = np.array([q[0] for q in points], dtype=float)
    v = np.array([q[1] for q in points], dtype=float)
    pp = np.concatenate([p - 100, p, p + 100])
    vv = np.concatenate([v, v, v])
    return PchipInterpolator(pp, vv)(GRID)


def lw_template(speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Level-walking hip and knee curves at a speed: Winter's slow / normal / fast cadence curves,
    blended linearly between WINTER_VARIANT_SPEEDS (clipped at the ends)."""
    lw = reference()["modes"]["LW"]
    variants = lw["cadence_variants"]
    hips = [_periodic(variants["slow_cadence"]["hip_deg"]), _periodic(lw["hip_deg"]),
            _periodic(variants["fast_cadence"]["hip_deg"])]
    knees = [_periodic(variants["slow_cadence"]["knee_deg"]), _periodic(lw["knee_deg"]),
             _periodic(variants["fast_cadence"]["knee_deg"])]
    s0, s1, s2 = WINTER_VARIANT_SPEEDS
    v = float(np.clip(speed_mps, s0, s2))
    if v <= s1:
        a = (v - s0) / (s1 - s0)
        return (1 - a) * hips[0] + a * hips[1], (1 - a) * knees[0] + a * knees[1]
    a = (v - s1) / (s2 - s1)
    return (1 - a) * hips[1] + a * hips[2], (1 - a) * knees[1] + a * knees[2]


def ramp_delta_4phase(mode: str) -> dict[str, np.ndarray]:
    """UM21 envelope midpoint differences (ramp minus level) at 0/25/50/75 % for hip and knee, deg,
    for the pooled incline UM21_POOLED_INCLINE_DEG."""
    modes = reference()["modes"]
    key = {"RA": "um21_phase_ranges_pooled_plus5_plus10", "RD": "um21_phase_ranges_pooled_minus5_minus10"}[mode]
    out = {}
    for joint in ("hip", "knee"):
        ramp = np.asarray(modes[mode][key][joint]["midpoint_deg_DERIVED"], dtype=float)
        level = np.asarray(modes["LW"]["um21_phase_ranges"][joint]["midpoint_deg_DERIVED"], dtype=float)
        out[joint] = ramp - level
    return out


def ramp_template(mode: str, incline_deg: float, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Ramp curves: the level curve at this speed plus the UM21-derived correction, scaled by
    |incline| / 7.5 deg (linear in incline: McIntosh et al. 2006 report heel-strike hip flexion rising
    steadily with incline from -10 to +10 deg)."""
    hip, knee = lw_template(speed_mps)
    delta = ramp_delta_4phase(mode)
    scale = abs(float(incline_deg)) / UM21_POOLED_INCLINE_DEG
    return hip + scale * _trig4(delta["hip"]), knee + scale * _trig4(delta["knee"])


def stair_template(mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Stair curves: the Riener knee curve and the key-point hip curve (STAIR_HIP_KEYPOINTS)."""
    knee = _periodic(reference()["modes"][mode]["knee_deg"])
    return _periodic_pchip(STAIR_HIP_KEYPOINTS[mode]), knee


@lru_cache(maxsize=256)
def template(mode: str, incline_deg: float, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Population-mean hip and knee curves (deg, on GRID) for one leg in a mode / incline / speed.
    Cached; the arrays are read-only."""
    if mode == "LW":
        curves = lw_template(speed_mps)
    elif mode in ("RA", "RD"):
        curves = ramp_template(mode, incline_deg, speed_mps)
    elif mode in ("SA", "SD"):
        curves = stair_template(mode)
    else:
        raise ValueError(f"unknown mode {mode!r}")
    for c in curves:
        c.flags.writeable = False
    return curves


# ------------------------------------------------------------------------------------------ timing
@lru_cache(maxsize=4)
def _franz_kram_table(field: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = reference()["cadence"]["franz_kram_2012_grade"]["rows"]
    speeds = np.array(sorted({r["speed_m_s"] for r in rows}))
    grades = np.array(sorted({r["grade_deg"] for r in rows}), dtype=float)
    table = np.empty((len(speeds), len(grades)))
    for r in rows:
        table[np.searchsorted(speeds, r["speed_m_s"]), np.searchsorted(grades, r["grade_deg"])] = r[field]
    return speeds, grades, table


def _bilinear(speeds, grades, table, speed, grade) -> float:
    v = float(np.clip(speed, speeds[0], speeds[-1]))
    g = float(np.clip(grade, grades[0], grades[-1]))
    per_speed = np.array([np.interp(g, grades, row) for row in table])
    return float(np.interp(v, speeds, per_speed))


def treadmill_stance_pct(speed_mps: float, grade_deg: float) -> float:
    """Population stance share (% of cycle) on a treadmill: Franz & Kram 2012 table (stance time x
    stride frequency), bilinear in speed (0.75-1.75 m/s) and grade (-9..+9 deg), clipped outside."""
    speeds, grades, table = _franz_kram_table("DERIVED_stance_pct")
    return _bilinear(speeds, grades, table, speed_mps, grade_deg)


def treadmill_cadence_grade_ratio(speed_mps: float, grade_deg: float) -> float:
    """Stride frequency on a grade relative to level walking at the same speed (Franz & Kram 2012)."""
    speeds, grades, table = _franz_kram_table("stride_freq_Hz")
    return (_bilinear(speeds, grades, table, speed_mps, grade_deg)
            / _bilinear(speeds, grades, table, speed_mps, 0.0))


def cadence_fit() -> dict:
    """Fukuchi 2018 young treadmill walkers: per-subject linear cadence-vs-speed fits (steps/min)."""
    c = reference()["cadence"]["fukuchi2018_treadmill_young"]["COMPUTED_per_subject_linear_fits"]
    return {"intercept_mean": c["intercept_mean"], "intercept_sd": c["intercept_sd"],
            "slope_mean": c["slope_mean"], "slope_sd": c["slope_sd"],
            "speeds": (0.9, 1.1, 1.3), "mean_at_speeds": tuple(c["predicted_cadence_at_0.9_1.1_1.3_m_s_mean"]),
            "between_subject_sd_at_speeds": tuple(c["between_subject_sd_at_0.9_1.1_1.3"])}


def cadence_intercept_slope_correlation() -> float:
    """The intercept-slope correlation implied by the per-subject fits: solve
    sd(v)^2 = sd_a^2 + v^2 sd_b^2 + 2 v rho sd_a sd_b for rho at the three reported speeds and average
    (the three solutions agree to 3 decimals: -0.872)."""
    f = cadence_fit()
    sa, sb = f["intercept_sd"], f["slope_sd"]
    rhos = [(sd ** 2 - sa ** 2 - (v * sb) ** 2) / (2 * v * sa * sb)
            for v, sd in zip(f["speeds"], f["between_subject_sd_at_speeds"])]
    return float(np.mean(rhos))


def stair_cycle_s(mode: str) -> tuple[float, float]:
    """(mean, between-subject SD) of the stair stride duration in s.
    SD: the n=101 unconstrained stair-descent dataset (0.97 +/- 0.18 s).
    SA: Riener's mean-curve cycle (1.41 s); no SD found, so the SD dataset's coefficient of variation
    is reused."""
    stairs = reference()["cadence"]["stairs"]
    mean_sd, sd_sd = stairs["stair_descent_unconstrained_101"]["cycle_duration_s"]
    if mode == "SD":
        return float(mean_sd), float(sd_sd)
    if mode == "SA":
        mean_sa = float(stairs["riener_file_cycle_durations"]["stair_ascent_cycle_s"])
        return mean_sa, mean_sa * float(sd_sd) / float(mean_sd)
    raise ValueError(f"not a stair mode: {mode!r}")


def stair_stance_pct(mode: str) -> float:
    """SA 66 % (the only figure, low trust); SD 67.5 % (middle of Beaulieu et al. 2008's 65-70 %)."""
    modes = reference()["modes"]
    if mode == "SD":
        return float(np.mean(modes["SD"]["stance_pct"]["value_range"]))
    if mode == "SA":
        return 66.0  # modes.SA.stance_pct.secondary_claim: "66% stance : 34% swing"
    raise ValueError(f"not a stair mode: {mode!r}")
