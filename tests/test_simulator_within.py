"""Issue 25's within-subject phenomena, each measured in the generated data against the value it is
configured with: the joint curves' play against the gait events per stride, the double-support
CV per stride, and the labels as the instruments give them (a force-threshold bias per subject
and session on the treadmill, a larger toe-off jitter on stairs). The clean preset, and the
calibrated preset with these fields off, are bit-identical to the simulator before them."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fewshotgait.config.upgrade import V1_WITHIN_SUBJECT as WITHIN_SUBJECT_FIELDS
from fewshotgait.config.upgrade import manifest_config
from fewshotgait.data.simulator import PRESETS, SimulatorConfig, simulate, simulate_with_truth
from fewshotgait.data.simulator.population import _subject_params
from test_simulator import BEFORE_REALISM, _fingerprint, _matches, _onset_errors

#: Everything issue 25 added, off: with these, the calibrated preset is the simulator before it.
OFF = {"stride_feature_timing_sd_pct": 0.0, "double_support_cv": 0.0, "treadmill_label_threshold_delay_s": 0.0,
       "treadmill_label_threshold_session_cv": 0.0, "stair_label_toe_off_extra_jitter_s": 0.0,
       "stair_label_jitter_s": 0.015}

# The calibrated simulator before issue 25, recorded from main at commit 80280a8 (before any change
# of this branch) with tests/test_simulator.py's _fingerprint, seed 0: SimulatorConfig(subjects=2,
# treadmill_seconds=10.0) and the quick suite's SimulatorConfig(subjects=4, treadmill_seconds=20.0,
# treadmill_trials_per_condition=1, stair_trials=2).
BEFORE_ISSUE_25 = {
    "small": {"exact": "9d17cdd70bfad6ed9fae9ea6fbe85a2d543b7eff4cb1e7002484aed442233eed",
              "sum": [9724457.05776215, 9754399.26074982, 10100459.29733276, 10970746.17912292],
              "sum_sq": [1189570685.1832256, 1201680505.0639064, 1293241118.8226507, 1522367911.2199402],
              "weighted": [723.41920471, -1267.0921936, 0.66510773, 1250.504776]},
    "quick": {"exact": "5b995bb89de67307a2a921e644198ec6fa1bc666ef76ae2f31d47bd31d23c7b9",
              "sum": [16012445.63526154, 16611149.4845047, 17218708.3506546, 18541772.25585175],
              "sum_sq": [1897074475.7710724, 2044017768.4348402, 2200653623.6788864, 2547178310.9873977],
              "weighted": [74.0665741, -426.93134308, -54.96542358, -1043.73139191]},
}
SMALL = {"subjects": 2, "treadmill_seconds": 10.0}
QUICK = {"subjects": 4, "treadmill_seconds": 20.0, "treadmill_trials_per_condition": 1, "stair_trials": 2}


def test_clean_preset_and_calibrated_without_issue_25_are_bit_identical_to_before():
    assert all(PRESETS["clean"][k] == 0 for k in WITHIN_SUBJECT_FIELDS)
    assert _matches(_fingerprint(simulate(SimulatorConfig(preset="clean", **SMALL), seed=0)), BEFORE_REALISM["small"])
    assert _matches(_fingerprint(simulate(SimulatorConfig(preset="clean", **QUICK), seed=0)), BEFORE_REALISM["quick"])
    assert _matches(_fingerprint(simulate(SimulatorConfig(**SMALL, **OFF), seed=0)), BEFORE_ISSUE_25["small"])
    assert _matches(_fingerprint(simulate(SimulatorConfig(**QUICK, **OFF), seed=0)), BEFORE_ISSUE_25["quick"])
    # the default is not the old one, and each new field alone changes the data
    assert not _matches(_fingerprint(simulate(SimulatorConfig(**SMALL), seed=0)), BEFORE_ISSUE_25["small"])
    for name in WITHIN_SUBJECT_FIELDS:
        if name == "treadmill_label_threshold_session_cv":
            continue  # acts only through the delay
        alone = {**OFF, name: getattr(SimulatorConfig(), name)}
        assert not _matches(_fingerprint(simulate(SimulatorConfig(**SMALL, **alone), seed=0)),
                            BEFORE_ISSUE_25["small"]), name


def test_a_folder_from_before_issue_25_reads_with_the_new_fields_off():
    """A schema-1 manifest without the issue-25 fields ran the simulator without them: it reads as 0
    (off) in any preset, and a manifest that holds them keeps its values."""
    for preset in ("calibrated", "clean"):
        values = {k: list(v) if isinstance(v, tuple) else v
                  for k, v in dataclasses.asdict(SimulatorConfig(preset=preset)).items() if k not in WITHIN_SUBJECT_FIELDS}
        old = manifest_config({"schema_version": 1, "config": {"report": {}, "data": {"simulator": values}}})
        assert old.data.simulator == SimulatorConfig(preset=preset, **dict.fromkeys(WITHIN_SUBJECT_FIELDS, 0.0)), preset
    kept = dict(dataclasses.asdict(SimulatorConfig()))
    read = manifest_config({"schema_version": 1, "config": {"report": {}, "data": {"simulator": kept}}}).data.simulator
    assert read == SimulatorConfig() and read.double_support_cv == 0.22  # on, as written


def _knee_swing_peaks(tt, fs, stride_range=(0.5, 0.95)):
    """Per left stride (inside the trial): the frame of the left knee's maximum within the swing part
    of the stride, and that maximum's position in the stride (0..1)."""
    hs = np.round(tt.heel_strikes_s["left"] * fs).astype(int)
    out = []
    for a, b in zip(hs[:-1], hs[1:]):
        if a < 0 or b > len(tt.angles_deg):
            continue
        lo, hi = a + int(stride_range[0] * (b - a)), a + int(stride_range[1] * (b - a))
        peak = lo + int(np.argmax(tt.angles_deg[lo:hi, 2]))
        out.append((peak, (peak - a) / (b - a), b - a))
    return out


