"""Tracking accuracy on simulated trials against the simulator's ground truth.

Runs the simulated cases (thesis movement flex90, abduction, rotation, fast kick, gait-like
stepping; two body sizes) at the ``clean`` level (Kinect noise only, 30 Hz) and the
``realistic`` level (every effect on, 15 Hz), and prints per angle: RMS, mean difference, SD of
difference, peak difference, Pearson r (degrees, raw per-frame angles of the tracked q), the
landmark RMSE in mm and the fraction of frames tracked, then a summary with one line per
case and the count of cases met (and of those that missed only on the fractions tracked or
measured). ``--effects`` adds one line per realism effect (switched on alone on one case) saying
what it costs.

Where the sensor's depth offset is simulated, the lab's calibration is too: ``calibrate-depth``
on the background's wall at its distance rounded to the millimetre (the distance-dependent
wiggle, ~2 mm, stays). The chain is the real one: ``simulate_scan`` -> ``build_model`` (D) ->
``TrialSimulator`` (B) -> ``FrameProcessor`` (E1) -> ``Tracker`` (E2). Angles are computed from
the tracked landmarks and joint centres with ``legmocap.kinematics.angles`` exactly as the
result file does (truth: camera frame, as the simulator writes it); dropped frames (absent from
the recording) are not scored; the all-zero frame must be marked ``no_data``.

Usage::

    .venv/bin/python benchmarks/track_accuracy.py [--quick] [--effects] [--solver lm|complex]
        [--cases flex90,kick] [--sizes medium,small] [--levels clean,realistic] [--ablation]
        [--seed N | --seeds 0,1,2,3,4 [--jobs 2]] [--cache DIR]
        [--camera RIGHT,HEIGHT,FORWARD,TILT] [--calibrate-knee MOTION] [--symmetric-pelvis]
        [--set KEY=VALUE] [--model-set KEY=VALUE]

``--camera`` moves the sensor from the protocol's place (1.6 m right of the midline, 0.75 m
high, 0.15 m forward, 5 deg down; docs/tracking.md "Sensor placement").
``--calibrate-knee flex90`` tracks every case with the knee axis calibrated from the same
subject's flex90 trial; ``--symmetric-pelvis`` builds each model with ``[model]
symmetric_pelvis_landmarks`` (docs/tracking.md, "Functional knee axis" and "Pelvis landmark
symmetry"). ``--seeds`` runs several landmark draws (``--jobs`` of them at a time) and ends
with a table over all their cases: one draw's verdicts move with its placement error, so
compare configurations on five.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from legmocap.config import ModelConfig, PreprocessConfig, TrackConfig
from legmocap.geometry.rotations import kabsch, matrix_to_rotvec, unit
from legmocap.kinematics.angles import angles_from_landmarks, segment_frames
from legmocap.kinematics.filtering import filter_coordinates
from legmocap.kinematics.landmarks import ANGLES
from legmocap.models.articulated import (
    ANKLE_COORDINATE,
    KNEE_COORDINATE,
    forward_kinematics,
    marker_positions,
    unmeasured_angles,
    unmeasured_coordinates,
)
from legmocap.models.build import build_model
from legmocap.models.functional_axes import with_knee_axis
from legmocap.preprocess.depth_calibration import depth_offset_from_wall
from legmocap.preprocess.processor import FrameProcessor
from legmocap.simulate.body import build_body
from legmocap.simulate.effects import effects_preset
from legmocap.simulate.render import default_camera_pose
from legmocap.simulate.scan import simulate_scan
from legmocap.simulate.simulator import TrialSimulator
from legmocap.tracking import Tracker

CASES = ("flex90", "abduction", "rotation", "kick", "gait")
SIZES = ("medium", "small")
REALISM = (
    "muscle_bulging", "wobbling_mass", "skin_sliding", "scan_tissue_mismatch",
    "scan_fusion_smoothing", "landmark_error", "arm_occlusion", "multipath", "motion_smear",
    "depth_offset", "dropped_frames", "zero_frame",
)  # fmt: skip
#: the simulated scan loses the sole (points below 1 cm), so RHEE can sit ~3 cm from it
MODEL_CONFIG = ModelConfig(max_landmark_distance_m=0.04)
#: a tracked frame whose landmarks are off by more than this (RMS, mm) is wrong
WRONG_MM = 30.0
TARGETS = {"clean_rms": 1.0, "real_sd": 2.0, "real_rms": 3.0, "lm_mm": 10.0, "tracked": 0.99}
#: frame rate per level: the realistic level records at the Kinect's 15 Hz (low light mode,
#: the shared sample's rate), twice the motion between frames
LEVEL_FPS = {"clean": 30.0, "realistic": 15.0}

#: the anatomical frame (``kinematics.angles.segment_frames``) of each model segment
SEGMENT_FRAMES = ("pelvis", "thigh", "shank", "foot")


@dataclasses.dataclass
class CaseResult:
    name: str
    diff_deg: np.ndarray  # (T, 5) tracked - truth (NaN where not tracked)
    est_deg: np.ndarray
    truth_deg: np.ndarray
    diff_filtered_deg: np.ndarray  # after the zero-lag Butterworth of the result file
    est_filtered_deg: np.ndarray
    landmark_rmse_mm: float
    tracked_fraction: float
    ms_per_frame: float
    statuses: dict
    #: scored frames reported tracked whose landmark RMS error exceeds WRONG_MM (wrong fits
    #: that failure detection missed), and frames marked failed while tracked frames exist
    wrong_tracked: int = 0
    n_scored: int = 0
    #: scored frames tracked with the ankle measured (the foot seen: FrameFit.segment_observed)
    ankle_fraction: float = 1.0
    #: scored frames tracked with the hip rotation and knee measured (the shank seen)
    knee_fraction: float = 1.0
    #: (tracked frames, 4, 3) the tracker's own orientation error of each segment, deg
    #: (:func:`segment_errors`; NaN: not available, or the foot not seen)
    segment_error_deg: np.ndarray | None = None
    #: (scored frames, 5) the placement's own angle error, deg, aligned with diff_deg
    #: (:func:`placement_errors`; NaN where not computed)
    placement_deg: np.ndarray | None = None


@dataclasses.dataclass
class SimulatedCase:
    """A simulated trial, processed once (reused by the ablations)."""

    name: str
    model: object
    clouds: list  # (frame index, ProcessedCloud) of the frames that arrived
    zero: set
    n_frames: int
    dropped: set
    truth: object
    intrinsics: object
    floor_plane: np.ndarray
    process_ms: float
    fps: float
    #: the scan's true landmarks and joint centres (scan frame), name -> (3,)
    scan_landmarks_m: dict | None = None


def scan_model(body, size: str, effects, seed: int, config: ModelConfig | None = None):
    """The subject's simulated scan (deterministic in the seed) and the model built from it
    with ``config`` (default: MODEL_CONFIG)."""
    config = config or MODEL_CONFIG
    scan = simulate_scan(body, effects, seed=seed)
    model = build_model(scan.points_m, scan.normals, scan.placed_landmarks, config,
                        subject_id=f"sim-{size}")  # fmt: skip
    return scan, model


def simulate_case(motion: str, size: str, level: str, *, fps: float | None = None,
                  duration_s: float | None = None, seed: int = 0,
                  overrides: dict | None = None,
                  camera: tuple[float, ...] | None = None) -> SimulatedCase:  # fmt: skip
    """Simulate the scan and trial, build the model and process every frame (E1).

    fps : frame rate (default: the level's, ``LEVEL_FPS``); camera : (right, height,
    forward, tilt deg) of ``default_camera_pose`` (None: the protocol's place).
    """
    T_cam = None if camera is None else default_camera_pose(*camera)
    fps = LEVEL_FPS.get(level, 30.0) if fps is None else fps
    effects = effects_preset(level, **(overrides or {}))
    body = build_body(size)
    scan, model = scan_model(body, size, effects, seed)
    sim = TrialSimulator(body, motion, fps=fps, duration_s=duration_s, effects=effects, seed=seed,
                         T_body_camera=T_cam)  # fmt: skip
    bg = TrialSimulator(body, None, fps=fps, effects=effects, seed=seed + 1, T_body_camera=T_cam)
    background = np.stack([bg.render(i) for i in range(len(bg))])
    preprocess = PreprocessConfig()
    if effects.depth_offset:  # the lab calibrates its sensor (wall distance to the mm)
        cal = depth_offset_from_wall(background, sim.intrinsics, round(bg.wall_distance_m, 3))
        preprocess = dataclasses.replace(preprocess, depth_offset_m=cal.offset_m)
    proc = FrameProcessor(sim.intrinsics, background, preprocess)
    dropped = set(int(i) for i in sim.dropped)
    clouds = []
    t_proc = 0.0
    for i in range(len(sim)):
        if i in dropped:
            continue
        depth = sim.render(i)
        t0 = time.process_time()
        clouds.append((i, proc.process(depth, float(sim.times_s[i]))))
        t_proc += time.process_time() - t0
    tag = f"{motion}/{size}/{level}" + "".join(f"+{k}" for k in (overrides or {}))
    tag += f"/seed{seed}" if seed else ""
    tag += "" if camera is None else "/camera" + ",".join(f"{v:g}" for v in camera)
    return SimulatedCase(tag, model, clouds, set(int(z) for z in sim.zero), len(sim), dropped,
                         sim.truth(), sim.intrinsics, proc.floor_plane,
                         1e3 * t_proc / max(len(clouds), 1), fps,
                         {**scan.truth.landmarks_m, **scan.truth.joint_centres_m})  # fmt: skip


def cached_case(cache: str | None, motion: str, size: str, level: str, **kw) -> SimulatedCase:
    """simulate_case, pickled under ``cache`` (a directory) when given (the model is built
    again from the scan on every load: about a second)."""
    if not cache:
        return simulate_case(motion, size, level, **kw)
    import pickle
    from pathlib import Path

    fps = kw.get("fps") or LEVEL_FPS.get(level, 30.0)
    key = (
        f"v5-{motion}-{size}-{level}-{fps:g}Hz-{kw.get('duration_s')}-s{kw.get('seed', 0)}-"
        + "-".join(kw.get("overrides") or {})
    )
    if kw.get("camera") is not None:
        key += "-camera" + ",".join(f"{v:g}" for v in kw["camera"])
    path = Path(cache) / f"{key}.pkl"
    if path.exists():
        # the trial's clouds are kept; the model is built again from the (deterministic)
        # scan, so that a changed model build or MODEL_CONFIG is never served stale
        case = SimulatedCase(**pickle.loads(path.read_bytes()))
        effects = effects_preset(level, **(kw.get("overrides") or {}))
        _, model = scan_model(build_body(size), size, effects, kw.get("seed", 0))
        return dataclasses.replace(case, model=model)
    case = simulate_case(motion, size, level, **kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = {f.name: getattr(case, f.name) for f in dataclasses.fields(case)}
    path.write_bytes(pickle.dumps(fields))
    return case


def track_case(case: SimulatedCase, config: TrackConfig | None = None) -> CaseResult:
    """Track a simulated case and compare with its truth."""
    model, truth = case.model, case.truth
    tracker = Tracker(model, config or TrackConfig(), case.intrinsics,
                      floor_plane=case.floor_plane)  # fmt: skip
    T = case.n_frames
    est = np.full((T, 5), np.nan)
    q_all = np.full((T, 11), np.nan)
    lm_err = []
    statuses: dict[str, int] = {}
    scored = 0
    n_tracked = 0
    wrong = 0
    t_total = 0.0
    truth_lm = truth.landmark_dict
    observed = np.ones((T, 4), bool)  # the segments each tracked frame saw
    shank_foot_names = set(model.segments[2].landmarks_m) | set(model.segments[3].landmarks_m)
    foot_names = set(model.segments[3].landmarks_m)
    seg_err = []
    for i, cloud in case.clouds:
        t0 = time.process_time()  # CPU time of this process: the machine may be shared
        fit = tracker.step(cloud)
        if i > 0:  # the first frame's global search is not a per-frame cost
            t_total += time.process_time() - t0
        statuses[fit.status] = statuses.get(fit.status, 0) + 1
        if i in case.zero:
            continue  # an all-zero frame must be no_data, it is not scored
        scored += 1
        if not fit.tracked:
            continue
        n_tracked += 1
        q_all[i] = fit.q
        names, pos = marker_positions(model, forward_kinematics(model, fit.q))
        m = dict(zip(names, pos, strict=False))
        est[i] = np.degrees(angles_from_landmarks(m))
        common = [n for n in names if n in truth_lm]
        observed[i] = fit.segment_observed
        seg_err.append(segment_errors(case, fit.q, i))
        if not fit.segment_observed[2]:  # no shank: no shank or foot landmarks
            common = [n for n in common if n not in shank_foot_names]
            seg_err[-1][1, 1] = np.nan  # the thigh's rotation was held
            seg_err[-1][2:] = np.nan
        elif not fit.segment_observed[3]:  # the foot was not seen: no foot landmarks
            common = [n for n in common if n not in foot_names]
            seg_err[-1][3] = np.nan
        lm_err.append(np.array([np.linalg.norm(m[n] - truth_lm[n][i])
                                for n in common]))  # fmt: skip
        if np.sqrt(np.mean(lm_err[-1] ** 2)) * 1e3 > WRONG_MM:
            wrong += 1
    est[unmeasured_angles(observed)] = np.nan  # (hip rotation,) knee, ankle not measured
    diff = est - truth.angles_deg
    cfg = config or TrackConfig()
    gaps = unmeasured_coordinates(observed)
    qf = filter_coordinates(q_all, case.fps, cfg.filter_cutoff_hz, cfg.filter_order,
                            times_s=truth.times_s, column_gaps=gaps)  # fmt: skip
    est_f = np.full((T, 5), np.nan)
    ok = np.all(np.isfinite(qf), axis=1)
    if ok.any():
        names, pos = marker_positions(model, forward_kinematics(model, qf[ok]))
        m = {n: pos[:, k] for k, n in enumerate(names)}
        est_f[ok] = np.degrees(angles_from_landmarks(m))
    est_f[unmeasured_angles(observed)] = np.nan
    keep = np.array([i not in case.dropped and i not in case.zero for i in range(T)])
    placement = placement_errors(case)
    lm_rmse = float(np.sqrt(np.mean(np.concatenate(lm_err) ** 2)) * 1e3) if lm_err else np.nan
    return CaseResult(
        name=case.name,
        diff_deg=diff[keep],
        est_deg=est[keep],
        truth_deg=truth.angles_deg[keep],
        diff_filtered_deg=(est_f - truth.angles_deg)[keep],
        est_filtered_deg=est_f[keep],
        landmark_rmse_mm=lm_rmse,
        tracked_fraction=n_tracked / max(scored, 1),
        ankle_fraction=(n_tracked - int(gaps[ANKLE_COORDINATE].sum())) / max(scored, 1),
        knee_fraction=(n_tracked - int(gaps[KNEE_COORDINATE].sum())) / max(scored, 1),
        ms_per_frame=1e3 * t_total / max(len(case.clouds) - 1, 1),
        statuses=statuses,
        wrong_tracked=wrong,
        n_scored=scored,
        segment_error_deg=np.array(seg_err) if seg_err else None,
        placement_deg=None if placement is None else placement[keep],
    )


def segment_errors(case: SimulatedCase, q: np.ndarray, i: int) -> np.ndarray:
    """(4, 3) the tracker's own orientation error (deg) of each segment in frame i: the
    rotation between the tracked motion of the segment since the scan pose and its true
    motion (Kabsch of its true landmarks, scan -> frame), as a rotation vector about the
    segment's anatomical axes at the scan pose (X anterior, Y superior, Z lateral). The
    landmark placement error, which the angles carry (:func:`placement_errors`), is not in
    it: it says what the fit itself got wrong (pelvis list, tilt and yaw; the thigh's
    rotation about its long axis). NaN where the truth lacks the scan's landmarks."""
    model, tl, ts = case.model, case.truth.landmark_dict, case.scan_landmarks_m
    out = np.full((4, 3), np.nan)
    if ts is None:
        return out
    P0 = forward_kinematics(model, model.q_scan)
    P = forward_kinematics(model, q)
    names, pos = marker_positions(model, P0)
    frames = segment_frames(dict(zip(names, pos, strict=False)))
    for k, seg in enumerate(model.segments):
        common = [n for n in seg.landmarks_m if n in tl and n in ts]
        if len(common) < 3:
            continue
        T = kabsch(np.stack([ts[n] for n in common]), np.stack([tl[n][i] for n in common]))
        moved = P[k][:3, :3] @ P0[k][:3, :3].T  # the tracked rotation since the scan pose
        err = matrix_to_rotvec(T[:3, :3].T @ moved)
        out[k] = np.degrees(frames[SEGMENT_FRAMES[k]].T @ err)
    return out


def run_case(motion: str, size: str, level: str, *, solver: str = "lm",
             duration_s: float | None = None, overrides: dict | None = None,
             cache: str | None = None, config: TrackConfig | None = None,
             ) -> CaseResult:  # fmt: skip
    """Simulate, process and track one trial with ``config`` (default: the default
    configuration with ``solver``)."""
    case = cached_case(cache, motion, size, level, duration_s=duration_s, overrides=overrides)
    return track_case(case, config or dataclasses.replace(TrackConfig(), solver=solver))


ABLATIONS = {
    "default": {},
    "no free-space/silhouette term": {"free_space_weight": 0.0},
    "no edge (tangential) rejection": {"max_tangential_m": 0.0},
    "no per-segment weighting": {"weight_by_point_count": False},
    "point-to-point 50 %": {"point_to_plane_weight": 0.5},
    "no temporal prior": {"temporal_prior_weight": 0.0, "pelvis_prior_weight": 0.0},
    "pelvis prior as the others": {
        "pelvis_prior_weight": 0.005,
        "pelvis_tilt_prior_weight": 0.005,
        "pelvis_velocity_factor": 1.0,
    },
    "pelvis prior 0.5 on all axes": {"pelvis_prior_weight": 0.5, "pelvis_tilt_prior_weight": 0.5},
    "no pelvis-yaw anchor": {"pelvis_anchor_weight": 0.0},
    "no pelvis hold": {"pelvis_hold_inliers": 0},
    "no pelvis tilt refit": {"pelvis_tilt_refit": False},
    "pelvis tilt refit without hip spring": {"pelvis_refit_hip_spring": 0.0},
    "pelvis hold at any hip flexion": {"pelvis_hold_max_hip_flexion_deg": 180.0},
    "first frame on 3000 points": {"init_data_points": 3000},
    "quadratic temporal prior": {"prior_robust_scale_m": 0.0},
    "no first-frame pose prior": {"init_pose_prior_weight": 0.0},
    "huber -> tukey kernel": {"robust_kernel": "tukey"},
    "k-d tree closest points": {"closest_points": "kdtree"},
    "1500 data points": {"max_data_points": 1500},
}


def angle_stats(r: CaseResult, filtered: bool = False) -> np.ndarray:
    """(5, 5): per angle RMS, mean, SD, peak |diff|, Pearson r over tracked frames."""
    out = np.full((5, 5), np.nan)
    diff = r.diff_filtered_deg if filtered else r.diff_deg
    est = r.est_filtered_deg if filtered else r.est_deg
    for k in range(5):
        d = diff[:, k]
        ok = np.isfinite(d)
        if ok.sum() < 3:
            continue
        d = d[ok]
        e, t = est[ok, k], r.truth_deg[ok, k]
        pr = np.corrcoef(e, t)[0, 1] if np.std(t) > 1e-6 and np.std(e) > 1e-9 else np.nan
        out[k] = [np.sqrt(np.mean(d**2)), d.mean(), d.std(), np.abs(d).max(), pr]
    return out


def placement_floor(r: CaseResult) -> tuple[np.ndarray, np.ndarray]:
    """(RMS (5,), mean (5,)) over the trial's frames of its :func:`placement_errors`."""
    if r.placement_deg is None:
        return np.full(5, np.nan), np.full(5, np.nan)
    e = r.placement_deg[np.all(np.isfinite(r.placement_deg), axis=1)]
    return np.sqrt(np.mean(e**2, axis=0)), e.mean(axis=0)


def placement_errors(case: SimulatedCase) -> np.ndarray | None:
    """(T, 5) angle error, deg, of the model's own landmarks moved exactly
    with the true segments (NaN for frames that did not arrive; None without the truth's
    scan landmarks): per segment and frame, the true rigid motion from the scan
    (Kabsch of the segment's true landmarks, scan -> frame) carries the model's scan-pose
    landmarks (placed on the scan with its 5 mm error, joint centres from them). It is what
    a perfect surface fit gives, the error a tracker cannot remove. (A least-squares fit
    of q to the truth landmarks, the session-2 "model floor", spreads the placement error
    over the segments and understates it: small body, hip adduction 2.4 vs 4.1 deg at the
    scan pose.)"""
    model, tl = case.model, case.truth.landmark_dict
    if case.scan_landmarks_m is None:
        return None
    names, pos = marker_positions(model, forward_kinematics(model, model.q_scan))
    placed = dict(zip(names, pos, strict=False))
    true_scan = case.scan_landmarks_m
    errors = np.full((len(case.truth.angles_deg), 5), np.nan)
    for i, _ in case.clouds:
        if i in case.zero:
            continue
        m = {}
        for seg in model.segments:
            common = [n for n in seg.landmarks_m if n in tl and n in true_scan]
            if len(common) < 3:
                return None
            T = kabsch(np.stack([true_scan[n] for n in common]),
                       np.stack([tl[n][i] for n in common]))  # fmt: skip
            for n in seg.landmarks_m:
                m[n] = T[:3, :3] @ placed[n] + T[:3, 3]
        errors[i] = np.degrees(angles_from_landmarks(m)) - case.truth.angles_deg[i]
    return errors


def print_case(r: CaseResult, level: str) -> bool:
    ok_raw = _print_table(r, level, filtered=False)
    return _print_table(r, level, filtered=True) or ok_raw


def angles_met(s: np.ndarray, r: CaseResult, level: str) -> bool:
    """Whether the angle statistics s (5, 5: RMS, mean, SD, peak, r per angle) and the
    landmark RMSE meet the level's targets, on the frames that measured them (the tracked
    and measured fractions aside)."""
    if level == "clean":
        return bool(np.all(s[:, 0] <= TARGETS["clean_rms"]))
    return bool(
        np.all(s[:, 2] <= TARGETS["real_sd"]) and np.all(s[:, 0] <= TARGETS["real_rms"])
        and r.landmark_rmse_mm <= TARGETS["lm_mm"]
    )  # fmt: skip


def _print_table(r: CaseResult, level: str, filtered: bool) -> bool:
    s = angle_stats(r, filtered)
    if not filtered:
        print(f"\n{r.name}: landmark RMSE {r.landmark_rmse_mm:.1f} mm, tracked "
              f"{100 * r.tracked_fraction:.1f} % (the knee {100 * r.knee_fraction:.1f} %, "
              f"the ankle {100 * r.ankle_fraction:.1f} %), "
              f"tracking {r.ms_per_frame:.1f} CPU ms/frame, "
              f"{r.statuses}, tracked but wrong (> {WRONG_MM:.0f} mm) {r.wrong_tracked} "
              f"of {r.n_scored}")  # fmt: skip
    if not filtered and r.segment_error_deg is not None:
        rms = np.sqrt(np.nanmean(r.segment_error_deg**2, axis=0))
        print("  the fit's own segment orientation error (placement removed), RMS deg about "
              "X, Y, Z: " + " | ".join(f"{name} " + " ".join(f"{v:.1f}" for v in rms[k])
                                      for k, name in enumerate(SEGMENT_FRAMES)))  # fmt: skip
    kind = "filtered (2 Hz Butterworth, as exported)" if filtered else "raw per-frame"
    print(f"  {kind}\n  {'angle':<24}{'RMS':>7}{'mean':>7}{'SD':>7}{'peak':>7}{'r':>7}")
    for k, name in enumerate(ANGLES):
        print(f"  {name:<24}" + "".join(f"{v:7.2f}" for v in s[k]))
    ok = angles_met(s, r, level)
    ok = ok and min(r.tracked_fraction, r.ankle_fraction) >= TARGETS["tracked"]
    print(f"  targets met: {'yes' if ok else 'NO'}")
    return ok


def _tracked(case: SimulatedCase, cfg: TrackConfig) -> tuple[np.ndarray, np.ndarray]:
    """The case tracked with its model: q (T, 11) (NaN: not tracked) and the segments seen
    (T, 4)."""
    tracker = Tracker(case.model, cfg, case.intrinsics, floor_plane=case.floor_plane)
    q = np.full((case.n_frames, 11), np.nan)
    seen = np.zeros((case.n_frames, 4), bool)
    for i, cloud in case.clouds:
        fit = tracker.step(cloud)
        if fit.tracked:
            q[i], seen[i] = fit.q, fit.segment_observed
    return q, seen


def calibrated_knee_axis(case: SimulatedCase, config: TrackConfig | None = None):
    """The functional knee axis (``tracking.axis_calibration``) of a simulated trial: the
    trial tracked with its model, frames spread over its knee range re-fitted with the
    axis free, as ``legmocap model calibrate-knee`` does. Returns the
    KneeAxisCalibration."""
    from legmocap.tracking.axis_calibration import calibrate_knee_axis, select_frames
    from legmocap.tracking.terms import frame_data

    cfg = config or TrackConfig()
    q, seen = _tracked(case, cfg)
    picked = select_frames(q, seen)
    clouds = dict(case.clouds)
    rng = np.random.default_rng(0)
    frames = [frame_data(clouds[int(i)], cfg, rng) for i in picked]
    return calibrate_knee_axis(case.model, frames, list(q[picked]), cfg, case.intrinsics)


def knee_axis_error_deg(case: SimulatedCase, axis_thigh: np.ndarray) -> np.ndarray:
    """(2,) the error of a knee axis (thigh segment frame) against the true epicondyle line,
    as rotations (deg) about the thigh's anterior X and long Y axis (the part about Y is
    the hip rotation's); NaN without the scan's truth."""
    ts = case.scan_landmarks_m
    if ts is None:
        return np.full(2, np.nan)
    R = case.model.segments[1].T_scan_segment[:3, :3]
    true = R.T @ unit(ts["RKNE"] - ts["RKNM"])
    axes = R.T @ segment_frames(ts)["thigh"]
    a = np.asarray(axis_thigh, float)
    a = a if a @ true > 0 else -a
    return np.degrees(axes.T @ np.cross(true, a))[:2]


def symmetric_pelvis_model(size: str, level: str, seed: int) -> object:
    """The case's model built again from the same simulated scan with
    ``symmetric_pelvis_landmarks`` (the scan is deterministic in the seed); prints the list
    and yaw the placed pairs gave the pelvis frame, and the plane's fit."""
    cfg = dataclasses.replace(MODEL_CONFIG, symmetric_pelvis_landmarks=True)
    _, model = scan_model(build_body(size), size, effects_preset(level), seed, cfg)
    sym = model.provenance["pelvis_symmetry"]
    print(f"\n{size}/{level}: pelvis landmarks made mirror images (the placed ones listed the "
          f"frame {sym['list_deg']:+.2f} deg, yawed it {sym['yaw_deg']:+.2f}; plane fit "
          f"{sym['plane_rms_mm']:.2f} mm)")  # fmt: skip
    return model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--sizes", default=",".join(SIZES))
    ap.add_argument("--levels", default="clean,realistic")
    ap.add_argument("--solver", default="lm", choices=("lm", "complex"))
    ap.add_argument("--quick", action="store_true", help="1.5 s of each trial")
    ap.add_argument("--effects", action="store_true", help="cost of each realism effect alone")
    ap.add_argument("--effect-case", default="flex90/medium")
    ap.add_argument("--ablation", action="store_true", help="tracker options on --effect-case")
    ap.add_argument("--cache", default=None, help="directory to keep simulated cases in")
    ap.add_argument("--seed", type=int, default=0, help="simulation seed (landmark draw, noise)")
    ap.add_argument(
        "--seeds", default=None, metavar="S,S,...",
        help="several seeds (in place of --seed): each one's report, then a table over all "
        "their cases (e.g. 0,1,2,3,4: measure on five landmark draws, not one)",
    )  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in parallel (processes)")
    ap.add_argument(
        "--camera", default=None, metavar="RIGHT,HEIGHT,FORWARD,TILT",
        help="the sensor's place (m right of the midline, m high, m forward, deg down; "
        "default 1.6,0.75,0.15,5, the protocol's)",
    )  # fmt: skip
    ap.add_argument(
        "--calibrate-knee",
        default=None,
        metavar="MOTION",
        help="track every case with the knee axis calibrated from this motion's "
        "trial of the same subject (legmocap model calibrate-knee; e.g. flex90)",
    )
    ap.add_argument(
        "--symmetric-pelvis",
        action="store_true",
        help="build every model with [model] symmetric_pelvis_landmarks (the pelvis pairs made "
        "mirror images about the scan's midsagittal plane)",
    )
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="a [track] option for every case (repeatable; e.g. --set max_data_points=6000)",
    )  # fmt: skip
    ap.add_argument(
        "--model-set", action="append", default=[], metavar="KEY=VALUE",
        help="a [model] option for every model built (repeatable; e.g. --model-set "
        "hip_lateral_plane=false)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    global MODEL_CONFIG
    MODEL_CONFIG = dataclasses.replace(MODEL_CONFIG, **overrides(ModelConfig, args.model_set))
    dur = 1.5 if args.quick else None
    track_config = dataclasses.replace(
        TrackConfig(), solver=args.solver, **overrides(TrackConfig, args.set)
    )
    camera = None if args.camera is None else tuple(float(v) for v in args.camera.split(","))
    seeds = [args.seed] if args.seeds is None else [int(v) for v in args.seeds.split(",")]
    runs = [] if args.ablation else run_seeds(args, seeds, track_config, camera, dur)
    if args.ablation:
        case, size = args.effect_case.split("/")
        for level in args.levels.split(","):
            sc = cached_case(args.cache, case, size, level, duration_s=dur)
            print(f"\nablation on {sc.name} (RMS per angle deg, landmark RMSE, tracked, ms/frame):")
            for label, over in ABLATIONS.items():
                r = track_case(sc, dataclasses.replace(TrackConfig(), **over))
                s = angle_stats(r)
                print(f"  {label:<32}" + "".join(f"{v:6.2f}" for v in s[:, 0])
                      + f"  {r.landmark_rmse_mm:5.1f} mm {100 * r.tracked_fraction:5.1f} % "
                      f"{r.ms_per_frame:5.1f} ms")  # fmt: skip
    if args.effects:
        case, size = args.effect_case.split("/")
        base = run_case(case, size, "clean", duration_s=dur, cache=args.cache, config=track_config)
        b = angle_stats(base)
        print(f"\nper-effect cost on {case}/{size} (each effect alone on top of clean; "
              "change of RMS per angle in deg, landmark RMSE, tracked):")  # fmt: skip
        print(f"  {'clean':<22}" + "".join(f"{v:7.2f}" for v in b[:, 0])
              + f"  {base.landmark_rmse_mm:6.1f} mm "
              f"{100 * base.tracked_fraction:5.1f} %")  # fmt: skip
        for eff in REALISM:
            r = run_case(case, size, "clean", duration_s=dur, overrides={eff: True},
                         cache=args.cache, config=track_config)  # fmt: skip
            s = angle_stats(r)
            print(f"  {eff:<22}" + "".join(f"{v:+7.2f}" for v in s[:, 0] - b[:, 0])
                  + f"  {r.landmark_rmse_mm:6.1f} mm {100 * r.tracked_fraction:5.1f} % "
                  f"(ankle {100 * r.ankle_fraction:5.1f} %)")  # fmt: skip
    for seed, summary in runs:
        if len(runs) > 1:
            print(f"\n== seed {seed}")
        print_summary(summary)
    if len(runs) > 1:
        print_seeds_table(runs)
    return 0


def run_seeds(args, seeds: list[int], track_config: TrackConfig, camera, dur):
    """[(seed, its summary)] of :func:`run_seed` per seed, ``args.jobs`` at a time (each
    seed's case reports printed as it ends)."""
    if args.jobs <= 1 or len(seeds) == 1:
        return [(seed, run_seed(args, seed, track_config, camera, dur)) for seed in seeds]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(_captured_seed, args, seed, track_config, camera, dur,
                               MODEL_CONFIG) for seed in seeds]  # fmt: skip
        out = []
        for seed, f in zip(seeds, futures, strict=True):
            text, summary = f.result()
            print(text, end="")
            out.append((seed, summary))
    return out


