"""The sensor chain: joint angle -> fabric strain -> capacitance -> what the board logs.

Strain: a geometric model (r/L0 per joint, anthropometric when enabled), cross-talk from the other
joint of the leg, placement gain / offset / pre-stretch per subject, per day of donning and per
trial, fabric slips; slack and saturation; rate-independent hysteresis (Prandtl-Ishlinskii: a sum of
play operators); a first-order response lag. Capacitance: C/C0 = 1 + strain (parallel plate) times
each sensor's gauge factor, upward drift (fatigue and settling), slow wander, white noise, the
cable's motion and the board's spikes; raw output in pF (per-sensor C0); dropped samples held."""
from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from fewshotgait.data.simulator import kinematics as kin
from fewshotgait.data.simulator.config import SimulatorConfig
from fewshotgait.data.simulator.protocol import _CHANNEL_JOINT, _OTHER_JOINT_CHANNEL, _Plan
from fewshotgait.data.simulator.streams import Streams


def _sensor_signals(c: SimulatorConfig, subj: dict, day: dict, plan: _Plan, t: np.ndarray, angles: np.ndarray,
                    place_gain: np.ndarray, place_offset: np.ndarray, settle_amp: float,
                    stream: Streams) -> np.ndarray:
    """(frames, 4) float32 signals of the trial (pF, or C/C0 without raw_capacitance)."""
    strain = _strain(c, subj, day, t, angles, place_gain, place_offset, stream)
    return _capacitance(c, subj, plan, t, strain, settle_amp, stream)


def _strain(c: SimulatorConfig, subj: dict, day: dict, t: np.ndarray, angles: np.ndarray,
            place_gain: np.ndarray, place_offset: np.ndarray, stream: Streams) -> np.ndarray:
    """(frames, 4) fabric strain as the sensor responds to it: geometry, placement, slips (stream
    11), slack, saturation, hysteresis and response lag."""
    fs = c.fs_hz
    joint_gain = np.array([c.hip_r_over_l0, c.knee_r_over_l0])[list(_CHANNEL_JOINT)]
    if c.anthropometrics:
        joint_gain = joint_gain * np.asarray(subj["geometry_factor"])
    subj_gain = joint_gain * np.asarray(subj["placement_gain"])
    gain = subj_gain * day["gain"] * place_gain
    offset = np.asarray(subj["placement_offset_deg"]) + day["offset_deg"] + place_offset
    pre = np.maximum(0.02, np.asarray(subj["prestretch"]) + day["prestretch"])
    theta = angles + np.asarray(subj["crosstalk"]) * angles[:, list(_OTHER_JOINT_CHANNEL)] + offset
    if c.slip_rate_per_min > 0 and c.slip_sd_deg > 0:
        theta = theta + _slip_steps(stream(11), t, fs, c.slip_rate_per_min, c.slip_sd_deg)
    strain = pre + gain * np.deg2rad(theta)
    if c.slack_softness > 0:
        strain = c.slack_softness * np.logaddexp(0.0, strain / c.slack_softness)
    else:
        strain = np.maximum(strain, 0.0)
    if c.saturation_strain > 0:
        strain = c.saturation_strain * np.tanh(strain / c.saturation_strain)
    if c.hysteresis_fs > 0:
        ranges = np.deg2rad(np.array([_lw_range_deg()[j] for j in _CHANNEL_JOINT]))
        full_scale = subj_gain * ranges
        k_ops = c.hysteresis_operators
        frac = np.arange(1, k_ops + 1) / k_ops * c.hysteresis_max_radius_fs
        # gap of the mixture for a full-range cycle = 2 w mean(r): choose w for the target gap
        weight = min(1.0, c.hysteresis_fs / (2 * float(frac.mean())))
        for ch in range(4):
            pi = play_operators(strain[:, ch], frac * full_scale[ch])
            strain[:, ch] = (1 - weight) * strain[:, ch] + weight * pi
    if c.response_time_s > 0:
        tau = c.response_time_s / math.log(9.0)  # first order: 10-90 % rise time = tau ln 9
        a = math.exp(-1.0 / (tau * fs))
        strain, _ = lfilter([1 - a], [1.0, -a], strain, axis=0, zi=(a * strain[0])[None, :])
    return strain


