"""Failure detection and recovery: every disturbance ends tracked again, frames in between
marked (never invented)."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import (
    INTRINSICS,
    ProcessedCloud,
    blur_cloud,
    empty_cloud,
    make_model,
    pose,
    render_cloud,
)

import legmocap.tracking.tracker as tracker_module
from legmocap.config import TrackConfig
from legmocap.models.articulated import forward_kinematics
from legmocap.tracking import Tracker

FLOOR = np.array([0.0, -1.0, 0.0, 0.65])
TOL_DEG = 2.0


@pytest.fixture(scope="module")
def leg():
    return make_model(seed=3)


def motion(model, t):
    s = np.sin(2 * np.pi * 0.7 * t)
    return pose(model, (20 + 20 * s, 5 * s, 8 * s), 30 + 30 * s, 5 * s)


def run(model, dense, plan, **kw):
    """plan: list of (time_s, kind). Returns [(kind, status, max joint error deg or nan)]."""
    rng = np.random.default_rng(5)
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR, **kw)
    out = []
    for t, kind in plan:
        q = motion(model, t)
        if kind == "zero":
            cloud = empty_cloud(t)
        elif kind == "hand":
            thigh = forward_kinematics(model, q)[1]
            centre = thigh[:3, 3] + np.array([0.0, 0.0, -0.15])
            cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng,
                                 occluder=(centre, 0.05))  # fmt: skip
        elif kind == "away":  # the subject walks half out of view: only columns 0-150 kept
            cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng,
                                 keep_columns=(0, 150))  # fmt: skip
        elif kind == "half":
            cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng,
                                 keep_columns=(0, 256))  # fmt: skip
        elif kind == "junk":  # a frame of something else (a person walking past)
            c = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng)
            pts = rng.uniform([-0.6, -0.6, 2.0], [0.6, 0.6, 2.4], size=(3000, 3))
            cloud = ProcessedCloud(pts, None, c.depth_m, c.foreground, t)
        else:
            cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng)
        f = tracker.step(cloud)
        err = np.degrees(np.abs(f.q[6:] - q[6:])).max() if f.tracked else np.nan
        if not f.tracked:
            assert np.all(np.isnan(f.q)), "an untracked frame must not carry a pose"
        out.append((kind, f.status, err))
    return out


def assert_tracked_again(out, last_n=3):
    for _kind, status, err in out[-last_n:]:
        assert status in ("tracked", "reinitialised") and err < TOL_DEG, out


def test_dropped_frames_and_a_timestamp_gap(leg):
    model, dense = leg
    times = np.arange(22) / 30
    plan = [(t, "ok") for t in np.r_[times[:4], times[6:8], times[18:]]]  # 2 dropped, 0.33 s gap
    out = run(model, dense, plan)
    assert all(s == "tracked" and e < TOL_DEG for _, s, e in out), out


def test_all_zero_frame_is_no_data(leg):
    model, dense = leg
    plan = [(i / 30, "zero" if i in (3, 4) else "ok") for i in range(9)]
    out = run(model, dense, plan)
    assert [s for k, s, _ in out if k == "zero"] == ["no_data", "no_data"]
    assert_tracked_again(out, 4)


def test_hand_in_front_of_the_thigh(leg):
    model, dense = leg
    plan = [(i / 30, "hand" if 3 <= i < 8 else "ok") for i in range(11)]
    out = run(model, dense, plan)
    for _kind, status, err in out:  # while occluded it is either tracked well or marked
        assert (status in ("tracked", "reinitialised") and err < 3.0) or status == "failed", out
    assert_tracked_again(out)


def test_subject_out_of_view_for_a_while(leg):
    model, dense = leg
    plan = [(i / 30, "away" if 3 <= i < 9 else ("half" if i in (9, 10) else "ok"))
            for i in range(14)]  # fmt: skip
    out = run(model, dense, plan)
    for kind, status, _ in out:
        if kind == "away":
            assert status in ("no_data", "failed"), out
    assert_tracked_again(out)


def test_junk_frame_is_marked_failed(leg):
    model, dense = leg
    plan = [(i / 30, "junk" if i == 3 else "ok") for i in range(7)]
    out = run(model, dense, plan)
    assert out[3][1] == "failed", out
    assert_tracked_again(out, 3)


def test_deliberately_wrong_first_pose(leg):
    model, dense = leg
    wrong = pose(model, (80, -30, 40), 100, 30, shift_m=(0.2, 0.1, 0.1))
    out = run(model, dense, [(i / 30, "ok") for i in range(4)], initial_q=wrong)
    assert_tracked_again(out, 4)


def test_fit_checks_reject_a_pelvis_jump_and_a_loose_or_empty_leg_segment(leg):
    """The per-frame checks of Tracker: a pelvis faster than max_pelvis_speed_m_s or turning
    faster than max_pelvis_turn_speed_deg_s, a hip rotation faster than
    max_hip_rotation_speed_deg_s (an ankle faster than max_ankle_speed_deg_s leaves the foot
    unjudged and unmeasured), a leg segment without data or
    fitting loosely fail; a pelvis without data passes while tracking (lateral views) but
    not for a fit of the global registration (pelvis_count); a recovered fit (strict) must
    be about as tight as the recent good frames."""
    from legmocap.tracking.lm import FitStats, SolveResult

    model, _ = leg
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    q = motion(model, 0.0)
    tracker._good = [(0.0, q.copy())]
    tracker._now = 1 / 30

    def fit(q_fit, inliers=(20, 400, 300, 60), rmse_mm=(3, 3, 3, 3)):
        stats = FitStats(0.003, 0.9, np.array(rmse_mm, float) / 1e3, np.array(inliers))
        return SolveResult(q=q_fit, converged=True, iterations=5, stats=stats)

    assert tracker._ok(fit(q))
    jumped = q.copy()
    jumped[0] += 0.19  # 5.7 m/s: the realistic kick's wrong re-initialisation
    assert not tracker._ok(fit(jumped))
    # the thigh turned about its axis faster than max_hip_rotation_speed_deg_s (+ 10 deg)
    turned = q.copy()
    turned[8] += np.radians(10.0 + 400.0 / 30 + 2.0)
    assert not tracker._ok(fit(turned))
    turned[8] -= np.radians(4.0)
    assert tracker._ok(fit(turned))
    # the pelvis turned faster than max_pelvis_turn_speed_deg_s (+ 5 deg), about any axis
    from legmocap.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix

    for axis in np.eye(3):
        for deg, ok in ((5.0 + 200.0 / 30 - 1.0, True), (5.0 + 200.0 / 30 + 1.0, False)):
            tilted = q.copy()
            R = rotvec_to_matrix(q[3:6]) @ rotvec_to_matrix(np.radians(deg) * axis)
            tilted[3:6] = matrix_to_rotvec(R)
            assert tracker._ok(fit(tilted)) == ok, (axis, deg)
    # the ankle turned faster than max_ankle_speed_deg_s (+ 10 deg) since the last frame
    # whose ankle was measured: the frame stays good, its foot is neither judged nor seen
    tracker._ankle_ref = (0.0, float(q[10]))
    for deg, seen in ((10.0 + 400.0 / 30 - 1.0, True), (10.0 + 400.0 / 30 + 1.0, False)):
        flexed = q.copy()
        flexed[10] += np.radians(deg)
        loose_foot = fit(flexed, rmse_mm=(3, 3, 3, 12))
        assert tracker._ok(loose_foot) != seen, deg  # a loose foot fails only when judged
        assert bool(tracker._observed(loose_foot.stats, flexed)[3]) == seen, deg
    tracker._ankle_ref = None
    assert not tracker._ok(fit(q, inliers=(20, 400, 300, 0)))
    assert not tracker._ok(fit(q, rmse_mm=(3, 10, 3, 3)))
    assert tracker._ok(fit(q, inliers=(0, 400, 300, 60), rmse_mm=(np.nan, 3, 3, 3)))
    assert not tracker._ok(fit(q, inliers=(0, 400, 300, 60)), pelvis_count=True)
    assert tracker._ok(fit(q, inliers=(0, 400, 300, 60)), strict=True)
    recent = FitStats(0.0027, 0.86, np.full(4, 0.003), np.array([20, 400, 300, 60]))
    tracker._recent = [recent] * 10  # the recent good frames

    def loose(rmse_m, coverage):
        stats = FitStats(rmse_m, coverage, np.full(4, 0.003), np.array([20, 400, 300, 60]))
        return SolveResult(q=q, converged=True, iterations=5, stats=stats)

    assert tracker._ok(loose(0.0045, 0.72), strict=True)
    assert not tracker._ok(loose(0.0053, 0.80), strict=True)  # the leg on the standing leg
    assert not tracker._ok(loose(0.0030, 0.59), strict=True)
    assert tracker._ok(loose(0.0053, 0.59))  # while tracking, the absolute limits only
    # a thigh with a tenth of its recent data inliers fails (the leg model lost after a
    # dropped frame: 12 of the usual 300-500); a thigh partly hidden does not
    assert not tracker._ok(fit(q, inliers=(20, 39, 300, 60)))
    assert tracker._ok(fit(q, inliers=(20, 41, 300, 60)))
    tracker._recent = [recent] * 4  # fewer than QUALITY_MIN recent frames: no such check
    assert tracker._ok(fit(q, inliers=(20, 12, 300, 60)))


def test_temporal_prior_is_robust_except_for_the_pelvis_orientation():
    """A joint far from its constant-velocity prediction (an acceleration) is pulled back
    with a bounded force (Huber); small departures and the pelvis orientation stay
    quadratic."""
    from legmocap.tracking.terms import prior_rows

    cfg = TrackConfig(joint_limit_weight=0.0)
    q_pred = np.zeros(11)
    q = q_pred.copy()
    q[9] = np.radians(20.0)  # knee 20 deg off: 35 mm through the lever arm
    q[4] = np.radians(20.0)  # pelvis orientation as far off
    q[6] = np.radians(0.5)  # hip flexion within the Huber scale
    _, r, w = prior_rows(q, q_pred, cfg, scale=1.0)
    force = np.abs(w * r)
    assert force[9] == pytest.approx(cfg.temporal_prior_weight * cfg.prior_robust_scale_m)
    assert w[4] == pytest.approx(cfg.pelvis_prior_weight)
    assert w[6] == pytest.approx(cfg.temporal_prior_weight)
    quadratic = TrackConfig(joint_limit_weight=0.0, prior_robust_scale_m=0.0)
    assert prior_rows(q, q_pred, quadratic, scale=1.0)[2][9] == pytest.approx(
        quadratic.temporal_prior_weight
    )


def test_a_held_pelvis_tilt_is_pulled_to_its_reference_about_the_tilt_axis_only():
    """The row of pelvis_hold_tilt_weight: residual = lever x the pelvis's tilt (about its
    own Z) from the reference rotation, list and yaw untouched; no row without a reference."""
    from legmocap.geometry.rotations import matrix_to_rotvec, rot_x, rot_y, rot_z
    from legmocap.tracking.terms import LEVER_M, prior_rows

    cfg = TrackConfig(joint_limit_weight=0.0)
    ref = matrix_to_rotvec(rot_y(np.radians(30.0)))  # a pelvis yawed toward the camera
    q = np.zeros(11)
    # the same pelvis tilted 4 deg about its own Z, listed 3 deg about its own X
    q[3:6] = matrix_to_rotvec(rot_y(np.radians(30.0)) @ rot_z(np.radians(4.0))
                              @ rot_x(np.radians(3.0)))  # fmt: skip
    A0, r0, w0 = prior_rows(q, None, cfg, scale=2.0)
    A, r, w = prior_rows(q, None, cfg, scale=2.0, tilt_ref_rotvec=ref)
    assert len(r) == len(r0) + 1
    assert r[-1] == pytest.approx(LEVER_M * np.radians(4.0), rel=0.02)
    assert w[-1] == pytest.approx(2.0 * cfg.pelvis_hold_tilt_weight)
    # a list alone gives no tilt residual; the row's gradient acts on the pelvis rotation only
    q_list = q.copy()
    q_list[3:6] = matrix_to_rotvec(rot_y(np.radians(30.0)) @ rot_x(np.radians(3.0)))
    assert prior_rows(q_list, None, cfg, 1.0, tilt_ref_rotvec=ref)[1][-1] == pytest.approx(
        0.0, abs=1e-12
    )
    assert np.flatnonzero(A[-1]).tolist() == [3, 4, 5]
    off = TrackConfig(joint_limit_weight=0.0, pelvis_hold_tilt_weight=0.0)
    assert len(prior_rows(q, None, off, 1.0, tilt_ref_rotvec=ref)[1]) == len(r0)


def test_the_pelvis_tilt_is_bounded_about_the_first_pose_like_a_joint_limit():
    """pelvis_tilt_range_deg (opt-in): a pelvis tilted (about its own Z) farther than the
    range from the trial's first pose (q_anchor) gets a joint-limit row on the excess;
    within the range, or with the bound off, none."""
    from legmocap.geometry.rotations import matrix_to_rotvec, rot_y, rot_z
    from legmocap.tracking.terms import LEVER_M, prior_rows

    cfg = TrackConfig(pelvis_anchor_weight=0.0, pelvis_tilt_range_deg=15.0)
    off = TrackConfig(pelvis_anchor_weight=0.0)
    assert off.pelvis_tilt_range_deg == 0.0  # off by default
    anchor = np.zeros(11)
    anchor[3:6] = matrix_to_rotvec(rot_y(np.radians(30.0)))

    def tilted(deg):
        q = anchor.copy()
        q[3:6] = matrix_to_rotvec(rot_y(np.radians(30.0)) @ rot_z(np.radians(deg)))
        return q

    base = len(prior_rows(tilted(20.0), None, off, 2.0, q_anchor=anchor)[1])
    A, r, w = prior_rows(tilted(20.0), None, cfg, 2.0, q_anchor=anchor)
    assert len(r) == base + 1
    assert r[0] == pytest.approx(LEVER_M * np.radians(20.0 - cfg.pelvis_tilt_range_deg))
    assert w[0] == pytest.approx(2.0 * cfg.joint_limit_weight)
    assert np.flatnonzero(A[0]).tolist() == [3, 4, 5]
    r_back = prior_rows(tilted(-18.0), None, cfg, 2.0, q_anchor=anchor)[1]
    assert r_back[0] == pytest.approx(-LEVER_M * np.radians(18.0 - cfg.pelvis_tilt_range_deg))
    assert len(prior_rows(tilted(10.0), None, cfg, 2.0, q_anchor=anchor)[1]) == base
    assert len(prior_rows(tilted(20.0), None, cfg, 2.0)[1]) == base  # no first pose yet


def test_the_held_tilt_reference_is_the_median_of_the_seen_low_flexion_frames(leg):
    """Frames whose pelvis was seen with the hip at most pelvis_hold_max_hip_flexion_deg set
    the reference (their median pelvis rotation); held or deeply flexed frames do not."""
    model, _ = leg
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    q = np.zeros(11)
    for tilt_deg, hip_deg, held in [(1.0, 10, False), (2.0, 20, False), (9.0, 80, False),
                                    (8.0, 10, True), (3.0, 5, False)]:  # fmt: skip
        q[3:6] = [0.0, 0.0, np.radians(tilt_deg)]
        q[6] = np.radians(hip_deg)
        tracker._hold_pelvis = held
        tracker._update_tilt_ref(q)
    assert np.degrees(tracker._tilt_ref[2]) == pytest.approx(2.0)
    assert tracker._held_tilt_ref() is None  # the last frame was seen: nothing is held
    tracker._hold_pelvis = True
    assert tracker._held_tilt_ref() is tracker._tilt_ref


def test_a_blurred_foot_leaves_the_frame_tracked_without_the_ankle(leg):
    """Frames whose foot the depth image does not see are tracked (hip and knee measured)
    with ``segment_observed[3]`` False, so that the ankle is not reported; the foot is seen
    and fitted again afterwards."""
    model, dense = leg
    rng = np.random.default_rng(6)
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    for i in range(12):
        t = i / 30
        q = motion(model, t)
        cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng)
        blurred = 4 <= i < 7
        if blurred:
            cloud = blur_cloud(model, dense, q, cloud)
        f = tracker.step(cloud)
        assert f.tracked, (i, f.status)
        assert bool(f.segment_observed[3]) != blurred, (i, f.segment_observed)
        assert np.all(f.segment_observed[1:3])
        err = np.degrees(np.abs(f.q[6:] - q[6:]))
        assert err[:4].max() < TOL_DEG, (i, err)  # hip and knee
        if not blurred:
            assert err[4] < TOL_DEG, (i, err)


@pytest.mark.parametrize(("limit", "without_shank"), [(0.75, True), (0.75, False), (1.0, True)])
def test_a_blurred_shank_leaves_the_hip_measured_or_fails_the_frame(
    leg, limit, without_shank, monkeypatch
):
    """A shank the depth image barely sees (a few of its pixels read, more than
    ``max_limb_unread_fraction`` of its model points on pixels without a reading) is not
    carried by the prior: the frame is fitted again without the shank and foot, tracked
    with the hip flexion and adduction measured and the shank and foot marked not seen
    (``fit_thigh_without_shank``; off: the frame is marked failed; the unread rule off,
    1.0: the full fit is kept); recovery does not run the global registration on it
    (seconds, and no other pose of the leg makes the image show the limb)."""
    model, dense = leg
    rng = np.random.default_rng(7)
    cfg = TrackConfig(max_limb_unread_fraction=limit, fit_thigh_without_shank=without_shank)
    tracker = Tracker(model, cfg, INTRINSICS, floor_plane=FLOOR)
    searched = []  # frames the global registration of recovery ran on
    initialise = tracker_module.initialise
    monkeypatch.setattr(
        tracker_module,
        "initialise",
        lambda *a, **k: (searched.append(tracker._now), initialise(*a, **k))[1],
    )
    out, seen, hip = [], [], []
    for i in range(10):
        t = i / 30
        q = motion(model, t)
        cloud = render_cloud(model, dense, q, time_s=t, noise_m=0.0015, rng=rng)
        if i in (4, 5):
            cloud = blur_cloud(model, dense, q, cloud, segments=(2, 3), keep=0.15)
        f = tracker.step(cloud)
        err = np.degrees(np.abs(f.q[6:] - q[6:])) if f.tracked else np.full(5, np.nan)
        out.append(("blur" if i in (4, 5) else "ok", f.status, err.max() if f.tracked else np.nan))
        seen.append(f.segment_observed.copy())
        hip.append(err[:2])
    blurred = [s for k, s, _ in out if k == "blur"]
    if limit < 1 and without_shank:
        # re-fitted after the full fit failed: reinitialised, not counted as a good frame
        assert blurred == ["reinitialised", "reinitialised"], out
        for i in (4, 5):  # hip flexion and adduction measured, the shank and foot not seen
            assert np.all(seen[i][:2]) and not np.any(seen[i][2:]), (i, seen[i])
            assert np.max(hip[i]) < TOL_DEG, (i, hip[i])
        assert np.all(seen[6][1:3]), seen[6]  # the shank seen (and fitted) again at once
    elif limit < 1:
        assert blurred == ["failed", "failed"], out
    else:  # the shank's few points keep it tracked (and the foot not seen)
        assert "failed" not in blurred, out
    if limit < 1:
        # (the first frame's is the trial's initialisation) no global search can make the
        # image show the limb
        assert searched == [0.0], searched
    assert_tracked_again(out, 4)


def _knee_reversing(model, i):
    """Frame i of a swing whose knee extends at 10 deg a frame for four frames and then
    reverses at 20 deg a frame: a constant-velocity prediction runs the other way."""
    knee = 30.0 + 10.0 * min(i, 3) - 20.0 * max(0, i - 3)
    return pose(model, (30.0, 3.0, 4.0), max(knee, 5.0), 5.0)


@pytest.mark.parametrize("silhouette", [True, False])
def test_a_blurred_shank_gets_its_knee_from_its_silhouette(leg, silhouette):
    """Frames fitted without their blurred shank (``fit_thigh_without_shank``) place the
    knee by the shank's image-plane silhouette (``silhouette_knee``): the unread pixels
    the limb left, with the background seen around them. The knee and ankle stay marked
    not measured; off, the knee is the prediction's, which runs on the wrong way."""
    model, dense = leg
    rng = np.random.default_rng(8)
    tracker = Tracker(model, TrackConfig(silhouette_knee=silhouette), INTRINSICS,
                      floor_plane=FLOOR)  # fmt: skip
    knee_err = {}
    for i in range(9):
        q = _knee_reversing(model, i)
        cloud = render_cloud(model, dense, q, time_s=i / 30, noise_m=0.0015, rng=rng)
        if i in (4, 5):
            cloud = blur_cloud(model, dense, q, cloud, segments=(2, 3), keep=0.1)
        f = tracker.step(cloud)
        assert f.tracked, (i, f.status)
        knee_err[i] = float(np.degrees(abs(f.q[9] - q[9])))
        if i in (4, 5):
            assert not np.any(f.segment_observed[2:]), (i, f.segment_observed)
            assert abs(f.q[10] - q[10]) < np.radians(TOL_DEG)  # held at the last measured
    blurred = [knee_err[4], knee_err[5]]
    if silhouette:
        assert max(blurred) < 5.0, knee_err
    else:
        assert min(blurred) > 15.0, knee_err
    assert knee_err[8] < TOL_DEG, knee_err  # seen and fitted again


