"""Bone poses of the synthetic subject and linear-blend skinning.

A :class:`PoseTrack` gives, per frame, the pelvis pose in the body (lab) frame and the joint
coordinates. The right leg follows the chain of :mod:`legmocap.simulate.body` exactly::

    R_thigh = R_pelvis Rz(a) Rx(b) Ry(c)            hip (a, b, c) = flexion, adduction, int. rot.
    R_shank = R_thigh  Rz(-knee) K_knee             knee flexion about the thigh's Z axis
    R_foot  = R_shank  Rz(ankle) K_ankle            ankle dorsiflexion about the shank's Z axis

with the bones' origins at RHJC, RKJC and RAJC (fixed in the proximal bone), so the angles
of ``conventions.md`` computed from the carried landmarks equal (a, b, c, knee, ankle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legmocap.geometry.rotations import (
    invert_transform,
    make_transform,
    rot_x,
    rot_y,
    rot_z,
    rot_zxy,
    rotvec_to_matrix,
)
from legmocap.simulate.body import BONES, Body

__all__ = ["PoseTrack", "bone_poses", "skin_vertices", "landmark_positions"]

_B = {name: k for k, name in enumerate(BONES)}


@dataclass(frozen=True)
class PoseTrack:
    """Poses over T frames (radians, metres, body frame).

    pelvis_offset_m : (T, 3) translation of mid-ASIS from its rest position;
    pelvis_rotvec : (T, 3) rotation of the pelvis about mid-ASIS from its rest orientation
    (rotation vector in the body frame); angles_rad : (T, 5) the right leg's reported angles
    (hip flexion, adduction, internal rotation, knee flexion, ankle dorsiflexion);
    left_rad : (T, 4) left hip flexion, hip abduction, knee flexion, ankle dorsiflexion
    (relative to standing); arms_rad : (T, 8) right then left shoulder flexion, abduction,
    internal rotation and elbow flexion (relative to hanging straight down).
    """

    pelvis_offset_m: np.ndarray
    pelvis_rotvec: np.ndarray
    angles_rad: np.ndarray
    left_rad: np.ndarray
    arms_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.angles_rad)

    def frame(self, i: int | slice | np.ndarray) -> PoseTrack:
        """The track restricted to frames ``i``."""

        def sel(a: np.ndarray) -> np.ndarray:
            return np.atleast_2d(a[i]) if a[i].ndim == 1 else a[i]

        return PoseTrack(*(sel(getattr(self, f)) for f in self.__dataclass_fields__))


def _about(T_parent: np.ndarray, T_rel0: np.ndarray, r: np.ndarray) -> np.ndarray:
    """parent @ rest-relative @ rotation r about the child's origin; (T, 4, 4)."""
    return T_parent @ T_rel0 @ make_transform(r, np.zeros(3))


