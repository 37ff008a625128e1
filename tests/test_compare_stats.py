"""legmocap.analysis.compare: statistics, resampling, cycle, alignment, summary."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legmocap.analysis.compare import (
    STATISTICS,
    angle_stats,
    compare_angles,
    estimate_offset_xcorr,
    find_cycle,
    normalise_cycle,
    parse_cycle,
    resample,
    summarise_comparisons,
)
from legmocap.errors import AnalysisError
from legmocap.kinematics.landmarks import ANGLES


def test_statistics_against_hand_computed_values() -> None:
    a = np.array([1.0, 2.0, 3.0, 4.0])
    b = np.array([0.0, 2.0, 2.0, 5.0])
    # d = [1, 0, 1, -1]
    s = angle_stats(a, b)
    assert s.n == 4
    assert s.rms == pytest.approx(math.sqrt(3 / 4))
    assert s.mean_diff == pytest.approx(0.25)
    assert s.sd_diff == pytest.approx(math.sqrt(2.75 / 3))
    assert s.peak_diff == pytest.approx(4.0 - 5.0)
    assert s.mae == pytest.approx(0.75)
    assert s.rom_error == pytest.approx((4 - 1) - (5 - 0))
    assert s.r == pytest.approx(7.5 / math.sqrt(5 * 12.75))
    assert list(s.to_dict()) == list(STATISTICS)


def test_statistics_skip_nan_and_flat() -> None:
    s = angle_stats(np.array([1.0, np.nan, 3.0, 5.0]), np.array([1.0, 9.0, np.nan, 4.0]))
    assert s.n == 2
    assert s.rms == pytest.approx(math.sqrt(0.5))
    assert s.peak_diff == pytest.approx(1.0)
    flat = angle_stats(np.ones(5), np.arange(5.0))
    assert math.isnan(flat.r) and flat.to_dict()["r"] is None
    empty = angle_stats(np.full(3, np.nan), np.ones(3))
    assert empty.n == 0 and math.isnan(empty.rms)


def test_resample_keeps_gaps() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0])
    y = np.array([0.0, 10.0, np.nan, 30.0])
    out = resample(t, y, np.array([-0.5, 0.0, 0.5, 1.0, 1.5, 2.5, 3.0, 3.5]))
    np.testing.assert_allclose(out[[1, 2, 3, 6]], [0.0, 5.0, 10.0, 30.0])
    assert np.isnan(out[[0, 4, 5, 7]]).all()


def test_parse_cycle() -> None:
    assert parse_cycle("whole") is None
    assert parse_cycle("knee10") == 10.0
    assert parse_cycle("Knee12.5") == 12.5
    with pytest.raises(AnalysisError, match="knee<degrees>"):
        parse_cycle("gait")


def _bump(t: np.ndarray, t0: float, t1: float, peak: float) -> np.ndarray:
    """A raised-cosine movement from 0 at t0 to peak and back to 0 at t1."""
    x = np.clip((t - t0) / (t1 - t0), 0, 1)
    return peak * 0.5 * (1 - np.cos(2 * np.pi * x))


def test_cycle_detection_on_synthetic_curves() -> None:
    t = np.linspace(0, 4, 4001)
    knee = _bump(t, 1.0, 3.0, 90.0)
    t0, t1 = find_cycle(t, knee, 10.0)
    # 90 * 0.5 * (1 - cos(2 pi x)) = 10  ->  x = acos(1 - 2/9) / (2 pi)
    x = math.acos(1 - 20 / 90) / (2 * math.pi)
    assert t0 == pytest.approx(1.0 + 2 * x, abs=1e-5)
    assert t1 == pytest.approx(3.0 - 2 * x, abs=1e-5)
    # a small excursion and a longer one: the longer one wins; other threshold
    knee2 = _bump(t, 0.2, 0.6, 15.0) + _bump(t, 1.0, 3.0, 60.0)
    t0, t1 = find_cycle(t, knee2, 12.0)
    assert 1.0 < t0 < 1.5 and 2.5 < t1 < 3.0
    with pytest.raises(AnalysisError, match="never rises above 10 deg"):
        find_cycle(t, np.full(t.size, 5.0), 10.0)
    with pytest.raises(AnalysisError, match="never falls below"):
        find_cycle(t, np.clip(knee, 0, None) + 20 * (t > 2), 10.0)


def _trial(t: np.ndarray, t0: float = 1.0, t1: float = 3.0) -> dict[str, np.ndarray]:
    return {
        "hip_flexion": _bump(t, t0, t1, 40.0),
        "hip_adduction": 3 * np.sin(2 * np.pi * 0.5 * t),
        "hip_internal_rotation": -2 + 4 * np.sin(2 * np.pi * 0.3 * t),
        "knee_flexion": _bump(t, t0, t1, 90.0),
        "ankle_dorsiflexion": 0.3 * _bump(t, t0, t1, 60.0) - 5,
    }


def test_compare_identical_curves_at_different_rates() -> None:
    ta = np.arange(0, 4, 1 / 30)
    tb = np.arange(0, 4, 1 / 100)
    c = compare_angles(ta, _trial(ta), tb, _trial(tb))
    assert c.angles == ANGLES
    for name in ANGLES:
        assert c.stats[name].rms < 0.1, name
        assert c.stats[name].r > 0.999
    # common samples at the lower rate, inside the knee-10 cycle
    assert np.median(np.diff(c.times_s)) == pytest.approx(1 / 30)
    assert 1.1 < c.cycle_s[0] < 1.3 and 2.7 < c.cycle_s[1] < 2.9
    d = c.to_dict()
    assert set(d) == {"angles", "samples", "cycle"}
    assert set(d["angles"]["knee_flexion"]) == set(STATISTICS)
    assert d["samples"] == c.samples == len(c.times_s)


def test_known_bias_and_whole_cycle() -> None:
    t = np.arange(0, 4, 0.01)
    ref = _trial(t)
    est = {k: v + 2.0 for k, v in ref.items()}
    c = compare_angles(t, est, t, ref, cycle="whole")
    assert c.cycle_s == (pytest.approx(t[0]), pytest.approx(t[-1]))
    for name in ANGLES:
        s = c.stats[name]
        assert s.mean_diff == pytest.approx(2.0)
        assert s.rms == pytest.approx(2.0)
        assert s.sd_diff == pytest.approx(0.0, abs=1e-9)
        assert s.peak_diff == pytest.approx(2.0)
        assert s.rom_error == pytest.approx(0.0, abs=1e-9)


def test_time_alignment_with_a_known_offset() -> None:
    ta = np.arange(0, 5, 1 / 30)
    tb = np.arange(0, 5, 1 / 100)
    lag = 0.37  # the reference's clock runs 0.37 s behind: t_a = t_b + 0.37
    est = _trial(ta, 1.37, 3.37)
    ref = _trial(tb, 1.0, 3.0)
    wrong = compare_angles(ta, est, tb, ref)
    assert wrong.stats["knee_flexion"].rms > 10
    right = compare_angles(ta, est, tb, ref, offset_s=lag)
    assert right.stats["knee_flexion"].rms < 0.1
    assert right.cycle_s[0] == pytest.approx(1.37 + 0.2, abs=0.05)
    auto = compare_angles(ta, est, tb, ref, align="xcorr")
    assert auto.offset_s == pytest.approx(lag, abs=0.005)
    assert auto.stats["knee_flexion"].rms < 0.5
    # a coarse offset plus xcorr refinement
    both = compare_angles(ta, est, tb, ref, offset_s=0.3, align="xcorr")
    assert both.offset_s == pytest.approx(lag, abs=0.005)


def test_xcorr_with_untracked_gap_and_clock_far_apart() -> None:
    ta = np.arange(100.0, 104.0, 1 / 30)
    tb = np.arange(0, 6, 1 / 60)
    knee_a = _bump(ta, 101.0, 103.0, 80.0)
    knee_a[30:40] = np.nan
    knee_b = _bump(tb, 2.0, 4.0, 80.0)
    off, r = estimate_offset_xcorr(ta, knee_a, tb, knee_b)
    assert off == pytest.approx(99.0, abs=0.01)
    assert r > 0.99


def test_untracked_samples_are_left_out() -> None:
    t = np.arange(0, 4, 0.02)
    ref = _trial(t)
    est = {k: v.copy() for k, v in ref.items()}
    for v in est.values():
        v[100:110] = np.nan
    c = compare_angles(t, est, t, ref)
    assert c.stats["knee_flexion"].n < c.samples
    assert c.stats["knee_flexion"].rms == pytest.approx(0.0, abs=1e-9)


def test_array_input_and_angle_subset() -> None:
    t = np.arange(0, 4, 0.02)
    arr = np.column_stack([_trial(t)[n] for n in ANGLES])
    ref = {"knee_flexion": _trial(t)["knee_flexion"], "hip_flexion": _trial(t)["hip_flexion"]}
    c = compare_angles(t, arr, t, ref)
    assert c.angles == ("hip_flexion", "knee_flexion")


def test_mismatched_inputs_give_one_line_errors() -> None:
    t = np.arange(0, 4, 0.02)
    with pytest.raises(AnalysisError, match="no common time span"):
        compare_angles(t, _trial(t), t + 10, _trial(t))
    with pytest.raises(AnalysisError, match="reference has no knee_flexion"):
        compare_angles(t, _trial(t), t, {"hip_flexion": _trial(t)["hip_flexion"]})
    with pytest.raises(AnalysisError, match="no angle in common"):
        compare_angles(t, _trial(t), t, {"pelvis_tilt": t})
    with pytest.raises(AnalysisError, match="reference has no ankle_dorsiflexion"):
        compare_angles(t, _trial(t), t, {"knee_flexion": t}, angles=["ankle_dorsiflexion"])
    with pytest.raises(AnalysisError, match="align must be"):
        compare_angles(t, _trial(t), t, _trial(t), align="magic")


def test_normalise_cycle_spans_the_cycle() -> None:
    t = np.arange(0, 4, 1 / 30)
    c = compare_angles(t, _trial(t), t, _trial(t))
    pct, a, b = normalise_cycle(c)
    assert pct[0] == 0 and pct[-1] == 100 and pct.size == 101
    assert np.isfinite(a["knee_flexion"]).all() and np.isfinite(b["knee_flexion"]).all()
    assert a["knee_flexion"][0] == pytest.approx(10.0, abs=3.0)
    assert a["knee_flexion"][50] == pytest.approx(90.0, abs=1.0)


def test_summary_across_trials() -> None:
    t = np.arange(0, 4, 0.01)
    ref = _trial(t)
    cs = [
        compare_angles(t, {k: v + bias for k, v in ref.items()}, t, ref, cycle="whole")
        for bias in (1.0, 3.0)
    ]
    s = summarise_comparisons(cs)
    assert s.mean["knee_flexion"]["mean_diff"] == pytest.approx(2.0)
    assert s.sd["knee_flexion"]["mean_diff"] == pytest.approx(math.sqrt(2.0))
    assert s.n_trials["hip_flexion"] == 2
    d = s.to_dict()
    assert d["angles"]["knee_flexion"]["rms"]["mean"] == pytest.approx(2.0)
    one = summarise_comparisons(cs[:1]).to_dict()
    assert one["angles"]["knee_flexion"]["rms"]["sd"] is None
    with pytest.raises(AnalysisError):
        summarise_comparisons([])


@settings(max_examples=25, deadline=None)
@given(
    shift=st.floats(-1e4, 1e4),
    bias=st.floats(-20, 20),
    gain=st.floats(0.5, 2.0),
    rate=st.sampled_from([15.0, 30.0, 100.0]),
)
def test_invariants_of_the_statistics(shift: float, bias: float, gain: float, rate: float):
    """Moving both clocks changes nothing; a bias moves only the mean (and peak) difference;
    a gain about zero changes nothing of r."""
    t = np.arange(0, 4, 1 / rate)
    ref = _trial(t)
    est = {k: gain * v for k, v in ref.items()}
    base = compare_angles(t, est, t, ref)
    moved = compare_angles(t + shift, est, t + shift, ref)
    biased = compare_angles(t, {k: v + bias for k, v in est.items()}, t, ref)
    for name in ANGLES:
        a, b, c = base.stats[name], moved.stats[name], biased.stats[name]
        assert b.rms == pytest.approx(a.rms, abs=1e-6)
        assert c.mean_diff == pytest.approx(a.mean_diff + bias, abs=1e-6)
        assert c.peak_diff == pytest.approx(a.peak_diff + bias, abs=1e-6)
        assert c.sd_diff == pytest.approx(a.sd_diff, abs=1e-6)
        assert c.rom_error == pytest.approx(a.rom_error, abs=1e-6)
        assert c.r == pytest.approx(a.r, abs=1e-9) and a.r == pytest.approx(1.0)
