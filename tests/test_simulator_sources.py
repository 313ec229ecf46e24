"""The simulator's gait-timing defaults are numbers of the reference file (kinematics.json) or derived
from them: each literal in SimulatorConfig is checked against its source, so the two cannot drift
apart (the parameter table of `docs/SIMULATOR.md` cites the same derivations)."""
from __future__ import annotations

import pytest

from fewshotgait.data.simulator import kinematics as kin
from fewshotgait.data.simulator import SimulatorConfig

DEFAULT = SimulatorConfig()


def test_cadence_defaults_are_the_fukuchi_fits():
    fit = kin.cadence_fit()
    assert (DEFAULT.cadence_intercept, DEFAULT.cadence_intercept_sd) == (fit["intercept_mean"], fit["intercept_sd"])
    assert (DEFAULT.cadence_slope, DEFAULT.cadence_slope_sd) == (fit["slope_mean"], fit["slope_sd"])


def test_the_intercept_slope_correlation_reproduces_the_reported_spread():
    # Derived from the between-subject SDs at three speeds; the default is it to 3 decimals.
    rho = kin.cadence_intercept_slope_correlation()
    assert DEFAULT.cadence_intercept_slope_corr == round(rho, 3)
    fit = kin.cadence_fit()
    sa, sb = fit["intercept_sd"], fit["slope_sd"]
    for v, sd in zip(fit["speeds"], fit["between_subject_sd_at_speeds"]):
        # The bivariate model with that correlation gives the reported SD at every speed.
        assert (sa ** 2 + (v * sb) ** 2 + 2 * v * rho * sa * sb) ** 0.5 == pytest.approx(sd, abs=0.01)


def test_stair_cycle_defaults_are_the_reference_durations():
    sa_mean, _ = kin.stair_cycle_s("SA")
    sd_mean, sd_sd = kin.stair_cycle_s("SD")
    assert (DEFAULT.sa_cycle_s, DEFAULT.sd_cycle_s) == (sa_mean, sd_mean)
    assert DEFAULT.stair_cycle_cv == round(sd_sd / sd_mean, 3)
    with pytest.raises(ValueError, match="not a stair mode"):
        kin.stair_cycle_s("LW")