def bone_poses(body: Body, track: PoseTrack) -> np.ndarray:
    """``T_body_bone`` for every frame and bone, (T, B, 4, 4)."""
    T0 = body.T_body_bone
    n = len(track)
    out = np.zeros((n, len(BONES), 4, 4))
    r_p = rotvec_to_matrix(track.pelvis_rotvec) @ T0[_B["pelvis"], :3, :3]
    T_p = make_transform(r_p, T0[_B["pelvis"], :3, 3] + track.pelvis_offset_m)
    out[:, _B["pelvis"]] = T_p
    a = track.angles_rad
    hip_local = invert_transform(T0[_B["pelvis"]]) @ T0[_B["thigh"], :, 3]
    knee_local = invert_transform(T0[_B["thigh"]]) @ T0[_B["shank"], :, 3]
    ankle_local = invert_transform(T0[_B["shank"]]) @ T0[_B["foot"], :, 3]
    T_t = make_transform(r_p @ rot_zxy(a[:, 0], a[:, 1], a[:, 2]), (T_p @ hip_local)[:, :3])
    r_s = T_t[:, :3, :3] @ rot_z(-a[:, 3]) @ body.K_knee
    T_s = make_transform(r_s, (T_t @ knee_local)[:, :3])
    r_f = r_s @ rot_z(a[:, 4]) @ body.K_ankle
    T_f = make_transform(r_f, (T_s @ ankle_local)[:, :3])
    out[:, _B["thigh"]], out[:, _B["shank"]], out[:, _B["foot"]] = T_t, T_s, T_f

    def rel(parent: str, child: str) -> np.ndarray:
        return invert_transform(T0[_B[parent]]) @ T0[_B[child]]

    lf = track.left_rad
    T_lt = _about(T_p, rel("pelvis", "lthigh"), rot_z(lf[:, 0]) @ rot_x(lf[:, 1]))
    T_ls = _about(T_lt, rel("lthigh", "lshank"), rot_z(-lf[:, 2]))
    T_lf = _about(T_ls, rel("lshank", "lfoot"), rot_z(lf[:, 3]))
    out[:, _B["lthigh"]], out[:, _B["lshank"]], out[:, _B["lfoot"]] = T_lt, T_ls, T_lf
    arms = track.arms_rad
    for k, (side, sgn) in enumerate((("r", 1.0), ("l", -1.0))):
        fl, ab, ir, el = (arms[:, 4 * k + j] for j in range(4))
        T_u = _about(
            T_p, rel("pelvis", f"{side}uarm"), rot_z(fl) @ rot_x(-sgn * ab) @ rot_y(sgn * ir)
        )
        T_fa = _about(T_u, rel(f"{side}uarm", f"{side}farm"), rot_z(el))
        T_h = _about(T_fa, rel(f"{side}farm", f"{side}hand"), np.eye(3))
        out[:, _B[f"{side}uarm"]], out[:, _B[f"{side}farm"]], out[:, _B[f"{side}hand"]] = (
            T_u,
            T_fa,
            T_h,
        )
    return out


def skin_vertices(
    body: Body, poses: np.ndarray, displaced_rest_m: np.ndarray | None = None
) -> np.ndarray:
    """Linear-blend skinning of one frame: poses (B, 4, 4) -> vertices (n, 3), body frame.

    displaced_rest_m : (n, 3) rest vertices with soft-tissue displacements (default: the
    body's rest vertices).
    """
    v = body.vertices_m if displaced_rest_m is None else displaced_rest_m
    m = poses @ invert_transform(body.T_body_bone)  # (B, 4, 4) rest -> posed
    out = np.zeros_like(v)
    for b, idx, wb in _bone_vertices(body):
        if wb is None:  # rigidly attached vertices
            out[idx] += v[idx] @ m[b, :3, :3].T + m[b, :3, 3]
        else:
            out[idx] += wb[:, None] * (v[idx] @ m[b, :3, :3].T + m[b, :3, 3])
    return out


_BONE_VERTICES: dict[int, tuple[np.ndarray, list]] = {}


def _bone_vertices(body: Body) -> list:
    """Per bone: (bone, vertex indices, weights or None when all are 1), cached per body."""
    key = id(body.weights)
    hit = _BONE_VERTICES.get(key)
    if hit is not None and hit[0] is body.weights:
        return hit[1]
    out = []
    w = body.weights
    for b in np.flatnonzero(w.any(axis=0)):
        idx = np.flatnonzero(w[:, b] > 0)
        wb = w[idx, b]
        out.append((int(b), idx, None if np.all(wb == 1.0) else wb))
    _BONE_VERTICES.clear()
    _BONE_VERTICES[key] = (body.weights, out)
    return out


def landmark_positions(body: Body, poses: np.ndarray) -> dict[str, np.ndarray]:
    """Landmarks carried rigidly by their bones: name -> (T, 3) (poses (T, B, 4, 4))."""
    out = {}
    for name, (b, local) in body.landmarks_local().items():
        out[name] = poses[:, b, :3, :3] @ local + poses[:, b, :3, 3]
    return out
