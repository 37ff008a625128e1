"""Ground truth of a simulated trial, in the camera frame, from the poses alone.

Landmarks are carried rigidly by their bones (the anatomical points, not the skin that
slides over them); joint centres are the bones' origins (RHJC is the Harrington centre of
the truth landmarks by construction); the five angles are computed back from the truth
landmarks with :func:`legmocap.kinematics.angles.angles_from_landmarks`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from legmocap.formats.sim_truth import TrialTruth
from legmocap.geometry.rotations import invert_transform, make_transform, matrix_to_rotvec
from legmocap.kinematics.angles import angles_from_landmarks
from legmocap.kinematics.landmarks import ANGLES, JOINT_CENTRES, LANDMARKS
from legmocap.simulate.body import BONES, Body
from legmocap.simulate.rig import PoseTrack, bone_poses, landmark_positions

__all__ = ["trial_truth", "segment_poses_from_bones"]

_EXTRA = ("RPER", "NAVEL")


def segment_poses_from_bones(poses: np.ndarray, landmarks: dict[str, np.ndarray]) -> np.ndarray:
    """``T_frame_segment`` (T, 4, 4, 4) of pelvis, thigh, shank, foot with the model's
    origins (mid-ASIS, mid(RHJC, RKJC), mid(RKJC, RAJC), mid(RAJC, mid(RMT1, RMT5))) and the
    bones' (conventions.md) rotations; poses (T, B, 4, 4) in that frame."""
    b = {n: BONES.index(n) for n in ("pelvis", "thigh", "shank", "foot")}
    hjc, kjc, ajc = (poses[:, b[n], :3, 3] for n in ("thigh", "shank", "foot"))
    mt = 0.5 * (landmarks["RMT1"] + landmarks["RMT5"])
    origins = [poses[:, b["pelvis"], :3, 3], 0.5 * (hjc + kjc), 0.5 * (kjc + ajc), 0.5 * (ajc + mt)]
    return np.stack(
        [make_transform(poses[:, b[n], :3, :3], o) for n, o in zip(b, origins, strict=True)],
        axis=1,
    )


def trial_truth(
    body: Body,
    track: PoseTrack,
    times_s: np.ndarray,
    T_body_camera: np.ndarray,
    *,
    dropped_frames: np.ndarray | None = None,
    zero_frames: np.ndarray | None = None,
    meta: dict[str, Any] | None = None,
) -> TrialTruth:
    """The truth of every nominal frame of a trial."""
    T_cb = invert_transform(T_body_camera)
    poses = T_cb[None, None] @ bone_poses(body, track)
    lm = landmark_positions(body, poses)
    angles = angles_from_landmarks({k: lm[k] for k in LANDMARKS}, use_given_centres=False)
    jc = np.stack([poses[:, BONES.index(n), :3, 3] for n in ("thigh", "shank", "foot")], 1)
    seg = segment_poses_from_bones(poses, lm)
    pelvis = poses[:, 0]
    q = np.concatenate(
        [pelvis[:, :3, 3], matrix_to_rotvec(pelvis[:, :3, :3]), track.angles_rad], axis=1
    )
    n_up = T_cb[:3, 1]
    floor = np.concatenate([n_up, [-float(n_up @ T_cb[:3, 3])]])
    return TrialTruth(
        times_s=np.asarray(times_s, float),
        angles_deg=np.degrees(angles),
        commanded_angles_deg=np.degrees(track.angles_rad),
        angle_names=ANGLES,
        landmarks_m=np.stack([lm[k] for k in LANDMARKS], 1),
        names=LANDMARKS,
        joint_centres_m=jc,
        jc_names=JOINT_CENTRES,
        q=q,
        segment_poses=seg,
        T_lab_camera=np.asarray(T_body_camera, float),
        floor_plane=floor,
        extra_landmarks_m=np.stack([lm[k] for k in _EXTRA], 1),
        extra_names=_EXTRA,
        dropped_frames=np.asarray([] if dropped_frames is None else dropped_frames, np.int64),
        zero_frames=np.asarray([] if zero_frames is None else zero_frames, np.int64),
        meta=dict(meta or {}),
    )
