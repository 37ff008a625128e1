"""The kinematic chain for the solvers: poses, joint axes and point Jacobians in q.

Derivatives use a local increment of the pelvis orientation: the solvers update
``R_pelvis <- exp([d_omega]) R_pelvis`` (a rotation about the camera axes, d_omega (3,)),
so the 11 increment coordinates are ``[d_t (3), d_omega (3), d_hip (3), d_knee, d_ankle]``.
Every other coordinate is additive, as in q (the left hip's three too, when the chain has
the left thigh: ``ChainState``). A world point x on segment k moves with
``dx/d(coordinate j) = a_j x (x - o_j)`` for the rotational coordinates (axis a_j through
o_j, both in the camera frame) and ``dx/dt = I`` for the pelvis translation (the standard
articulated-ICP Jacobian; e.g. Pellegrini et al. 2008, Tagliasacchi et al. 2015).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from legmocap.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix
from legmocap.models.articulated import (
    ArticulatedModel,
    forward_kinematics,
    left_thigh_pose,
    left_thigh_rest,
)
from legmocap.tracking.kernels import chain_poses_axes

__all__ = [
    "ChainState",
    "chain_state",
    "chain_state_reference",
    "point_jacobian",
    "apply_increment",
    "continuous_rotvec",
    "hip_centre_m",
    "turn_pelvis_about_hip",
]

#: first segment moved by each coordinate of the leg (pelvis 0, thigh 1, shank 2, foot 3)
FIRST_SEGMENT = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1, 2, 3])
#: the left hip's coordinates, q[11:14] when the chain has the left thigh (segment 4)
LEFT_HIP = slice(11, 14)
#: MOVES[s, j]: coordinate j moves segment s (5 segments: the leg's four and the left
#: thigh, which the pelvis and the left hip move; 14 coordinates)
MOVES = np.zeros((5, 14), bool)
for _j, _first in enumerate(FIRST_SEGMENT):
    MOVES[_first:4, _j] = True
MOVES[4, :6] = MOVES[4, LEFT_HIP] = True


@dataclass(frozen=True)
class ChainState:
    """Poses and joint axes at one q.

    q : (11,) the leg's coordinates, or (14,) with the left hip's Cardan angles (the chain
    then has the left thigh, ``model.left_thigh``, as a fifth segment). poses : (S, 4, 4)
    T_camera_segment (S = 4 or 5); axes : (n, 3) world axis of every rotational coordinate
    (rows 0-2 unused); centres : (n, 3) a point on each axis (rows 3-5: the pelvis origin).
    """

    q: np.ndarray
    poses: np.ndarray
    axes: np.ndarray
    centres: np.ndarray


def chain_state(model: ArticulatedModel, q: np.ndarray) -> ChainState:
    """Forward kinematics plus the world joint axes at q (see :class:`ChainState`; compiled,
    ``kernels.chain_poses_axes``; :func:`chain_state_reference` states it in numpy)."""
    q = np.ascontiguousarray(q, dtype=float)
    poses, axes, centres = chain_poses_axes(q, *_chain_constants(model, len(q) > 11))
    return ChainState(q=q, poses=poses, axes=axes, centres=centres)


_CONSTANTS: dict[tuple[int, bool], tuple[weakref.ref, tuple]] = {}


def _chain_constants(model: ArticulatedModel, left: bool) -> tuple:
    """The model's joint geometry as the compiled chain takes it (kept per model)."""
    hit = _CONSTANTS.get((id(model), left))
    if hit is not None and hit[0]() is model:
        return hit[1]
    f = lambda v: np.ascontiguousarray(v, dtype=float)  # noqa: E731
    consts = (
        f(model.hip_in_pelvis_m), f(model.hip_in_thigh_m), f(model.knee_in_thigh_m),
        f(model.knee_in_shank_m), f(model.knee_axis_thigh), float(model.knee_ref_rad),
        f(model.R0_thigh_shank), f(model.ankle_in_shank_m), f(model.ankle_in_foot_m),
        f(model.ankle_axis_shank), float(model.ankle_ref_rad), f(model.R0_shank_foot),
        f(left_thigh_rest(model)) if left else np.eye(4),
    )  # fmt: skip
    for key in [k for k, (ref, _) in _CONSTANTS.items() if ref() is None]:
        del _CONSTANTS[key]
    _CONSTANTS[(id(model), left)] = (weakref.ref(model), consts)
    return consts