def _capacitance(c: SimulatorConfig, subj: dict, plan: _Plan, t: np.ndarray, strain: np.ndarray,
                 settle_amp: float, stream: Streams) -> np.ndarray:
    """(frames, 4) float32 logged signals from the strain: drift, wander (stream 8), noise (9), gauge
    factor, cable motion (12), spikes (13), C0 and dropouts (14)."""
    fs, n_frames, T = c.fs_hz, plan.frames, plan.cycle_s
    cycles = plan.cycles_before + t / T
    drift = (c.fatigue_drift_per_10k_cycles / 1e4 * np.asarray(subj["fatigue_factor"]) * cycles[:, None]
             + settle_amp * np.asarray(subj["settle_factor"]) * (1 - np.exp(-t / max(c.settle_tau_s, 1e-9)))[:, None])
    e_w = stream(8).standard_normal((n_frames, 4))
    if c.wander_sd > 0 and c.wander_tau_s > 0:
        aw = math.exp(-1.0 / (c.wander_tau_s * fs))
        wander = np.empty_like(e_w)
        wander[0] = e_w[0]
        if n_frames > 1:
            wander[1:], _ = lfilter([math.sqrt(1 - aw * aw)], [1.0, -aw], e_w[1:], axis=0, zi=(aw * e_w[0])[None, :])
        drift = drift + c.wander_sd * wander
    noise = c.noise_sd * stream(9).standard_normal((n_frames, 4))
    if c.raw_capacitance:
        strain = strain * np.asarray(subj["gauge_factor"])  # each sensor's own sensitivity
    signals = 1.0 + strain + drift + noise  # C/C0
    if c.cable_motion_amp > 0:
        signals = signals + _cable_motion(stream(12), t, T, c.cable_motion_amp)
    if c.spike_rate_per_min > 0 and c.spike_size > 0:
        signals = signals + _spikes(stream(13), n_frames, fs, c.spike_rate_per_min, c.spike_size)
    if c.raw_capacitance:
        signals = signals * np.asarray(subj["c0_pf"])  # pF
    if c.dropout_rate_per_min > 0:
        signals = _dropouts(stream(14), signals, fs, c.dropout_rate_per_min, c.dropout_max_frames)
    return signals.astype(np.float32)


