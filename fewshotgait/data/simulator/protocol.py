"""The paper's set-up and protocol, and each trial's plan.

The four sensors (hip and knee, left and right) and their order; the trials of one subject
(``protocol``: treadmill level walking and ramps at three speeds, stair ascent and descent); and, per
subject, each trial's plan (``_plan_trial``: its length, mean stride duration, stance share and speed)
and its place in the subject's recording order (``_recording_order``)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from fewshotgait.data.simulator import kinematics as kin
from fewshotgait.data.simulator.config import SimulatorConfig
from fewshotgait.data.simulator.streams import _rng, _soft2, _trial_key
from fewshotgait.errors import ConfigError

CHANNELS: tuple[str, ...] = ("hip_l", "hip_r", "knee_l", "knee_r")
_HIP, _KNEE = 0, 1  # joint index
_CHANNEL_JOINT = (_HIP, _HIP, _KNEE, _KNEE)
_CHANNEL_LEG = (0, 1, 0, 1)  # 0 left, 1 right
_OTHER_JOINT_CHANNEL = (2, 3, 0, 1)  # knee_l for hip_l, ...


@dataclass(frozen=True)
class TrialSpec:
    """One trial of the protocol."""

    mode: str
    incline_deg: float  # signed: RA +, RD -, SA +, SD -
    speed_mps: float | None  # treadmill speed; None for stairs (self-selected)
    rep: int  # 1-based
    trial_id: str
    day: int  # 0 treadmill day, 1 stair day


def stair_incline_deg(config: SimulatorConfig) -> float:
    """atan(rise / run) in degrees: 32.74 deg for the paper's 18 x 28 cm steps."""
    return math.degrees(math.atan2(config.stair_rise_m, config.stair_run_m))


def protocol(config: SimulatorConfig = SimulatorConfig()) -> list[TrialSpec]:
    """The trials of one subject in canonical order (the recording order is drawn per subject)."""
    specs: list[TrialSpec] = []
    reps = range(1, config.treadmill_trials_per_condition + 1)
    for v in config.lw_speeds_mps:
        specs += [TrialSpec("LW", 0.0, float(v), r, f"LW_0deg_{v:g}mps_{r}", 0) for r in reps]
    for mode, sign in (("RA", 1.0), ("RD", -1.0)):
        for a in config.ramp_angles_deg:
            for v in config.ramp_speeds_mps:
                specs += [TrialSpec(mode, sign * float(a), float(v), r, f"{mode}_{a:g}deg_{v:g}mps_{r}", 0)
                          for r in reps]
    stair = stair_incline_deg(config)
    for mode, sign in (("SA", 1.0), ("SD", -1.0)):
        specs += [TrialSpec(mode, sign * stair, None, r, f"{mode}_{round(stair):d}deg_{r}", 1)
                  for r in range(1, config.stair_trials + 1)]
    ids = [s.trial_id for s in specs]
    if len(set(ids)) != len(ids):
        raise ConfigError("SimulatorConfig: the protocol produces duplicate trial ids (repeated speeds or angles?)")
    return specs


# ------------------------------------------------------------------------------------------ planning
@dataclass
class _Plan:
    spec: TrialSpec
    frames: int
    cycle_s: float
    stance_pct: tuple[float, float]  # left, right
    speed_mps: float
    cycles_before: float = 0.0
    recording_index: int = 0


def _plan_trial(config: SimulatorConfig, seed: int, s: int, subj: dict, spec: TrialSpec) -> _Plan:
    key = _trial_key(spec.trial_id)
    q = _rng(seed, s, 2, key, 0).standard_normal(3)  # duration, cadence factor, spare
    cad_factor = math.exp(config.trial_cadence_cv * float(_soft2(q[1])))
    if spec.mode in ("SA", "SD"):
        seconds = config.stair_seconds + config.stair_seconds_sd * float(_soft2(q[0]))
        mean_cycle = config.sa_cycle_s if spec.mode == "SA" else config.sd_cycle_s
        cycle = mean_cycle * subj["stair_cycle_factor"] / cad_factor
        # Self-selected speed: faster cadence -> faster, mapped monotonically into the paper's range.
        lo, hi = config.stair_speed_range_mps
        z = -math.log(cycle / mean_cycle) / max(config.stair_cycle_cv, 1e-9)
        speed = (lo + hi) / 2 + (hi - lo) / 2 * math.tanh(z / 2)
        stance = kin.stair_stance_pct(spec.mode)
    else:
        seconds = config.treadmill_seconds
        speed = float(spec.speed_mps)
        cadence = subj["cadence_intercept"] + subj["cadence_slope"] * speed
        cadence *= kin.treadmill_cadence_grade_ratio(speed, spec.incline_deg) * cad_factor
        cycle = 120.0 / cadence
        stance = kin.treadmill_stance_pct(speed, spec.incline_deg)
    stance += subj["stance_offset_pct"]
    frames = max(2, int(round(seconds * config.fs_hz)))
    asym = subj["stance_lr_asym_pct"]
    return _Plan(spec, frames, cycle, (stance - asym, stance + asym), speed)


def _recording_order(config: SimulatorConfig, seed: int, s: int, subj: dict, specs: list[TrialSpec],
                     plans: dict[str, _Plan]) -> list[str]:
    """The subject's trial ids in recording order, and each plan's place in it (its index, and the
    gait cycles the garment had been through before it: the fatigue drift's clock)."""
    # recording order: treadmill trials shuffled within their day; which day came first is random
    by_day = {d: [sp.trial_id for sp in specs if sp.day == d] for d in (0, 1)}
    perm = _rng(seed, s, 3, 1)
    for d in (0, 1):
        by_day[d] = [by_day[d][i] for i in perm.permutation(len(by_day[d]))]
    order = by_day[1] + by_day[0] if subj["stairs_day_first"] else by_day[0] + by_day[1]
    cycles = 0.0
    for i, tid in enumerate(order):
        plans[tid].cycles_before, plans[tid].recording_index = cycles, i
        cycles += plans[tid].frames / config.fs_hz / plans[tid].cycle_s
    return order
