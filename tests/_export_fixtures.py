"""A synthetic articulated leg and Result/TrialResult-like inputs for the export tests.

The model is built like the real one (segment frames of conventions.md from landmarks,
thesis origins, hinge axes along RKNE-RKNM and RANK-RANM) but from made-up landmarks. The
knee hinge axis is deliberately not perpendicular to the femoral axis, so the hinge
coordinate and the Grood-Suntay flexion differ slightly, as they do on real scans.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics
from legmocap.geometry.rotations import (
    invert_transform,
    make_transform,
    rot_y,
    transform_points,
    unit,
)
from legmocap.kinematics.angles import angles_from_landmarks, segment_frames
from legmocap.kinematics.landmarks import (
    ANGLES,
    JOINT_CENTRE_SEGMENT,
    LANDMARK_SEGMENT,
    harrington_rhjc,
)
from legmocap.models.articulated import (
    ArticulatedModel,
    Segment,
    forward_kinematics,
    marker_positions,
)
from legmocap.models.build import kinematic_chain

try:  # E1's dataclasses when they exist
    from legmocap.formats.result_file import Result, TrialResult  # type: ignore
except ImportError:  # pragma: no cover - until legmocap.formats.result_file exists

    @dataclass(frozen=True)
    class TrialResult:  # type: ignore[no-redef]
        name: str
        times_s: np.ndarray
        status: np.ndarray
        q: np.ndarray
        q_filtered: np.ndarray
        poses_camera: np.ndarray
        marker_names: tuple[str, ...]
        markers_camera_m: np.ndarray
        angles_rad_raw: np.ndarray
        angles_rad: np.ndarray
        rmse_m: np.ndarray
        inlier_ratio: np.ndarray
        iterations: np.ndarray
        converged: np.ndarray
        segment_rmse_m: np.ndarray
        T_lab_camera: np.ndarray

        @property
        def tracked(self) -> np.ndarray:
            return (self.status == 0) | (self.status == 1)

    @dataclass(frozen=True)
    class Result:  # type: ignore[no-redef]
        model: ArticulatedModel
        intrinsics: CameraIntrinsics
        floor_plane: np.ndarray
        trials: dict[str, Any]
        config: dict = field(default_factory=dict)
        provenance: dict = field(default_factory=dict)
        subject_id: str = ""
        body_mass_kg: float | None = None


#: the camera looks at the subject's right side from about 2 m, tilted down a little
R_CAM_SUBJECT = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]) @ rot_y(0.2)
FLOOR_BELOW_ASIS_M = 0.93


def _surface(p0, p1, radius, n, rng):
    t = rng.random(n)
    th = rng.random(n) * 2 * np.pi
    axis = unit(p1 - p0)
    a = unit(np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0]))
    b = np.cross(axis, a)
    r = radius * (1.0 - 0.3 * t)
    nrm = np.cos(th)[:, None] * a + np.sin(th)[:, None] * b
    return p0 + t[:, None] * (p1 - p0) + r[:, None] * nrm, nrm


def make_model(seed: int = 0, n_points: int = 800) -> ArticulatedModel:
    """A synthetic model in its scan pose; scan frame = camera frame."""
    rng = np.random.default_rng(seed)
    lm = {
        "RASI": np.array([0.0, 0.0, 0.125]),
        "LASI": np.array([0.0, 0.0, -0.125]),
        "RPSI": np.array([-0.165, 0.03, 0.045]),
        "LPSI": np.array([-0.165, 0.03, -0.045]),
    }
    hjc = harrington_rhjc(lm)
    kjc = hjc + np.array([0.01, -0.41, 0.005])
    ajc = kjc + np.array([-0.02, -0.39, -0.01])
    lm.update(
        RKNE=kjc + np.array([0.004, 0.006, 0.047]),  # hinge axis 7 deg off the frame's Z
        RKNM=kjc - np.array([0.004, 0.006, 0.047]),
        RANK=ajc + np.array([-0.01, -0.004, 0.034]),
        RANM=ajc - np.array([-0.01, -0.004, 0.034]),
        RHEE=ajc + np.array([-0.065, -0.05, 0.0]),
        RMT1=ajc + np.array([0.145, -0.07, -0.03]),
        RMT5=ajc + np.array([0.13, -0.07, 0.035]),
    )
    T_cam_subj = make_transform(R_CAM_SUBJECT, np.array([0.1, -0.2, 2.0]))
    lm = {k: transform_points(T_cam_subj, v[None])[0] for k, v in lm.items()}
    hjc, kjc, ajc = (transform_points(T_cam_subj, p[None])[0] for p in (hjc, kjc, ajc))
    centres = {"RHJC": hjc, "RKJC": kjc, "RAJC": ajc}
    frames = segment_frames({**lm, **centres})
    mid_mt = 0.5 * (lm["RMT1"] + lm["RMT5"])
    origins = {
        "pelvis": 0.5 * (lm["RASI"] + lm["LASI"]),
        "thigh": 0.5 * (hjc + kjc),
        "shank": 0.5 * (kjc + ajc),
        "foot": 0.5 * (ajc + mid_mt),
    }
    T = {k: make_transform(frames[k], origins[k]) for k in frames}
    up = R_CAM_SUBJECT[:, 1]
    surf = {
        "pelvis": _surface(origins["pelvis"] - 0.05 * up, origins["pelvis"] + 0.1 * up, 0.14,
                           n_points, rng),
        "thigh": _surface(hjc, kjc, 0.08, n_points, rng),
        "shank": _surface(kjc, ajc, 0.055, n_points, rng),
        "foot": _surface(lm["RHEE"], mid_mt, 0.04, n_points, rng),
    }  # fmt: skip
    segments = []
    for name in ("pelvis", "thigh", "shank", "foot"):
        Ti = invert_transform(T[name])
        carried = {k: v for k, v in lm.items() if LANDMARK_SEGMENT[k] == name}
        carried |= {k: v for k, v in centres.items() if JOINT_CENTRE_SEGMENT[k] == name}
        pts, nrm = surf[name]
        segments.append(
            Segment(
                name=name,
                points_m=transform_points(Ti, pts),
                normals=nrm @ Ti[:3, :3].T,
                landmarks_m={k: transform_points(Ti, v[None])[0] for k, v in carried.items()},
                T_scan_segment=T[name],
            )
        )
    return ArticulatedModel(
        segments=tuple(segments), subject_id="synthetic", **kinematic_chain(lm, centres, T)
    )


def floor_plane(model: ArticulatedModel) -> np.ndarray:
    """The floor (4,) [n, d] in the camera frame, n up, 0.93 m below the scan's mid-ASIS."""
    n = R_CAM_SUBJECT[:, 1]
    p = model.segments[0].T_scan_segment[:3, 3] - FLOOR_BELOW_ASIS_M * n
    return np.r_[n, -n @ p]


