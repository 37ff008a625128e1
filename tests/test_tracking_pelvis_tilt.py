"""The pelvis's tilt refitted on its own data (``tracking/pelvis_tilt.py``): the turn about
the hip holds the leg, the hip spring's rows and weight, a misplaced hip centre that tilts
the articulated fit's pelvis in deep flexion but not the refit's, and the tracker refitting
only the fits as tight as its recent ones."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _tracking_fixtures import INTRINSICS, make_model, pose, render_cloud

from legmocap.config import TrackConfig
from legmocap.geometry.rotations import matrix_to_rotvec
from legmocap.models.articulated import forward_kinematics, left_thigh_pose
from legmocap.tracking.chain import apply_increment, hip_centre_m, turn_pelvis_about_hip
from legmocap.tracking.closest import config_index
from legmocap.tracking.lm import solve_lm
from legmocap.tracking.pelvis_tilt import hip_spring_weight, refit_pelvis_tilt
from legmocap.tracking.terms import frame_data, hip_spring_rows


@pytest.fixture(scope="module")
def leg():
    return make_model(seed=5, left_thigh=True)


def test_turning_the_pelvis_about_the_hip_holds_the_leg(leg):
    model, _ = leg
    q = np.r_[pose(model, (50, 8, -6), 60, 10, pelvis_rot_deg=(3, -4, 5)), np.radians([5, 2, 1])]
    turned = turn_pelvis_about_hip(model, q, np.radians(7.0))
    before, after = forward_kinematics(model, q[:11]), forward_kinematics(model, turned[:11])
    np.testing.assert_allclose(after[1:], before[1:], atol=1e-12)  # thigh, shank, foot
    np.testing.assert_allclose(hip_centre_m(model, turned), hip_centre_m(model, q), atol=1e-12)
    # the pelvis turned 7 deg about its own Z axis
    turn = matrix_to_rotvec(before[0][:3, :3].T @ after[0][:3, :3])
    np.testing.assert_allclose(np.degrees(turn), [0.0, 0.0, 7.0], atol=1e-9)
    # the left thigh held too
    np.testing.assert_allclose(
        left_thigh_pose(model, after[0], turned[11:14])[:3, :3],
        left_thigh_pose(model, before[0], q[11:14])[:3, :3],
        atol=1e-12,
    )


def test_hip_spring_rows_are_the_hip_centres_derivative(leg):
    model, _ = leg
    q = pose(model, (30, 5, 0), 20, 0, pelvis_rot_deg=(10, -20, 5))
    target = hip_centre_m(model, q) + np.array([0.004, -0.002, 0.007])
    A, r, w = hip_spring_rows(q, model.hip_in_pelvis_m, target, 2.0)
    np.testing.assert_allclose(r, hip_centre_m(model, q) - target, atol=1e-15)
    assert np.all(w == 2.0)
    eps = 1e-6
    for j in range(11):
        d = np.zeros(11)
        d[j] = eps
        plus, minus = apply_increment(q, d), apply_increment(q, -d)
        fd = (hip_centre_m(model, plus) - hip_centre_m(model, minus)) / (2 * eps)
        np.testing.assert_allclose(A[:, j], fd, atol=1e-8)


def test_the_hip_spring_lets_go_as_the_hip_turns(leg):
    model, _ = leg
    standing = hip_spring_weight(model, model.q_scan, 0.02)
    assert standing == pytest.approx(0.02 / 0.05**2)
    q = model.q_scan.copy()
    q[6] += np.radians(90.0)
    assert hip_spring_weight(model, q, 0.02) == pytest.approx(0.02 / 2.0, rel=1e-9)


def _moved_hip_centre(model, offset_m):
    """The model with its hip centre moved by offset_m (scan frame) in both segments."""
    Rp = model.segments[0].T_scan_segment[:3, :3]
    Rt = model.segments[1].T_scan_segment[:3, :3]
    return dataclasses.replace(
        model,
        hip_in_pelvis_m=model.hip_in_pelvis_m + Rp.T @ offset_m,
        hip_in_thigh_m=model.hip_in_thigh_m + Rt.T @ offset_m,
    )


def test_a_misplaced_hip_centre_tilts_the_articulated_fit_not_the_refit(leg):
    """Data of the true leg at 90 deg of hip and knee flexion, fitted with the hip centre
    12 mm off (the regression's error on the simulator is 5-10 mm): the articulated fit tilts
    the pelvis 5 deg to put its hip centre where the thigh's data need it. The refit on the
    pelvis's own data takes the tilt back: all of it without the hip spring, part of it
    with the default spring (which holds the pelvis where its own data are few)."""
    model, dense = leg
    q_true = pose(model, (90, 0, 0), 90, 0)
    cloud = render_cloud(model, dense, q_true, noise_m=0.001, rng=np.random.default_rng(2))
    wrong = _moved_hip_centre(model, np.array([0.0, -0.012, 0.0]))
    R_true = forward_kinematics(model, q_true)[0][:3, :3]

    def tilt_error_deg(q):
        R = forward_kinematics(wrong, q[:11])[0][:3, :3]
        return abs(np.degrees(matrix_to_rotvec(R_true.T @ R)[2]))

    errors = []
    for spring in (0.0, TrackConfig().pelvis_refit_hip_spring):
        cfg = TrackConfig(left_thigh=False, pelvis_refit_hip_spring=spring)
        index = config_index(wrong, cfg)
        frame = frame_data(cloud, cfg, np.random.default_rng(0))
        fit = solve_lm(wrong, index, frame, q_true, cfg, INTRINSICS)
        refit = refit_pelvis_tilt(wrong, index, frame, fit, cfg, INTRINSICS)
        np.testing.assert_allclose(  # the leg where the articulated fit put it
            forward_kinematics(wrong, refit.q)[1:], forward_kinematics(wrong, fit.q)[1:],
            atol=1e-12,
        )  # fmt: skip
        errors.append((tilt_error_deg(fit.q), tilt_error_deg(refit.q)))
    (fit_free, refit_free), (fit_default, refit_default) = errors
    assert fit_free > 4.0 and fit_default > 4.0
    assert refit_free < 0.5
    assert refit_default < 0.7 * fit_default


def test_only_a_fit_as_tight_as_the_recent_ones_is_refitted(leg, monkeypatch):
    """A frame fitted loosely (here: 6 mm of noise after frames with 1 mm) keeps the
    articulated fit's pelvis: a smeared swing's pelvis data are not trusted (realistic kick:
    the refit turned such a frame's tilt 5 deg)."""
    import legmocap.tracking.tracker as tracker_module
    from legmocap.tracking import Tracker

    model, dense = leg
    calls = []
    real = tracker_module.refit_pelvis_tilt

    def recording(*args, **kwargs):
        calls.append(args[3].stats.rmse_m)
        return real(*args, **kwargs)

    monkeypatch.setattr(tracker_module, "refit_pelvis_tilt", recording)
    floor = np.array([0.0, -1.0, 0.0, 0.65])
    tracker = Tracker(model, TrackConfig(left_thigh=False), INTRINSICS, floor_plane=floor)
    q = pose(model, (20, 0, 0), 20, 0)
    rng = np.random.default_rng(4)
    for k in range(8):  # the first frame is the global search's, the others are refitted
        tracker.step(render_cloud(model, dense, q, time_s=k / 30, noise_m=0.001, rng=rng))
    assert len(calls) == 7 and max(calls) < 0.003
    tracker.step(render_cloud(model, dense, q, time_s=8 / 30, noise_m=0.006, rng=rng))
    assert len(calls) == 7
    tracker.step(render_cloud(model, dense, q, time_s=9 / 30, noise_m=0.001, rng=rng))
    assert len(calls) == 8
