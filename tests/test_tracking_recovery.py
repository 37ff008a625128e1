"""The articulated tracker recovers known poses of a synthetic leg (see _tracking_fixtures)."""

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
from legmocap.errors import TrackingError
from legmocap.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix
from legmocap.models.articulated import forward_kinematics
from legmocap.tracking import FrameFit, Tracker
from legmocap.tracking.chain import chain_state
from legmocap.tracking.closest import model_index
from legmocap.tracking.complex import full_to_q, q_to_full
from legmocap.tracking.lm import FitStats
from legmocap.tracking.terms import correspondences

#: the synthetic camera is upright: up is camera -y
FLOOR = np.array([0.0, -1.0, 0.0, 0.65])


@pytest.fixture(scope="module")
def leg():
    return make_model()


def motion(model, t: float) -> np.ndarray:
    s = np.sin(2 * np.pi * 0.7 * t)
    return pose(model, (20 + 20 * s, 5 * s, 8 * s), 30 + 30 * s, 5 * s, shift_m=(0.02 * s, 0, 0))


def track(model, dense, times, noise_m, config=None, seed=1, **kw):
    rng = np.random.default_rng(seed)
    tracker = Tracker(model, config or TrackConfig(), INTRINSICS, floor_plane=FLOOR, **kw)
    fits, truth = [], []
    for t in times:
        q = motion(model, t)
        fits.append(tracker.step(render_cloud(model, dense, q, time_s=t, noise_m=noise_m, rng=rng)))
        truth.append(q)
    return fits, np.array(truth)


def joint_errors_deg(fits, truth) -> np.ndarray:
    return np.degrees(np.array([f.q[6:] for f in fits]) - truth[:, 6:])


def test_noise_free_sequence_recovers_known_poses(leg):
    model, dense = leg
    fits, truth = track(model, dense, np.arange(8) / 30, noise_m=0.0)
    assert all(f.status == "tracked" for f in fits)
    err = joint_errors_deg(fits, truth)
    assert np.sqrt(np.mean(err**2, axis=0)).max() < 0.5
    assert np.abs(err).max() < 1.0
    pelvis = np.array([f.q[:3] for f in fits]) - truth[:, :3]
    assert np.abs(pelvis).max() < 0.005
    # the image confirms the visible model points of the leg segments (model-side coverage)
    cov = np.array([f.segment_coverage for f in fits])
    assert np.all(cov[:, 1:] > 0.9) and np.all(cov[:, 1:] <= 1.0)


def test_coarse_to_fine_iterations_reach_the_same_poses(leg):
    """coarse_data_points: the first iterations on a subsample, the last on every point;
    fewer closest-point evaluations for (within noise) the same fit."""
    model, dense = leg
    times = np.arange(8) / 30
    fine, truth = track(model, dense, times, noise_m=0.002, seed=2)
    coarse, _ = track(model, dense, times, noise_m=0.002, seed=2,
                      config=TrackConfig(coarse_data_points=500))  # fmt: skip
    assert all(f.status == "tracked" for f in coarse)
    err = joint_errors_deg(coarse, truth)
    assert np.sqrt(np.mean(err**2, axis=0)).max() <= 1.0
    qc, qf = (np.array([f.q[6:] for f in fits]) for fits in (coarse, fine))
    gap = np.degrees(np.abs(qc - qf))
    assert gap.max() < 0.5


def test_kinect_noise_sequence_meets_the_clean_target(leg):
    model, dense = leg
    fits, truth = track(model, dense, np.arange(8) / 30, noise_m=0.002, seed=2)
    err = joint_errors_deg(fits, truth)
    assert np.sqrt(np.mean(err**2, axis=0)).max() <= 1.0
    f = fits[-1]
    assert isinstance(f, FrameFit) and f.converged and f.rmse_m < 0.005 and f.inlier_ratio > 0.9
    assert f.segment_inliers.shape == (4,) and np.all(f.segment_inliers > 10)


