"""Zero-lag Butterworth filter: no lag, -3 dB at the cut-off, gaps kept and never filled."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from legmocap.geometry.rotations import rotvec_to_matrix
from legmocap.kinematics.filtering import (
    butterworth_coefficients,
    effective_design_cutoff_hz,
    filter_coordinates,
    filter_trajectory,
    tracked_runs,
    unwrap_rotvec,
)

FS = 30.0


def _gain(freq_hz: float, **kw) -> float:
    t = np.arange(0, 40, 1 / FS)
    x = np.sin(2 * np.pi * freq_hz * t)
    y = filter_trajectory(x, FS, 2.0, 2, **kw)
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    return float(np.sqrt(np.mean(y[mid] ** 2) / np.mean(x[mid] ** 2)))


def test_minus_3db_at_the_cutoff() -> None:
    assert 20 * np.log10(_gain(2.0)) == pytest.approx(-3.01, abs=0.05)
    assert _gain(0.3) == pytest.approx(1.0, abs=0.005)
    assert _gain(6.0) < 0.02
    # without the correction a forward-backward pass is -6 dB at the design cut-off
    assert 20 * np.log10(_gain(2.0, correct_cutoff=False)) == pytest.approx(-6.02, abs=0.05)
    assert effective_design_cutoff_hz(FS, 2.0, 2) == pytest.approx(2.47, abs=0.01)
    b, a = butterworth_coefficients(FS, 2.0, 2)
    assert len(a) == 3  # second order per pass


def test_zero_lag_on_a_sinusoid() -> None:
    t = np.arange(0, 20, 1 / FS)
    x = np.sin(2 * np.pi * 0.7 * t) + 0.05 * np.random.default_rng(0).normal(size=t.size)
    y = filter_trajectory(x, FS)
    clean = np.sin(2 * np.pi * 0.7 * t)
    mid = slice(60, -60)
    lags = np.arange(-10, 11)
    xc = [np.sum(np.roll(y, -lag)[mid] * clean[mid]) for lag in lags]
    assert lags[int(np.argmax(xc))] == 0
    assert np.sqrt(np.mean((y[mid] - 0.994 * clean[mid]) ** 2)) < 0.02  # gain 0.994 at 0.7 Hz
    # the ends keep level and slope (odd padding): no droop toward zero
    ramp = 2.0 + 0.5 * t
    assert np.allclose(filter_trajectory(ramp, FS), ramp, atol=1e-6)


def test_gaps_are_kept_and_runs_filtered_separately() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(300) / FS
    x = np.column_stack([np.sin(t), np.cos(2 * t)]) + 0.02 * rng.normal(size=(300, 2))
    x[100:130] = np.nan  # untracked frames
    x[200, 1] = np.nan  # one bad coordinate makes the whole row a gap
    y = filter_trajectory(x, FS)
    assert np.isnan(y[100:130]).all() and np.isnan(y[200]).all()
    assert np.isfinite(y[:100]).all() and np.isfinite(y[130:200]).all()
    assert np.allclose(y[:100], filter_trajectory(x[:100], FS))
    assert np.allclose(y[130:200], filter_trajectory(x[130:200], FS))
    assert np.allclose(y[201:], filter_trajectory(x[201:], FS))
    # a run too short to filter is copied; a time gap splits a run
    z = np.full(20, np.nan)
    z[5:7] = [1.0, 2.0]
    assert np.allclose(filter_trajectory(z, FS)[5:7], [1.0, 2.0])
    times = np.concatenate([np.arange(10), np.arange(15, 25)]) / FS
    assert tracked_runs(np.ones(20, bool), times) == [(0, 10), (10, 20)]
    assert tracked_runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]


def test_filtfilt_reference_on_one_run() -> None:
    x = np.random.default_rng(2).normal(size=200)
    b, a = butterworth_coefficients(FS, 2.0, 2)
    ref = signal.filtfilt(b, a, x, padtype="odd", padlen=45)
    assert np.allclose(filter_trajectory(x, FS), ref)


def test_rotation_vectors_are_unwrapped_before_filtering() -> None:
    angle = np.linspace(2.8, 3.5, 60)  # turns through pi about z
    axis = np.array([0.0, 0.0, 1.0])
    r = np.where(
        angle[:, None] <= np.pi, angle[:, None] * axis, (angle[:, None] - 2 * np.pi) * axis
    )
    u = unwrap_rotvec(r)
    assert np.allclose(rotvec_to_matrix(u), rotvec_to_matrix(r))
    assert np.max(np.linalg.norm(np.diff(u, axis=0), axis=1)) < 0.05
    q = np.zeros((60, 11))
    q[:, 3:6] = r
    qf = filter_coordinates(q, FS)
    assert np.allclose(rotvec_to_matrix(qf[:, 3:6]), rotvec_to_matrix(r), atol=1e-3)


def test_a_column_with_gaps_of_its_own() -> None:
    """column_gaps: the ankle of frames whose foot was not seen is a gap of that column only;
    the other columns are filtered as if it were measured, the column in runs that the gaps
    split (no filtered sample mixes in the unmeasured values), which keep their raw value."""
    rng = np.random.default_rng(2)
    t = np.arange(90) / 30.0
    q = np.column_stack([np.sin(2 * np.pi * 0.5 * t + k) for k in range(11)])
    q[:, 3:6] *= 0.3
    q += rng.normal(0, 0.01, q.shape)
    q[40] = np.nan  # an untracked frame
    gaps = np.zeros(90, bool)
    gaps[[20, 21, 60]] = True
    q[gaps, 10] += 0.5  # the chain's prediction: far off
    out = filter_coordinates(q, 30.0, 2.0, column_gaps={10: gaps})
    plain = filter_coordinates(q, 30.0, 2.0)
    np.testing.assert_array_equal(out[:, :10], plain[:, :10])
    own = q[:, 10].copy()
    own[gaps] = np.nan
    want = filter_trajectory(own[:, None], 30.0, 2.0)[:, 0]
    np.testing.assert_array_equal(out[~gaps, 10], want[~gaps])
    np.testing.assert_array_equal(out[gaps, 10], q[gaps, 10])
    assert np.isnan(out[40]).all()
    # the gaps' offset does not leak into the neighbours (it does without column_gaps)
    near = np.array([18, 19, 22, 23, 58, 59, 61, 62])
    assert np.abs(out[near, 10] - plain[near, 10]).max() > 0.02
    assert np.abs(out[near, 10] - np.sin(2 * np.pi * 0.5 * t[near] + 10)).max() < 0.05
