"""The model-fit warning of ``legmocap track``: a leg segment that fits far worse than the
others (``pipeline.model_fit``), from ``TrialResult.segment_fit_m``."""

from __future__ import annotations

import dataclasses

import numpy as np
from test_result_file import _trial

from legmocap.cli.track_cmd import _print_summaries
from legmocap.pipeline.model_fit import poorly_fitted
from legmocap.pipeline.track import TrialSummary


def test_a_foot_fitting_twice_as_loosely_as_thigh_and_shank_is_flagged():
    # medians measured on the simulated sessions (mm): a good model, the misplaced malleolus
    assert poorly_fitted(np.array([3.4, 2.8, 2.4, 3.8]) * 1e-3) == ()
    assert poorly_fitted(np.array([3.6, 2.9, 2.4, 5.1]) * 1e-3) == ("foot",)
    assert poorly_fitted(np.array([3.6, 2.8, 2.6, 7.0]) * 1e-3) == ("foot",)
    assert poorly_fitted(np.array([3.0, 7.0, 2.6, 3.0]) * 1e-3) == ("thigh",)
    # all loose alike (noisier data, not one wrong segment), a high pelvis, a foot never seen
    assert poorly_fitted(np.array([3.0, 5.0, 5.0, 5.5]) * 1e-3) == ()
    assert poorly_fitted(np.array([9.0, 2.8, 2.6, 3.0]) * 1e-3) == ()
    assert poorly_fitted(np.array([3.0, 2.8, 2.6, np.nan]) * 1e-3) == ()


def test_segment_fit_is_the_median_over_the_frames_where_the_segment_was_seen():
    trial = _trial("t", 40, seed=3)
    rms = np.full((40, 4), 0.003)
    rms[:, 3] = np.linspace(0.001, 0.009, 40)
    observed = np.ones((40, 4), bool)
    observed[20:, 3] = False  # the foot unseen in the second half
    trial = dataclasses.replace(trial, segment_rmse_m=rms, segment_observed=observed)
    seen = trial.tracked & observed[:, 3]
    fit = trial.segment_fit_m
    np.testing.assert_allclose(fit[:3], 0.003)
    np.testing.assert_allclose(fit[3], np.median(rms[seen, 3]))
    none = dataclasses.replace(trial, segment_observed=np.zeros((40, 4), bool))
    assert np.all(np.isnan(none.segment_fit_m))


def test_track_prints_a_warning_naming_the_segment_and_its_landmarks(capsys):
    summary = TrialSummary("flex90", 60, 57, 1, 0, 2, 25.0, segment_fit_m=(3.6e-3, 2.8e-3,
                           2.6e-3, 7.0e-3), poor_fit=("foot",))  # fmt: skip
    _print_summaries([summary])
    out = capsys.readouterr()
    assert "trial flex90: 60 frames" in out.out
    assert "warning: trial flex90: the foot fits at 7.0 mm RMS (thigh 2.8, shank 2.6 mm)" in out.err
    assert "RANK, RANM, RHEE, RMT1, RMT5" in out.err
    _print_summaries([dataclasses.replace(summary, poor_fit=())])
    assert "warning" not in capsys.readouterr().err