def test_feature_to_event_play_varies_per_stride_with_the_stated_sd():
    """With stride_feature_timing_sd_pct on, the knee's swing peak moves against the stride's own
    heel strikes by a per-stride shift whose SD is the configured one, weighted by the linear
    interpolation between stride centres: at a point u of the stride (u > 0.5) the shift is
    (1.5 - u) d_k + (u - 0.5) d_(k+1), SD sd * sqrt((1.5 - u)^2 + (u - 0.5)^2). The events and labels
    do not move. 1 kHz, so a frame is 0.1 % of a stride."""
    sd = 2.0
    base = SimulatorConfig(subjects=2, treadmill_seconds=40.0, treadmill_trials_per_condition=1, stair_trials=1,
                           fs_hz=1000.0, ramp_speeds_mps=(0.9,), stride_feature_timing_sd_pct=0.0)
    plain_ds, plain = simulate_with_truth(base, seed=2)
    play_ds, play = simulate_with_truth(dataclasses.replace(base, stride_feature_timing_sd_pct=sd), seed=2)
    shifts, expected_sd = [], []
    for key, tt in plain.trials.items():
        if not key[1].startswith("LW"):
            continue
        pt = play.trials[key]
        np.testing.assert_array_equal(tt.heel_strikes_s["left"], pt.heel_strikes_s["left"])
        np.testing.assert_array_equal(tt.label_onsets_s, pt.label_onsets_s)
        for (p0, u, n), (p1, _, _) in zip(_knee_swing_peaks(tt, 1000.0), _knee_swing_peaks(pt, 1000.0)):
            shifts.append(100.0 * (p0 - p1) / n)  # > 0: the curve runs ahead
            expected_sd.append(sd * math.hypot(1.5 - u, u - 0.5))
    shifts = np.array(shifts)
    assert len(shifts) > 60
    assert abs(shifts.mean()) < 4 * sd / math.sqrt(len(shifts))
    assert shifts.std() == pytest.approx(math.sqrt(np.mean(np.square(expected_sd))), rel=0.2)
    for a, b in zip(plain_ds.trials, play_ds.trials):
        np.testing.assert_array_equal(a.phase, b.phase)


def _double_supports(tt):
    """(G1 durations LHS -> next RTO, G3 durations RHS -> next LTO, left stride times), in s."""
    hs_l, hs_r = tt.heel_strikes_s["left"], tt.heel_strikes_s["right"]
    to_l, to_r = tt.toe_offs_s["left"], tt.toe_offs_s["right"]

    def following(starts, ends):
        k = np.searchsorted(ends, starts)
        ok = k < len(ends)
        return ends[k[ok]] - starts[ok]

    return following(hs_l, to_r), following(hs_r, to_l), np.diff(hs_l)


def test_double_support_varies_per_stride_with_the_configured_cv():
    """Each double support is its trial's expected share of the stride times (1 + cv z), z normal
    clipped at 3 SD: its CV within a trial is sqrt(cv^2 E[z_clip^2] (1 + cv_T^2) + cv_T^2) with cv_T
    the stride time's own CV, far above the stride's; its mean stays where the stance shares put it."""
    config = SimulatorConfig(subjects=2, treadmill_seconds=120.0, treadmill_trials_per_condition=1, stair_trials=1)
    _, truth = simulate_with_truth(config, seed=4)
    _, off = simulate_with_truth(dataclasses.replace(config, double_support_cv=0.0), seed=4)
    z = np.clip(np.random.default_rng(0).standard_normal(1_000_000), -3, 3)
    ez2 = float(np.mean(z ** 2))
    measured, expected, means_on, means_off, off_cv = [], [], [], [], []
    for key, tt in truth.trials.items():
        if key[1][:2] not in ("LW", "RA", "RD"):
            continue
        g1, g3, strides = _double_supports(tt)
        cv_t = strides.std() / strides.mean()
        for ds in (g1, g3):
            measured.append(ds.std() / ds.mean())
            expected.append(math.sqrt(config.double_support_cv ** 2 * ez2 * (1 + cv_t ** 2) + cv_t ** 2))
        assert min(measured[-2:]) > 5 * cv_t
        o1, o3, _ = _double_supports(off.trials[key])
        means_on.append(np.mean(np.concatenate([g1, g3])) / strides.mean())
        means_off.append(np.mean(np.concatenate([o1, o3])) / strides.mean())
        off_cv.append(np.std(o1) / np.mean(o1))
    assert np.mean(measured) == pytest.approx(np.mean(expected), rel=0.08)
    assert np.mean(off_cv) < 0.6 * np.mean(measured)  # the stance jitter alone gave much less
    assert np.mean(means_on) == pytest.approx(np.mean(means_off), abs=0.01)  # share of the stride