def _captured_seed(args, seed, track_config, camera, dur, model_config):
    """run_seed in a worker process (``--model-set`` passed on, not inherited), its
    printout returned."""
    import contextlib
    import io

    global MODEL_CONFIG
    MODEL_CONFIG = model_config
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        summary = run_seed(args, seed, track_config, camera, dur)
    return buf.getvalue(), summary


def run_seed(args, seed: int, track_config: TrackConfig, camera, dur
             ) -> list[tuple[CaseResult, bool, str]]:  # fmt: skip
    """Every level, size and case of ``args`` at one seed, each case's report printed;
    returns [(result, targets met, level)]."""
    summary = []
    for level in args.levels.split(","):
        for size in args.sizes.split(","):
            axis = None
            model = None
            if args.symmetric_pelvis:
                model = symmetric_pelvis_model(size, level, seed)
            if args.calibrate_knee:
                cal_case = cached_case(args.cache, args.calibrate_knee, size, level,
                                       duration_s=dur, seed=seed, camera=camera)  # fmt: skip
                if model is not None:
                    cal_case = dataclasses.replace(cal_case, model=model)
                cal = calibrated_knee_axis(cal_case)
                axis = cal.axis_thigh
                placed = knee_axis_error_deg(cal_case, cal_case.model.knee_axis_thigh)
                found = knee_axis_error_deg(cal_case, axis)
                print(f"\n{size}/{level}: knee axis from {args.calibrate_knee}, turned "
                      f"{cal.turned_deg:.2f} deg; error about the thigh's X, Y (deg): placed "
                      f"{placed[0]:5.2f} {placed[1]:5.2f}, calibrated "
                      f"{found[0]:5.2f} {found[1]:5.2f}")  # fmt: skip
            for case in args.cases.split(","):
                sc = cached_case(args.cache, case, size, level, duration_s=dur, seed=seed,
                                 camera=camera)  # fmt: skip
                if model is not None:
                    sc = dataclasses.replace(sc, model=model)
                if axis is not None:
                    sc = dataclasses.replace(sc, model=with_knee_axis(sc.model, axis))
                r = track_case(sc, track_config)
                summary.append((r, print_case(r, level), level))
                rms, mean = placement_floor(r)
                print("  placement floor (the model's landmarks moved with the true segments),"
                      " RMS deg:" + "".join(f"{v:6.2f}" for v in rms)
                      + "  mean:" + "".join(f"{v:6.2f}" for v in mean))  # fmt: skip
    return summary


