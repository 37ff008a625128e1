"""Residual analysis (Winter 2009) of the low-pass's cut-off: kinematics.cutoff."""

from __future__ import annotations

import numpy as np
import pytest

from legmocap.kinematics.cutoff import cutoff_advice, residual_cutoff, residuals
from legmocap.kinematics.filtering import filter_trajectory

FS_HZ = 30.0
T_S = np.arange(0.0, 6.0, 1.0 / FS_HZ)
#: a slow movement (the thesis's) and a gait-like one with harmonics up to 4 Hz (deg)
SLOW = 20.0 * np.sin(2 * np.pi * 0.4 * T_S)
HARMONICS = ((30.0, 1.0, 0.0), (12.0, 2.0, 1.0), (6.0, 3.0, 2.0), (3.0, 4.0, 0.0))
FAST = sum(a * np.sin(2 * np.pi * f * T_S + p) for a, f, p in HARMONICS)


def _noisy(signal: np.ndarray, sd_deg: float, seed: int = 0) -> np.ndarray:
    return signal + np.random.default_rng(seed).normal(0.0, sd_deg, len(signal))


def test_residual_falls_to_zero_at_the_nyquist_end_and_is_largest_at_low_cutoffs():
    x = _noisy(FAST, 0.5)
    r = residuals(x, FS_HZ, np.array([0.5, 2.0, 6.0, 14.0]))
    assert np.all(np.diff(r) < 0)
    assert r[-1] < 0.2


@pytest.mark.parametrize("sd_deg", [0.3, 1.0])
def test_noise_estimate_is_the_added_noise(sd_deg):
    _, noise = residual_cutoff(_noisy(SLOW, sd_deg), FS_HZ)
    assert noise == pytest.approx(sd_deg, rel=0.25)


def test_slow_movement_gets_no_advice_at_the_thesis_cutoff():
    for sd_deg in (0.3, 1.0):
        assert cutoff_advice(_noisy(SLOW, sd_deg)[:, None], ["knee"], FS_HZ, 2.0) == ()


@pytest.mark.parametrize("fs_hz", [30.0, 15.0])
def test_fast_movement_is_flagged_and_the_suggested_cutoff_tracks_it_better(fs_hz):
    step = int(round(FS_HZ / fs_hz))
    truth, x = FAST[::step], _noisy(FAST, 1.0)[::step]
    (advice,) = cutoff_advice(x[:, None], ["knee"], fs_hz, 2.0)
    assert advice.angle == "knee"
    assert advice.change_deg > 3.0 and advice.suggested_hz > 3.0

    def error(fc):
        return np.sqrt(np.mean((filter_trajectory(x[:, None], fs_hz, fc)[:, 0] - truth) ** 2))

    assert error(advice.suggested_hz) < 0.5 * error(2.0)


def test_gaps_are_left_out_and_short_trajectories_are_not_judged():
    x = _noisy(FAST, 1.0)
    x[40:55] = np.nan
    (advice,) = cutoff_advice(x[:, None], ["knee"], FS_HZ, 2.0)
    assert advice.suggested_hz > 3.0
    assert np.isnan(residual_cutoff(x[:10], FS_HZ)[0])
    assert cutoff_advice(np.full((90, 1), np.nan), ["knee"], FS_HZ, 2.0) == ()
    assert cutoff_advice(x[:, None], ["knee"], FS_HZ, 20.0) == ()  # above Nyquist: no filter
