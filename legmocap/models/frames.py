"""Joint centres and segment frames of the scan pose.

Frames are those of ``docs/conventions.md`` (``legmocap.kinematics.angles.segment_frames``);
their origins follow the thesis (``legmocap.models.articulated``): pelvis mid-ASIS, thigh
mid(RHJC, RKJC), shank mid(RKJC, RAJC), foot mid(RAJC, mid(RMT1, RMT5)).
"""

from __future__ import annotations

import numpy as np

from legmocap.geometry.rotations import make_transform
from legmocap.kinematics.angles import segment_frames
from legmocap.kinematics.landmarks import joint_centres
from legmocap.models.articulated import SEGMENTS

__all__ = ["scan_joint_centres", "segment_origins", "scan_segment_poses"]


def scan_joint_centres(landmarks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """RHJC (Harrington et al. 2007), RKJC and RAJC (midpoints), each (3,), in the scan frame."""
    return {k: np.asarray(v, float) for k, v in joint_centres(landmarks).items()}


def segment_origins(
    landmarks: dict[str, np.ndarray], centres: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """The thesis's segment origins (3,) in the scan frame, keyed by segment name."""
    mid_mt = 0.5 * (landmarks["RMT1"] + landmarks["RMT5"])
    return {
        "pelvis": 0.5 * (landmarks["RASI"] + landmarks["LASI"]),
        "thigh": 0.5 * (centres["RHJC"] + centres["RKJC"]),
        "shank": 0.5 * (centres["RKJC"] + centres["RAJC"]),
        "foot": 0.5 * (centres["RAJC"] + mid_mt),
    }


def scan_segment_poses(
    landmarks: dict[str, np.ndarray], centres: dict[str, np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """``T_scan_segment`` (4, 4) of every segment (proper, orthonormal rotations).

    landmarks : name -> (3,) scan-frame positions of the required landmarks;
    centres : the joint centres (computed from the landmarks when None).
    """
    centres = scan_joint_centres(landmarks) if centres is None else centres
    frames = segment_frames({**landmarks, **centres}, use_given_centres=True)
    origins = segment_origins(landmarks, centres)
    return {name: make_transform(frames[name], origins[name]) for name in SEGMENTS}
