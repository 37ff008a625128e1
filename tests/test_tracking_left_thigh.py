"""The left thigh in the chain (14 coordinates): its Jacobians (its normal equations:
``test_tracking_kernels.py``), and the pelvis yaw its view observes (which the leg's lateral
view alone does not)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _tracking_fixtures import (
    INTRINSICS,
    finite_difference_jacobians,
    make_model,
    pose,
    render_cloud,
)

from legmocap.config import TrackConfig
from legmocap.geometry.rotations import rotvec_to_matrix
from legmocap.models.articulated import forward_kinematics, left_thigh_pose
from legmocap.tracking import Tracker
from legmocap.tracking.chain import chain_state
from legmocap.tracking.closest import config_index
from legmocap.tracking.lm import solve_lm
from legmocap.tracking.terms import frame_data


@pytest.fixture(scope="module")
def leg2():
    return make_model(left_thigh=True)


def _q14(model, t_s: float) -> np.ndarray:
    """Gait-like: the hips swing in antiphase (+-20 deg) and the pelvis yaws +-5 deg."""
    s = np.sin(2 * np.pi * t_s)
    q = pose(model, hip_deg=(20 * s, 0, 0), knee_deg=25 + 20 * s, ankle_deg=5 * s,
             pelvis_rot_deg=(0.0, 5.0 * s, 0.0))  # fmt: skip
    return np.r_[q, np.radians([-20 * s, 0.0, 0.0])]


def _poses(model, q):
    P = forward_kinematics(model, q)
    return np.concatenate([P, left_thigh_pose(model, P[0], q[11:14])[None]])


def test_left_thigh_jacobian_matches_finite_differences(leg2):
    model, _ = leg2
    q = _q14(model, 0.2)
    q[11:14] += np.radians([3.0, 4.0, 6.0])
    st = chain_state(model, q)
    assert st.poses.shape == (5, 4, 4)
    np.testing.assert_allclose(st.poses, _poses(model, q), atol=1e-12)
    for k, J in enumerate(finite_difference_jacobians(model, q, lambda q: _poses(model, q))):
        # the leg's hinges and hip do not move the left thigh, the left hip moves it alone
        moved = np.abs(J).max(axis=(0, 1)) > 0
        assert moved[6:11].any() == (1 <= k <= 3) and moved[11:13].all() == (k == 4)


def _yaw_errors_deg(model, dense, config) -> np.ndarray:
    tracker = Tracker(model, config, INTRINSICS)
    errors = []
    for i in range(31):
        t = i / 30.0
        q = _q14(model, t)
        fit = tracker.step(render_cloud(model, dense, q, time_s=t))
        assert fit.status in ("tracked", "reinitialised") and fit.q.shape == (11,)
        E = rotvec_to_matrix(q[3:6]).T @ rotvec_to_matrix(fit.q[3:6])
        errors.append(np.degrees(np.arctan2(E[0, 2], E[2, 2])))  # about the pelvis's Y
    return np.abs(errors)


def test_the_left_thigh_observes_the_pelvis_yaw(leg2):
    """Noise-free gait-like frames: with the left thigh the yaw follows most of its +-5 deg;
    the leg alone leaves it near the first frame's (held by the yaw anchor). (This smooth
    synthetic thigh, a tapered elliptic cylinder, observes it less well than a body's:
    1.5 deg RMS here, 0.6-0.8 deg hip rotation on the simulator's gait.)"""
    model, dense = leg2
    with_left = _yaw_errors_deg(model, dense, TrackConfig())
    without = _yaw_errors_deg(model, dense, dataclasses.replace(TrackConfig(), left_thigh=False))
    rms_with, rms_without = np.sqrt(np.mean(with_left**2)), np.sqrt(np.mean(without**2))
    assert rms_with < 2.0 and rms_with < 0.6 * rms_without, (rms_with, rms_without)
    assert without.max() > 4.0, without.round(2)


def test_a_left_thigh_without_data_has_no_say_in_the_leg_fit(leg2):
    """A hidden left thigh (no data of its own: the cloud has none) posed off its rest, so
    that its model reaches past the silhouette and a few stray points match it, leaves the
    leg's fit as the leg alone gives it: it is out of the fit until its matches make
    ``min_segment_inliers`` (realistic gait, small body, seed 0: its stray matches and
    silhouette rows turned the pelvis tilt 17 deg wrong). The synthetic pelvis, an
    ellipsoid seen from the side, barely observes its tilt, so one stray match turned it
    11 deg in one iteration before."""
    model, dense = leg2
    q = pose(model, hip_deg=(10, 0, 0), knee_deg=20)
    hidden = dataclasses.replace(model, left_thigh=None)
    cloud = render_cloud(hidden, dense, q, noise_m=0.001, rng=np.random.default_rng(1))
    cfg = TrackConfig()
    frame = frame_data(cloud, cfg, np.random.default_rng(0))
    alone = solve_lm(model, config_index(model, cfg), frame, q, cfg, INTRINSICS)
    with_left = config_index(model, cfg, left_thigh=True)
    for left_deg in (-40.0, 0.0, 40.0):
        q14 = np.r_[q, np.radians([left_deg, 0.0, 0.0])]
        res = solve_lm(model, with_left, frame, q14, cfg, INTRINSICS)
        assert res.stats.left_inliers < cfg.min_segment_inliers
        E = rotvec_to_matrix(res.q[3:6]) @ rotvec_to_matrix(alone.q[3:6]).T
        turn_deg = np.degrees(np.arccos(np.clip((np.trace(E) - 1) / 2, -1.0, 1.0)))
        assert turn_deg < 0.15, (left_deg, turn_deg)
        assert np.linalg.norm(res.q[:3] - alone.q[:3]) < 5e-4
        assert np.degrees(np.abs(res.q[6:11] - alone.q[6:11])).max() < 0.15