def test_points_beside_the_pelvis_do_not_pull_it(leg):
    """Data 2.5 cm off the pelvis's anterior edge (a hanging arm beside it; realistic flex90,
    small body, seed 3: 140-180 arm points matched to the pelvis 2.3 cm from its surface
    tilted it 15 deg) leave the pelvis where the rest of its data put it under its own
    Tukey kernel (``pelvis_robust_kernel``); under the leg's Huber kernel they pull it."""
    from legmocap.geometry.rotations import rotvec_to_matrix, transform_points, unit
    from legmocap.tracking.closest import config_index
    from legmocap.tracking.lm import solve_lm
    from legmocap.tracking.terms import frame_data

    model, dense = leg
    q = pose(model, (30, 0, 0), 40, 0)
    cloud = render_cloud(model, dense, q, noise_m=0.001, rng=np.random.default_rng(1))
    T = forward_kinematics(model, q)[0]
    p, n = dense["pelvis"]
    pw, nw = transform_points(T, p), n @ T[:3, :3].T
    # the pelvis's grazing anterior edge (camera x: the subject's anterior), pushed out
    edge = (np.abs(np.einsum("ij,ij->i", nw, unit(pw))) < 0.3) & (nw[:, 0] > 0.7)
    arm = (pw[edge] + 0.025 * nw[edge])[::25]
    u, v = INTRINSICS.project(arm)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    depth, fg = cloud.depth_m.copy(), cloud.foreground.copy()
    new = ~fg[vi, ui]
    depth[vi[new], ui[new]], fg[vi[new], ui[new]] = arm[new, 2], True
    with_arm = ProcessedCloud(np.vstack([cloud.points_m, arm[new]]), None, depth, fg, 0.0)
    assert new.sum() > 200

    def pelvis_error_deg(c, cfg):
        frame = frame_data(c, cfg, np.random.default_rng(0))
        res = solve_lm(model, config_index(model, cfg), frame, q, cfg, INTRINSICS)
        E = rotvec_to_matrix(res.q[3:6]) @ rotvec_to_matrix(q[3:6]).T
        return np.degrees(np.arccos(np.clip((np.trace(E) - 1) / 2, -1.0, 1.0)))

    cfg = TrackConfig()
    assert cfg.pelvis_robust_kernel == "tukey"
    alone = pelvis_error_deg(cloud, cfg)
    assert abs(pelvis_error_deg(with_arm, cfg) - alone) < 0.1
    huber = TrackConfig(pelvis_robust_kernel="same", pelvis_robust_scale_m=0.0)
    assert pelvis_error_deg(with_arm, huber) > alone + 1.5