# ------------------------------------------------------------------------------------------ helpers
def play_operators(x: np.ndarray, radii) -> np.ndarray:
    """Mean over `radii` of the play (backlash) operator applied to the 1-D signal x, starting relaxed
    (y = x[0]). Exact and vectorised: within a monotone run of x the play output is
    clip(y_run_start, x - r, x + r), so only the values at the turning points of x need a
    sequential recurrence (a few per stride)."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 3:
        return x.copy()
    s = np.sign(np.diff(x))
    nonzero = np.flatnonzero(s)
    if len(nonzero) == 0:
        return x.copy()
    # forward-fill zero slopes (leading zeros take the first non-zero slope)
    fill = np.zeros(len(s), dtype=np.int64)
    fill[nonzero] = nonzero
    np.maximum.accumulate(fill, out=fill)
    fill[: nonzero[0]] = nonzero[0]
    s = s[fill]
    turns = np.flatnonzero(s[1:] != s[:-1]) + 1  # indices of x at local extrema
    run = np.zeros(n, dtype=np.int64)
    run[turns] = 1
    np.cumsum(run, out=run)  # run index of every frame
    x_turns = x[turns].tolist()
    out = np.zeros(n)
    for r in radii:
        r = float(r)
        y = float(x[0])
        anchors = [y]
        for xv in x_turns:
            if y < xv - r:
                y = xv - r
            elif y > xv + r:
                y = xv + r
            anchors.append(y)
        out += np.clip(np.asarray(anchors)[run], x - r, x + r)
    return out / len(radii)


def _lw_range_deg() -> tuple[float, float]:
    """Winter normal-cadence level-walking hip and knee ranges (deg): the full scale against which
    the hysteresis is set (one constant per joint, so it never depends on the trial's mode)."""
    kp = kin.reference()["modes"]["LW"]["cadence_variants"]["normal_cadence_keypoints"]
    return float(kp["hip"]["range"]), float(kp["knee"]["range"])


def _events(rng: np.random.Generator, duration_s: float, rate_per_min: float, channels: int) -> list[np.ndarray]:
    """Poisson event times (s) in [0, duration) per channel."""
    counts = rng.poisson(rate_per_min * duration_s / 60.0, channels)
    return [np.sort(rng.uniform(0.0, duration_s, k)) for k in counts]


def _slip_steps(rng: np.random.Generator, t: np.ndarray, fs: float, rate_per_min: float, sd_deg: float) -> np.ndarray:
    """Fabric slip: the garment shifts over the skin at random moments and stays there, a sudden
    step of the placement offset (deg), per channel."""
    out = np.zeros((len(t), 4))
    for ch, times in enumerate(_events(rng, len(t) / fs, rate_per_min, 4)):
        sizes = sd_deg * rng.standard_normal(len(times))
        idx = np.searchsorted(t, times)
        step = np.zeros(len(t) + 1)
        np.add.at(step, idx, sizes)
        out[:, ch] = np.cumsum(step)[: len(t)]
    return out


def _cable_motion(rng: np.random.Generator, t: np.ndarray, cycle_s: float, amp: float) -> np.ndarray:
    """The cable to the board swings with the body and changes its parasitic capacitance: a
    narrow-band term at the step frequency (two steps per stride) with a random phase that
    wanders (1 rad/sqrt(s)) and a per-channel amplitude U(0.5, 1.5) x amp, in C/C0 units."""
    knot_dt = 0.1  # the phase walk is drawn at 10 Hz and interpolated (it is slow; per-frame draws cost)
    knots = np.arange(int(t[-1] / knot_dt) + 2) * knot_dt
    phase0 = rng.uniform(0, 2 * np.pi, 4)
    walk = np.cumsum(rng.standard_normal((len(knots), 4)) * math.sqrt(knot_dt), axis=0)
    size = amp * rng.uniform(0.5, 1.5, 4)
    phase = np.column_stack([np.interp(t, knots, walk[:, ch]) for ch in range(4)])
    return size * np.sin(2 * np.pi * 2 * t[:, None] / cycle_s + phase0 + phase)


def _spikes(rng: np.random.Generator, frames: int, fs: float, rate_per_min: float, size: float) -> np.ndarray:
    """Single-frame spikes at the acquisition board: random sign, magnitude size x U(0.5, 1.5), C/C0."""
    out = np.zeros((frames, 4))
    for ch, times in enumerate(_events(rng, frames / fs, rate_per_min, 4)):
        idx = np.minimum((times * fs).astype(np.int64), frames - 1)
        out[idx, ch] += size * rng.uniform(0.5, 1.5, len(idx)) * rng.choice((-1.0, 1.0), len(idx))
    return out


def _dropouts(rng: np.random.Generator, signals: np.ndarray, fs: float, rate_per_min: float,
              max_frames: int) -> np.ndarray:
    """Dropped samples: the board misses 1..max_frames samples of every channel at once and the
    logger repeats the last one received (sample and hold)."""
    frames = len(signals)
    (times,) = _events(rng, frames / fs, rate_per_min, 1)
    out = signals.copy()
    for start, length in zip((times * fs).astype(np.int64), rng.integers(1, max_frames + 1, len(times))):
        if start >= 1:
            out[start:start + length] = out[start - 1]
    return out