def overrides(config_class: type, pairs: list[str]) -> dict:
    """``KEY=VALUE`` strings -> fields of a config dataclass (TrackConfig, ModelConfig), each
    value parsed as its field's type."""
    fields = {f.name for f in dataclasses.fields(config_class)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in fields:
            raise SystemExit(
                f"{pair}: expected KEY=VALUE with KEY a {config_class.__name__} option"
            )
        kind = type(getattr(config_class(), key))
        out[key] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
    return out


def print_summary(summary: list[tuple[CaseResult, bool, str]]) -> None:
    """One line per case: raw per-frame RMS and SD of the five angles (deg), landmark RMSE,
    the fractions tracked and with the knee and ankle measured, the tracking CPU time,
    and whether the case met its targets (raw or filtered, as in its own table)."""
    print(
        "\nsummary (raw per-frame, deg: RMS of hip flexion, adduction, rotation, knee, "
        "ankle | their SD | landmark RMSE, tracked, knee and ankle measured, CPU ms a frame)"
    )
    for r, ok, _ in summary:
        s = angle_stats(r)
        print(f"{r.name:<28}" + "".join(f"{v:6.2f}" for v in s[:, 0]) + " |"
              + "".join(f"{v:5.1f}" for v in s[:, 2])
              + f" | {r.landmark_rmse_mm:5.1f} mm {100 * r.tracked_fraction:5.1f} % "
              f"k{100 * r.knee_fraction:5.1f} a{100 * r.ankle_fraction:5.1f} "
              f"{r.ms_per_frame:6.1f} ms  {'met' if ok else 'MISSED'}")  # fmt: skip
    print(
        "\ntracking alone (raw per-frame diff minus the placement's own error, deg: RMS | SD;"
        " within: the level's angle targets on these)"
    )
    alone = 0
    for r, _, level in summary:
        if r.placement_deg is None:
            continue
        rms, sd, ok = tracking_alone(r, level)
        alone += ok
        print(f"{r.name:<28}" + "".join(f"{v:6.2f}" for v in rms) + " |"
              + "".join(f"{v:5.1f}" for v in sd) + ("  within" if ok else "  OUTSIDE"))  # fmt: skip
    # which misses are the fractions alone (the ankle of a blurred foot, a blurred shank)
    only = [r.name for r, ok, level in summary if not ok and any(
        angles_met(angle_stats(r, f), r, level) for f in (False, True))]  # fmt: skip
    met = sum(ok for _, ok, _ in summary)
    print(f"targets met: {met} of {len(summary)}; missed only on the fractions tracked or "
          f"measured (the angles and landmarks within target on the frames measured): "
          f"{len(only)}" + (f" ({', '.join(only)})" if only else ""))  # fmt: skip
    print(f"tracking alone within the angle targets: {alone} of {len(summary)}")


def tracking_alone(r: CaseResult, level: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """(RMS (5,), SD (5,), within the level's angle targets) of the raw per-frame angle
    difference minus the placement's own error (``r.placement_deg`` must be set)."""
    d = r.diff_deg - r.placement_deg
    rms = np.sqrt(np.nanmean(d**2, axis=0))
    sd = np.nanstd(d, axis=0)
    if level == "clean":
        return rms, sd, bool(np.all(rms <= TARGETS["clean_rms"]))
    return rms, sd, bool(np.all(rms <= TARGETS["real_rms"]) and np.all(sd <= TARGETS["real_sd"]))


def print_seeds_table(runs: list[tuple[int, list[tuple[CaseResult, bool, str]]]]) -> None:
    """The cases of every seed together, per level: targets met (and per seed), mean raw
    RMS and SD of the five angles, cases whose angles and landmarks are within target on
    the frames measured, the placement floor (mean RMS; cases above 3 deg in some angle),
    and the tracking alone (cases within the angle targets; mean RMS)."""
    print("\nover the seeds " + ",".join(str(seed) for seed, _ in runs)
          + " (deg: hip flexion, adduction, rotation, knee, ankle)")  # fmt: skip
    levels = sorted({level for _, summary in runs for _, _, level in summary})
    for level in levels:
        rows = [(seed, r, ok) for seed, summary in runs for r, ok, lv in summary if lv == level]
        per_seed = [sum(ok for s, _, ok in rows if s == seed) for seed, _ in runs]
        stats = np.array([angle_stats(r) for _, r, _ in rows])  # (n, 5, 5)
        angles_ok = sum(angles_met(angle_stats(r), r, level) for _, r, _ in rows)
        floors = np.array([placement_floor(r)[0] for _, r, _ in rows])
        alone = [tracking_alone(r, level) for _, r, _ in rows if r.placement_deg is not None]
        fmt = lambda v: " ".join(f"{x:.2f}" for x in v)  # noqa: E731
        print(f"{level}: {len(rows)} cases, targets met {sum(per_seed)} "
              f"({','.join(map(str, per_seed))}); mean RMS {fmt(stats[:, :, 0].mean(0))}; "
              f"mean SD {fmt(stats[:, :, 2].mean(0))}; angles and landmarks within target "
              f"on the frames measured {angles_ok}")  # fmt: skip
        if alone:
            print(f"  placement floor mean RMS {fmt(np.nanmean(floors, axis=0))}, above 3 deg "
                  f"in {int(np.sum(np.nanmax(floors, axis=1) > 3))}; tracking alone within "
                  f"{sum(ok for _, _, ok in alone)}, mean RMS "
                  f"{fmt(np.mean([rms for rms, _, _ in alone], axis=0))}")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