def test_a_large_double_support_cv_keeps_the_events_in_order():
    """At cv 0.44 and 1.0 (far beyond the published range) the bounds hold: every trial still runs
    G1 -> G2 -> G3 -> G4 (simulate raises otherwise), with positive double supports."""
    for cv in (0.44, 1.0):
        _, truth = simulate_with_truth(SimulatorConfig(subjects=2, treadmill_seconds=30.0, double_support_cv=cv),
                                       seed=1)
        for tt in truth.trials.values():
            g1, g3, _ = _double_supports(tt)
            assert g1.min() > 0 and g3.min() > 0


def test_labels_scatter_around_the_contacts_with_the_instruments_spread_and_bias():
    """Treadmill: onsets are the true events plus the frame's ceiling (+1/2 frame on average), plus
    the subject's force-threshold delay (heel strikes late, toe-offs early), with the stated jitter.
    Stairs: heel-strike onsets scatter with stair_label_jitter_s, toe-off onsets with its hypot with
    stair_label_toe_off_extra_jitter_s, around each subject's delay per event type."""
    config = SimulatorConfig(subjects=3, treadmill_seconds=30.0, treadmill_trials_per_condition=1, stair_trials=5)
    ds, truth = simulate_with_truth(config, seed=5)
    fs = ds.fs_hz
    q = 1 / fs / math.sqrt(12)  # a boundary falls on the next frame
    half = 1 / fs / 2
    errors, kinds, subjects = _onset_errors(ds, truth, ("LW", "RA", "RD"))
    centred = []
    for s in ds.subjects:
        d = truth.subjects[s]["treadmill_label_delay_s"]
        for k in range(4):
            own = errors[(subjects == s) & (kinds == k)]
            want = half + (d if k in (0, 2) else -d)
            assert abs(own.mean() - want) < 4 * math.hypot(config.treadmill_label_jitter_s, q) / math.sqrt(len(own))
            centred.append(own - own.mean())
    assert np.concatenate(centred).std() == pytest.approx(math.hypot(config.treadmill_label_jitter_s, q), rel=0.1)
    delays = [truth.subjects[s]["treadmill_label_delay_s"] for s in ds.subjects]
    assert len(set(delays)) == 3 and all(d > 0 for d in delays)
    # stairs
    errors, kinds, subjects = _onset_errors(ds, truth, ("SA", "SD"))
    hs_sd = config.stair_label_jitter_s
    to_sd = math.hypot(hs_sd, config.stair_label_toe_off_extra_jitter_s)
    assert to_sd == pytest.approx(0.0203, abs=0.0002)  # the toe-off spread the docs give
    within = {0: [], 1: []}
    for s in ds.subjects:
        for k in range(4):
            own = errors[(subjects == s) & (kinds == k)]
            bias = truth.subjects[s]["stair_label_bias_s"][k]
            sd = hs_sd if k in (0, 2) else to_sd
            assert abs(own.mean() - half - bias) < 4 * sd / math.sqrt(len(own))
            within[k % 2].append(own - own.mean())
    assert np.concatenate(within[0]).std() == pytest.approx(math.hypot(hs_sd, q), rel=0.15)
    assert np.concatenate(within[1]).std() == pytest.approx(math.hypot(to_sd, q), rel=0.15)


def test_threshold_delay_scales_with_body_weight_and_varies_by_session_with_the_stated_cv():
    """delay = treadmill_label_threshold_delay_s * mass_mean / mass * exp(cv z), z standard normal."""
    c = SimulatorConfig()
    logs = []
    for s in range(1, 401):
        p = _subject_params(c, 0, s)
        ratio = p["treadmill_label_delay_s"] / (c.treadmill_label_threshold_delay_s * c.mass_mean_kg / p["mass_kg"])
        logs.append(math.log(ratio))
    assert np.std(logs) == pytest.approx(c.treadmill_label_threshold_session_cv, rel=0.1)
    assert abs(np.mean(logs)) < 4 * c.treadmill_label_threshold_session_cv / math.sqrt(len(logs))
    off = _subject_params(dataclasses.replace(c, treadmill_label_threshold_delay_s=0.0), 0, 1)
    assert "treadmill_label_delay_s" not in off  # off draws nothing