def test_joint_constraints_hold_exactly(leg):
    model, dense = leg
    fits, _ = track(model, dense, np.arange(4) / 30, noise_m=0.002)
    for f in fits:
        P = forward_kinematics(model, f.q)

        def w(k, p, P=P):
            return P[k, :3, :3] @ p + P[k, :3, 3]

        assert np.allclose(w(0, model.hip_in_pelvis_m), w(1, model.hip_in_thigh_m), atol=1e-12)
        assert np.allclose(w(1, model.knee_in_thigh_m), w(2, model.knee_in_shank_m), atol=1e-12)
        assert np.allclose(w(2, model.ankle_in_shank_m), w(3, model.ankle_in_foot_m), atol=1e-12)
        knee_t = P[1, :3, :3] @ model.knee_axis_thigh
        knee_s = P[2, :3, :3] @ model.R0_thigh_shank.T @ model.knee_axis_thigh
        assert np.allclose(knee_t, knee_s, atol=1e-12)


def test_first_frame_found_without_a_guess_in_any_camera_pose(leg):
    """Global registration: the model's scan frame is not the camera frame."""
    model, dense = leg
    # a standing-like start (hip adduction and rotation as in the scan: the first frame's
    # pose prior assumes it), seen from another camera pose
    q = pose(model, (35, 0, 0), 50, 10, shift_m=(0.1, -0.05, 0.2), pelvis_rot_deg=(0, 25, 0))
    cloud = render_cloud(model, dense, q, noise_m=0.0015)
    fit = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR).step(cloud)
    assert fit.status == "tracked"
    assert np.abs(np.degrees(fit.q[6:] - q[6:])).max() < 2.0


def test_initial_pose_is_used_when_it_fits(leg):
    model, dense = leg
    q = motion(model, 0.0)
    cloud = render_cloud(model, dense, q, noise_m=0.0)
    near = q.copy()
    near[6:] += np.radians(3.0)
    fit = Tracker(model, TrackConfig(), INTRINSICS, initial_q=near).step(cloud)
    assert fit.status == "tracked" and np.abs(np.degrees(fit.q[6:] - q[6:])).max() < 1.0
    with pytest.raises(TrackingError):
        Tracker(model, TrackConfig(), INTRINSICS, initial_q=np.zeros(5))


def test_analytic_jacobian_matches_finite_differences(leg):
    model, _ = leg
    finite_difference_jacobians(model, motion(model, 0.3), lambda q: forward_kinematics(model, q))


def test_compiled_closest_points_agree_with_kdtree(leg):
    model, dense = leg
    q = motion(model, 0.2)
    cloud = render_cloud(model, dense, q, noise_m=0.002)
    cfg = TrackConfig()
    st = chain_state(model, q)
    s1, _, d1, _, _ = correspondences(st, model_index(model, method="grid"), cloud.points_m, cfg)
    s2, _, d2, _, _ = correspondences(st, model_index(model, method="kdtree"), cloud.points_m, cfg)
    both = (s1 >= 0) & (s2 >= 0)
    assert both.mean() > 0.9
    assert np.mean(s1[both] == s2[both]) > 0.97
    assert np.mean(np.abs(d1[both] - d2[both]) < 1e-9) > 0.9
    assert np.all(d1[both] >= d2[both] - 1e-12)  # the k-d tree is exact


