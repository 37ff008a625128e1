"""The landmark vocabulary of ``docs/conventions.md`` and the joint-centre definitions."""

from __future__ import annotations

import numpy as np

from legmocap.geometry.rotations import unit

__all__ = [
    "LANDMARKS",
    "OPTIONAL_LANDMARKS",
    "JOINT_CENTRES",
    "LANDMARK_SEGMENT",
    "JOINT_CENTRE_SEGMENT",
    "ANGLES",
    "pelvis_frame",
    "harrington_rhjc",
    "joint_centres",
]

#: Required skin landmarks, in the order used by every array of legmocap.
LANDMARKS: tuple[str, ...] = (
    "RASI", "LASI", "RPSI", "LPSI", "RKNE", "RKNM", "RANK", "RANM", "RMT1", "RMT5", "RHEE",
)  # fmt: skip
#: Landmarks that may be given (RPER: perineum, for the pelvis-thigh plane; NAVEL: pelvis top).
OPTIONAL_LANDMARKS: tuple[str, ...] = ("RPER", "NAVEL")
#: Joint centres, in order.
JOINT_CENTRES: tuple[str, ...] = ("RHJC", "RKJC", "RAJC")
#: The segment each landmark moves with.
LANDMARK_SEGMENT: dict[str, str] = {
    "RASI": "pelvis", "LASI": "pelvis", "RPSI": "pelvis", "LPSI": "pelvis",
    "RKNE": "thigh", "RKNM": "thigh", "RANK": "shank", "RANM": "shank",
    "RMT1": "foot", "RMT5": "foot", "RHEE": "foot",
    "RPER": "pelvis", "NAVEL": "pelvis",
}  # fmt: skip
#: The segment each joint centre moves with as a virtual marker (the proximal one's child).
JOINT_CENTRE_SEGMENT: dict[str, str] = {"RHJC": "thigh", "RKJC": "shank", "RAJC": "foot"}
#: The five reported angles, in order (degrees in files).
ANGLES: tuple[str, ...] = (
    "hip_flexion", "hip_adduction", "hip_internal_rotation", "knee_flexion",
    "ankle_dorsiflexion",
)  # fmt: skip


def _orth(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return unit(v - np.sum(v * axis, axis=-1, keepdims=True) * axis)


def pelvis_frame(m: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis rotation (..., 3, 3) (columns X, Y, Z) and origin mid-ASIS (..., 3)."""
    z = unit(m["RASI"] - m["LASI"])
    mid_asis = 0.5 * (m["RASI"] + m["LASI"])
    mid_psis = 0.5 * (m["RPSI"] + m["LPSI"])
    x = _orth(mid_asis - mid_psis, z)
    return np.stack([x, np.cross(z, x), z], axis=-1), mid_asis


def harrington_rhjc(m: dict[str, np.ndarray]) -> np.ndarray:
    """Right hip joint centre (..., 3) in metres, Harrington et al. (2007).

    Regression in mm in the pelvis frame (origin mid-ASIS, x anterior, y superior, z right):
    x = -0.24 PD - 9.9, y = -0.30 PW - 10.9, z = 0.33 PW + 7.3, with PW = |RASI - LASI| and
    PD = |mid-ASIS - mid-PSIS|.

    Harrington, M.E., et al. (2007) J Biomech 40:595-602.
    """
    r, origin = pelvis_frame(m)
    pw_mm = 1000.0 * np.linalg.norm(m["RASI"] - m["LASI"], axis=-1)
    pd_mm = 1000.0 * np.linalg.norm(
        0.5 * (m["RASI"] + m["LASI"]) - 0.5 * (m["RPSI"] + m["LPSI"]), axis=-1
    )
    local_m = np.stack([-0.24 * pd_mm - 9.9, -0.30 * pw_mm - 10.9, 0.33 * pw_mm + 7.3], -1) / 1e3
    return origin + np.einsum("...ij,...j->...i", r, local_m)


def joint_centres(m: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """RHJC (Harrington), RKJC = mid(RKNE, RKNM), RAJC = mid(RANK, RANM)."""
    return {
        "RHJC": harrington_rhjc(m),
        "RKJC": 0.5 * (m["RKNE"] + m["RKNM"]),
        "RAJC": 0.5 * (m["RANK"] + m["RANM"]),
    }