def chain_state_reference(model: ArticulatedModel, q: np.ndarray) -> ChainState:
    """:func:`chain_state` in numpy (the statement the compiled chain is tested against)."""
    q = np.asarray(q, float)
    n = len(q)
    poses = forward_kinematics(model, q)
    Rp, tp = poses[0, :3, :3], poses[0, :3, 3]
    axes = np.zeros((n, 3))
    centres = np.zeros((n, 3))
    axes[3:6] = np.eye(3)
    centres[3:6] = tp
    axes[6:9] = _cardan_axes(Rp, q[6], q[7])
    centres[6:9] = Rp @ model.hip_in_pelvis_m + tp
    Rt, tt = poses[1, :3, :3], poses[1, :3, 3]
    axes[9] = -(Rt @ model.knee_axis_thigh)
    centres[9] = Rt @ model.knee_in_thigh_m + tt
    Rs, ts = poses[2, :3, :3], poses[2, :3, 3]
    axes[10] = Rs @ model.ankle_axis_shank
    centres[10] = Rs @ model.ankle_in_shank_m + ts
    if n > 11:
        T_left = left_thigh_pose(model, poses[0], q[LEFT_HIP])
        axes[LEFT_HIP] = _cardan_axes(Rp @ left_thigh_rest(model)[:3, :3], q[11], q[12])
        centres[LEFT_HIP] = T_left[:3, 3]
        poses = np.concatenate([poses, T_left[None]])
    return ChainState(q=q, poses=poses, axes=axes, centres=centres)


def _cardan_axes(R: np.ndarray, a: float, b: float) -> np.ndarray:
    """(3, 3) world axes of a joint ``R Rz(a) Rx(b) Ry(c)`` (rows: Z, then the rotated X, then
    the twice-rotated Y), R the proximal frame's orientation at the joint's zero."""
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    # Rz(a)'s X column, and Rz(a) Rx(b)'s Y column
    return np.stack([R[:, 2], R @ np.array([ca, sa, 0.0]), R @ np.array([-sa * cb, ca * cb, sb])])


def point_jacobian(state: ChainState, x: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """d x / d increment for world points x (m, 3) on segments ``segment`` (m,) -> (m, 3, n)."""
    m, n = len(x), len(state.q)
    J = np.zeros((m, 3, n))
    J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
    for j in range(3, n):
        moved = MOVES[segment, j]
        if not moved.any():
            continue
        J[moved, :, j] = np.cross(state.axes[j], x[moved] - state.centres[j])
    return J


def continuous_rotvec(rotvec: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """The rotation vector equivalent to ``rotvec`` (angle +- 2 pi) nearest ``previous``.

    Keeps q[3:6] continuous over time when the pelvis orientation is near a half turn, so
    trajectories of q can be filtered.
    """
    rotvec = np.asarray(rotvec, float)
    if previous is None or not np.all(np.isfinite(previous)):
        return rotvec
    angle = np.linalg.norm(rotvec)
    if angle < 1e-9:
        return rotvec
    axis = rotvec / angle
    cands = rotvec + (_TURNS * 2 * np.pi)[:, None] * axis  # the last: rotvec itself
    return cands[np.argmin(np.sum((cands - previous) ** 2, axis=1))]


#: the candidates of continuous_rotvec, in turns (the first nearest wins)
_TURNS = np.array([-2.0, -1.0, 1.0, 2.0, 0.0])


def apply_increment(q: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """q after an increment (see module docstring); the pelvis rotation vector stays continuous."""
    out = np.array(q, float)
    out[0:3] += delta[0:3]
    R = rotvec_to_matrix(delta[3:6]) @ rotvec_to_matrix(q[3:6])
    out[3:6] = continuous_rotvec(matrix_to_rotvec(R), q[3:6])
    out[6:] += delta[6:]
    return out


def hip_centre_m(model: ArticulatedModel, q: np.ndarray) -> np.ndarray:
    """(3,) the hip centre (RHJC) at q in the camera frame, carried by the pelvis."""
    return rotvec_to_matrix(q[3:6]) @ model.hip_in_pelvis_m + q[0:3]


def turn_pelvis_about_hip(model: ArticulatedModel, q: np.ndarray, angle_rad: float) -> np.ndarray:
    """q with the pelvis turned by ``angle_rad`` about its own Z axis through the hip centre,
    the leg (and the left thigh) held in place: the hip's first Cardan axis is the pelvis's Z,
    so hip flexion (and the left hip's) takes the turn back exactly."""
    q = np.array(q, float)
    R = rotvec_to_matrix(q[3:6])
    hip_m = hip_centre_m(model, q)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    R2 = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    q[3:6] = continuous_rotvec(matrix_to_rotvec(R2), q[3:6])
    q[0:3] = hip_m - R2 @ model.hip_in_pelvis_m
    q[6] -= angle_rad
    if len(q) > 11:  # the left thigh's rest frame has the pelvis's axes
        q[11] -= angle_rad
    return q


def increment_between(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """The increment that takes q_from to q_to (pelvis rotation as a camera-frame rotvec)."""
    d = np.asarray(q_to, float) - np.asarray(q_from, float)
    R = rotvec_to_matrix(q_to[3:6]) @ rotvec_to_matrix(q_from[3:6]).T
    d[3:6] = matrix_to_rotvec(R)
    return d