def test_nearest_silhouette_pixels_are_exact():
    """The per-point search of the silhouette term finds pixels exactly as near as a
    Euclidean distance transform of the mask does, and ties pull symmetrically."""
    from scipy import ndimage

    from legmocap.tracking.kernels import nearest_set_pixels

    rng = np.random.default_rng(3)
    mask = np.zeros((120, 160), bool)
    mask[30:70, 50:90] = True
    mask[rng.integers(0, 120, 40), rng.integers(0, 160, 40)] = True  # isolated pixels
    mask[50:55, 60:70] = False  # a hole
    mask[:12, :12] = False  # a corner with nothing set
    rows, cols = rng.integers(0, 120, 500), rng.integers(0, 160, 500)
    bounds = (0, 120, 0, 160)
    r, c = nearest_set_pixels(mask, rows, cols, bounds)
    sr, sc = np.nonzero(mask)
    d2 = (sr[None, :] - rows[:, None]) ** 2 + (sc[None, :] - cols[:, None]) ** 2
    nearest = d2 == d2.min(axis=1, keepdims=True)  # brute force, ties included
    n = nearest.sum(axis=1)
    np.testing.assert_allclose(r, (nearest * sr).sum(axis=1) / n, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c, (nearest * sc).sum(axis=1) / n, rtol=0, atol=1e-12)
    edt = ndimage.distance_transform_edt(~mask)  # the distance is the transform's
    np.testing.assert_array_equal(d2.min(axis=1), np.round(edt[rows, cols] ** 2))
    assert (n > 1).any()
    # two set pixels equally near: their mean, a pull straight along the symmetry axis
    two = np.zeros((20, 20), bool)
    two[5, 8] = two[5, 12] = True
    r, c = nearest_set_pixels(two, np.array([9]), np.array([10]), (0, 20, 0, 20))
    assert (r[0], c[0]) == (5.0, 10.0)
    # searched within the bounds only; nothing set there -> NaN
    r, c = nearest_set_pixels(mask, np.array([5]), np.array([5]), (0, 10, 0, 10))
    assert np.isnan(r[0]) and np.isnan(c[0])


def test_full_coordinates_round_trip(leg):
    model, _ = leg
    q = motion(model, 0.4)
    np.testing.assert_allclose(full_to_q(model, q_to_full(model, q), q), q, atol=1e-9)


def test_complex_solver_tracks_a_short_sequence(leg):
    model, dense = leg
    cfg = dataclasses.replace(TrackConfig(), solver="complex", complex_max_evaluations=600)
    fits, truth = track(model, dense, np.arange(3) / 30, noise_m=0.0, config=cfg)
    assert all(f.tracked for f in fits)
    assert fits[1].iterations > 56  # 2 x 28 starting points were evaluated
    assert np.abs(joint_errors_deg(fits, truth)).max() < 12.0  # a baseline, not the tracker


def test_pelvis_rotation_vector_stays_continuous(leg):
    """q[3:6] is near a half turn for this camera: the tracker keeps it continuous."""
    model, dense = leg
    fits, truth = track(model, dense, np.arange(5) / 30, noise_m=0.0)
    r = np.array([f.q[3:6] for f in fits])
    assert np.abs(np.diff(r, axis=0)).max() < 0.1
    for f, q in zip(fits, truth, strict=False):
        dR = rotvec_to_matrix(f.q[3:6]) @ rotvec_to_matrix(q[3:6]).T
        assert np.degrees(np.linalg.norm(matrix_to_rotvec(dR))) < 1.0


def test_unseen_pelvis_orientation_is_held(leg):
    """While the last good frame's pelvis had fewer than ``pelvis_hold_inliers`` data
    inliers (behind a flexed thigh or the hanging arm: 2-7 of 3000 on the realistic
    rotation), its orientation prior weighs ``pelvis_hold_weight`` instead of the weak
    list/yaw and tilt weights, and tracking goes on. Here the synthetic pelvis is well seen
    (~700 inliers), so a threshold above that holds it on every frame."""
    model, dense = leg
    seen = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    cfg = dataclasses.replace(TrackConfig(), pelvis_hold_inliers=100_000)
    held = Tracker(model, cfg, INTRINSICS, floor_plane=FLOOR)
    rng = np.random.default_rng(3)
    for t in np.arange(6) / 30:
        s = np.sin(2 * np.pi * t)
        q = pose(model, (30 + 10 * s, 4 * s, 15 * s), 40 + 10 * s)  # the pelvis is still
        cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.002, rng=rng)
        for tracker in (seen, held):
            fit = tracker.step(cloud)
            assert fit.tracked
            dR = rotvec_to_matrix(fit.q[3:6]) @ rotvec_to_matrix(q[3:6]).T
            assert np.degrees(np.linalg.norm(matrix_to_rotvec(dR))) < 1.0
            assert np.abs(np.degrees(fit.q[6:] - q[6:])).max() < 1.5
    assert seen._solver_config() is seen.config  # ~700 pelvis inliers: seen
    c = held._solver_config()
    assert c.pelvis_prior_weight == cfg.pelvis_hold_weight
    # the tilt instead returns to the seen one (no frame here was seen: the first frame's)
    assert c.pelvis_tilt_prior_weight == cfg.pelvis_tilt_prior_weight
    np.testing.assert_allclose(held._held_tilt_ref(), held._anchor[3:6])  # the first pose
    assert seen._held_tilt_ref() is None
    no_pull = dataclasses.replace(cfg, pelvis_hold_tilt_weight=0.0)
    held._hold_pelvis, held.config = True, no_pull
    assert held._solver_config().pelvis_tilt_prior_weight == cfg.pelvis_hold_weight
    held.config = cfg
    # behind a thigh flexed past pelvis_hold_max_hip_flexion_deg the pelvis is not held: it
    # tilts with the movement
    for k in range(1, 6):
        q = pose(model, (30 + 7 * k, 0, 0), 40)
        cloud = render_cloud(model, dense, q, time_s=0.2 + k / 30, noise_m=0.002, rng=rng)
        assert held.step(cloud).tracked
    assert np.degrees(held._good[-1][1][6]) > cfg.pelvis_hold_max_hip_flexion_deg
    assert held._solver_config() is held.config


