"""Segment frames from landmarks and the five joint angles of ``docs/conventions.md``.

Frames are (..., 3, 3) matrices whose columns are the unit X, Y, Z axes. The joint rotation
``R = R_prox^T R_dist`` is decomposed as ``Rz(a) Rx(b) Ry(c)`` (Grood & Suntay 1983; Wu et al.
2002). Reported: hip flexion a, adduction b, internal rotation c (pelvis -> thigh); knee
flexion -a (thigh -> shank); ankle dorsiflexion a (shank -> foot).
"""

from __future__ import annotations

import numpy as np

from legmocap.geometry.rotations import euler_zxy, unit
from legmocap.kinematics.landmarks import ANGLES, JOINT_CENTRES, joint_centres, pelvis_frame

__all__ = ["segment_frames", "angles_from_frames", "angles_from_landmarks"]


def _orth(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return unit(v - np.sum(v * axis, axis=-1, keepdims=True) * axis)


def segment_frames(
    m: dict[str, np.ndarray], use_given_centres: bool = True
) -> dict[str, np.ndarray]:
    """Rotations of pelvis, thigh, shank and foot, each (..., 3, 3).

    m : name -> (..., 3) landmark positions (and optionally RHJC, RKJC, RAJC, which are
    used when ``use_given_centres``; otherwise they are derived from the landmarks).
    """
    jc = joint_centres(m)
    if use_given_centres:
        jc.update({k: m[k] for k in JOINT_CENTRES if k in m})
    pelvis, _ = pelvis_frame(m)
    y = unit(jc["RHJC"] - jc["RKJC"])
    z = _orth(m["RKNE"] - m["RKNM"], y)
    thigh = np.stack([np.cross(y, z), y, z], axis=-1)
    y = unit(jc["RKJC"] - jc["RAJC"])
    z = _orth(m["RANK"] - m["RANM"], y)
    shank = np.stack([np.cross(y, z), y, z], axis=-1)
    x = unit(0.5 * (m["RMT1"] + m["RMT5"]) - m["RHEE"])
    z = _orth(m["RMT5"] - m["RMT1"], x)
    foot = np.stack([x, np.cross(z, x), z], axis=-1)
    return {"pelvis": pelvis, "thigh": thigh, "shank": shank, "foot": foot}


def angles_from_frames(frames: dict[str, np.ndarray]) -> np.ndarray:
    """The five angles in radians, shape (..., 5), order ``ANGLES``, from segment rotations."""

    def rel(p: str, d: str) -> np.ndarray:
        return np.einsum("...ji,...jk->...ik", frames[p], frames[d])

    ha, hb, hc = euler_zxy(rel("pelvis", "thigh"))
    ka, _, _ = euler_zxy(rel("thigh", "shank"))
    aa, _, _ = euler_zxy(rel("shank", "foot"))
    out = np.stack([ha, hb, hc, -ka, aa], axis=-1)
    assert out.shape[-1] == len(ANGLES)
    return out


def angles_from_landmarks(m: dict[str, np.ndarray], use_given_centres: bool = True) -> np.ndarray:
    """The five angles in radians, shape (..., 5), from landmark (and joint centre) positions."""
    return angles_from_frames(segment_frames(m, use_given_centres))