def gait_q(model: ArticulatedModel, n_frames: int = 60, fps: float = 30.0) -> np.ndarray:
    """(T, 11) a walking-like motion: the pelvis moves forward while the leg swings."""
    t = np.arange(n_frames) / fps
    ph = 2 * np.pi * t / 1.1
    q = np.tile(model.q_scan, (n_frames, 1))
    fwd = R_CAM_SUBJECT[:, 0]
    q[:, 0:3] += np.outer(0.4 * t, fwd) + np.outer(0.01 * np.sin(2 * ph), R_CAM_SUBJECT[:, 1])
    q[:, 6] = np.radians(15 + 20 * np.sin(ph))
    q[:, 7] = np.radians(3 * np.sin(ph + 0.5))
    q[:, 8] = np.radians(5 * np.cos(ph))
    q[:, 9] = np.radians(30 - 28 * np.cos(ph + 1.0))
    q[:, 10] = np.radians(5 + 12 * np.sin(ph - 0.7))
    return q


def make_trial(
    model: ArticulatedModel, name: str = "walk", n_frames: int = 60, untracked=()
) -> TrialResult:
    """A TrialResult whose filtered and raw trajectories are FK of :func:`gait_q`."""
    q = gait_q(model, n_frames)
    status = np.zeros(n_frames, np.int8)
    bad = np.zeros(n_frames, bool)
    bad[list(untracked)] = True
    status[bad] = 2
    q[bad] = np.nan
    poses = forward_kinematics(model, np.where(bad[:, None], model.q_scan, q))
    poses[bad] = np.nan
    names, markers = marker_positions(model, poses)
    lm = {k: markers[:, i] for i, k in enumerate(names)}
    angles = angles_from_landmarks(lm)
    return TrialResult(
        name=name,
        times_s=np.arange(n_frames) / 30.0,
        status=status,
        q=q,
        q_filtered=q.copy(),
        poses_camera=poses,
        marker_names=names,
        markers_camera_m=markers,
        angles_rad_raw=angles,
        angles_rad=angles.copy(),
        rmse_m=np.where(bad, np.nan, 0.004),
        inlier_ratio=np.where(bad, 0.0, 0.9),
        iterations=np.full(n_frames, 5),
        converged=~bad,
        segment_rmse_m=np.full((n_frames, 4), 0.004),
        T_lab_camera=np.full((4, 4), np.nan),
    )


def make_result(n_frames: int = 60, untracked=(), body_mass_kg: float | None = 70.0) -> Result:
    """A Result with one trial ``walk`` (T_lab_camera NaN: the export computes it)."""
    model = make_model()
    trial = make_trial(model, "walk", n_frames, untracked)
    kwargs: dict[str, Any] = dict(
        model=model,
        intrinsics=KINECT_V2_DEPTH,
        floor_plane=floor_plane(model),
        trials={"walk": trial},
        config={},
        provenance={"made_by": "tests/_export_fixtures.py"},
        subject_id="synthetic",
        body_mass_kg=body_mass_kg,
    )
    return Result(**kwargs)


def with_lab_frame(result: Result, T_lab_camera: np.ndarray) -> Result:
    """The result with every trial's T_lab_camera replaced."""
    trials = {k: replace(v, T_lab_camera=T_lab_camera) for k, v in result.trials.items()}
    return replace(result, trials=trials)


__all__ = ["make_model", "make_trial", "make_result", "floor_plane", "gait_q", "ANGLES"]