def test_a_leg_segment_fitting_much_looser_than_recently_fails(leg):
    """Every fit is held to the leg segments' recent RMS (twice their median + 1 mm): a
    swing fitted loosely to a smeared shank is searched again, not kept."""
    model, dense = leg
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    rms = lambda *mm: FitStats(0.003, 0.9, np.array([np.nan, *mm]) * 1e-3, np.full(4, 100))  # noqa: E731
    assert tracker._segments_like_recent(rms(9.0, 9.0, 9.0))  # no history yet: no check
    recent = FitStats(0.0027, 0.86, np.array([3.5, 2.6, 2.5, 3.4]) * 1e-3, np.full(4, 100))
    tracker._recent = [recent] * 5
    assert tracker._segments_like_recent(rms(3.0, 5.9, 7.5))
    assert tracker._segments_like_recent(rms(3.0, np.nan, 3.0))  # a segment without data
    assert not tracker._segments_like_recent(rms(3.0, 6.9, 3.0))
    # and a sequence of good frames builds the history and passes it
    fits, _ = track(model, dense, np.arange(8) / 30, noise_m=0.002, seed=4)
    assert all(f.status == "tracked" for f in fits)


def test_a_partly_blurred_foot_is_seen_only_when_it_fits_tightly(leg):
    """The ankle is measured with up to 40 % of the foot unread; from there to
    max_tight_foot_unread_fraction (60 %) only when what was read fits tightly (RMS <= 5 mm,
    coverage >= 0.7); beyond, never. An untested foot (no depth image) stays seen."""
    model, _ = leg
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)

    def stats(unread, rms_mm=3.5, coverage=0.8, tested=60):
        return FitStats(0.003, 0.8, np.array([3.0, 3.0, 3.0, rms_mm]) * 1e-3, np.full(4, 50),
                        segment_coverage=np.array([np.nan, 0.8, 0.8, coverage]),
                        segment_tested=np.full(4, tested),
                        segment_unread=np.array([0.0, 0.1, 0.1, unread]))  # fmt: skip

    assert tracker._foot_seen(stats(0.35, rms_mm=7.0, coverage=0.5))  # little blur: as before
    assert tracker._foot_seen(stats(0.55))
    assert not tracker._foot_seen(stats(0.55, rms_mm=5.5))
    assert not tracker._foot_seen(stats(0.55, coverage=0.65))
    assert not tracker._foot_seen(stats(0.65))
    assert tracker._foot_seen(stats(np.nan))
    assert not tracker._foot_seen(stats(0.1, tested=10))  # too few of its points testable
    strict = Tracker(model, TrackConfig(max_tight_foot_unread_fraction=0.4), INTRINSICS)
    assert not strict._foot_seen(stats(0.55))
