"""The low-pass warning of ``legmocap track`` and the report (``pipeline.filter_check``): a
trial whose movement is faster than the configured cut-off passes."""

from __future__ import annotations

import dataclasses

import numpy as np
from test_kinematics_cutoff import FAST, FS_HZ, SLOW, T_S
from test_result_file import _trial

from legmocap.cli.track_cmd import _print_summaries
from legmocap.kinematics.cutoff import CutoffAdvice, cutoff_advice
from legmocap.pipeline.filter_check import trial_cutoff_advice
from legmocap.pipeline.report import _cutoff_html
from legmocap.pipeline.track import TrialSummary


def _angles(knee_deg: np.ndarray, seed: int = 0) -> np.ndarray:
    """(T, 5) deg: slow hip angles and ankle, the given knee, each with 0.5 deg noise."""
    rng = np.random.default_rng(seed)
    cols = [SLOW, 0.3 * SLOW, 0.2 * SLOW, knee_deg, 0.5 * SLOW]
    return np.stack(cols, 1) + rng.normal(0.0, 0.5, (len(T_S), 5))


def _tracked(angles_deg: np.ndarray):
    trial = _trial("gait", len(T_S), seed=1)
    return dataclasses.replace(trial, times_s=T_S, angles_rad_raw=np.radians(angles_deg))


def test_only_the_fast_angle_of_a_trial_is_named():
    names = ("hip_flexion", "hip_adduction", "hip_internal_rotation", "knee_flexion", "ankle")
    advice = cutoff_advice(_angles(FAST), names, FS_HZ, 2.0)
    assert [a.angle for a in advice] == ["knee_flexion"]
    assert cutoff_advice(_angles(SLOW), names, FS_HZ, 2.0) == ()


def test_an_angle_with_content_up_to_the_nyquist_frequency_is_judged_by_the_trials_noise():
    # a knee whose movement reaches 12 Hz passes its own content for noise (its residual
    # line's intercept is high); the other angles' noise shows the filter takes signal
    knee = FAST + 4.0 * np.sin(2 * np.pi * 9.0 * T_S) + 3.0 * np.sin(2 * np.pi * 12.0 * T_S)
    names = ("a", "b", "c", "knee", "e")
    (advice,) = cutoff_advice(_angles(knee), names, FS_HZ, 2.0)
    assert advice.angle == "knee" and advice.noise_deg < 1.0 and advice.suggested_hz > 6.0


def test_trial_advice_reads_the_raw_angles_and_their_sampling_rate():
    (advice,) = trial_cutoff_advice(_tracked(_angles(FAST)), 2.0)
    assert advice.angle == "knee_flexion" and advice.suggested_hz > 3.0
    assert trial_cutoff_advice(_tracked(_angles(FAST)), 8.0) == ()  # a cut-off that passes it
    assert trial_cutoff_advice(_tracked(_angles(SLOW)), 2.0) == ()


def test_track_and_report_print_the_warning_with_the_suggested_cutoff(capsys):
    advice = (CutoffAdvice("knee_flexion", 5.2, 0.7, 4.6),)
    summary = TrialSummary("gait", 31, 30, 0, 0, 1, 20.0, cutoff_advice=advice, cutoff_hz=2.0)
    _print_summaries([summary])
    err = capsys.readouterr().err
    assert "warning: trial gait: the 2 Hz low-pass changes knee flexion by 5.2 deg RMS" in err
    assert "suggests about 4.6 Hz" in err and "legmocap refilter RESULT --cutoff 4.6" in err
    _print_summaries([dataclasses.replace(summary, cutoff_advice=())])
    assert "warning" not in capsys.readouterr().err
    html = _cutoff_html(_tracked(_angles(FAST)), {"filter_cutoff_hz": 2.0, "filter_order": 2})
    assert "Warning" in html and "knee flexion" in html
    assert _cutoff_html(_tracked(_angles(SLOW)), {"filter_cutoff_hz": 2.0}) == ""
    assert _cutoff_html(_tracked(_angles(FAST)), {}) == ""  # no cut-off on record
