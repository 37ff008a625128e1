"""The thesis's own solver: full coordinates minimised by Box's Complex method.

Each of the four segments has its own position (3) and Euler parameters (a quaternion, 4):
28 unknowns. The objective is the weighted mean squared distance of the data points to
their closest model points (per-segment weights 1 / point count, transition planes as in
the articulated solver) plus penalties, weight ``complex_penalty_weight`` (thesis: 100), on
the unit norm of every quaternion and on the joint constraints (hip, knee and ankle centres
of neighbouring segments coincide; the hinge axes of the knee and ankle are parallel).

The Complex method (Box 1965; Manetsch 1990) keeps 2 n points scattered around the
previous pose; the worst is reflected through the centroid of the others by
``complex_reflection`` and moved halfway toward the centroid while it stays worst; the
search stops when the spread of the objective falls below ``complex_tolerance`` (relative,
thesis: 0.005) or after ``complex_max_evaluations``. The result is converted back to q
(the joint constraints then hold exactly) and its fit statistics are those of q.
"""

from __future__ import annotations

import numpy as np

from legmocap.config import TrackConfig
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import euler_zxy, make_transform, matrix_to_rotvec
from legmocap.models.articulated import ArticulatedModel, forward_kinematics
from legmocap.tracking.chain import ChainState, chain_state, continuous_rotvec
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.lm import SolveResult, fit_stats, with_coverage
from legmocap.tracking.terms import FrameData, correspondences, data_to_model, model_to_data

__all__ = ["solve_complex", "q_to_full", "full_to_q", "complex_objective"]


def _quat_to_matrix(e: np.ndarray) -> np.ndarray:
    """Rotation of the normalised Euler parameters e = (e0, e1, e2, e3) (scalar first)."""
    e = e / np.linalg.norm(e)
    w, x, y, z = e
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def q_to_full(model: ArticulatedModel, q: np.ndarray) -> np.ndarray:
    """Full coordinates (28,) [p_k (3), e_k (4)] x 4 segments of the pose q."""
    poses = forward_kinematics(model, q)
    return np.concatenate([np.r_[T[:3, 3], _matrix_to_quat(T[:3, :3])] for T in poses])


def _poses(x: np.ndarray) -> np.ndarray:
    return np.stack([make_transform(_quat_to_matrix(x[7 * k + 3 : 7 * k + 7]), x[7 * k : 7 * k + 3])
                     for k in range(4)])  # fmt: skip


def full_to_q(
    model: ArticulatedModel, x: np.ndarray, q_ref: np.ndarray | None = None
) -> np.ndarray:
    """q (11,) nearest the full coordinates x (the joint constraints are imposed here)."""
    P = _poses(x)
    Rp, Rt, Rs, Rf = (P[k, :3, :3] for k in range(4))
    q = np.zeros(11)
    q[0:3] = P[0, :3, 3]
    q[3:6] = continuous_rotvec(matrix_to_rotvec(Rp), None if q_ref is None else q_ref[3:6])
    q[6:9] = euler_zxy(Rp.T @ Rt)
    r_knee = matrix_to_rotvec(Rt.T @ Rs @ model.R0_thigh_shank.T)
    q[9] = model.knee_ref_rad - float(r_knee @ model.knee_axis_thigh)
    r_ankle = matrix_to_rotvec(Rs.T @ Rf @ model.R0_shank_foot.T)
    q[10] = model.ankle_ref_rad + float(r_ankle @ model.ankle_axis_shank)
    return q


class _Poses:
    """Stand-in for ChainState where only poses are read."""

    def __init__(self, poses: np.ndarray) -> None:
        self.poses = poses


def complex_objective(
    model: ArticulatedModel, index: ModelIndex, points: np.ndarray, x: np.ndarray,
    config: TrackConfig,
) -> float:  # fmt: skip
    """Data term plus penalised constraints at full coordinates x (see module docstring)."""
    P = _poses(x)
    seg, _, dist, _, _ = correspondences(_Poses(P), index, points, config)  # type: ignore[arg-type]
    cap = config.max_correspondence_m
    d = np.where(seg >= 0, np.minimum(dist, cap), cap)
    counts = np.bincount(seg[seg >= 0], minlength=4).astype(float)
    w = np.ones(len(points))
    if config.weight_by_point_count and (seg >= 0).any():
        active = max(int(np.count_nonzero(counts)), 1)
        seg_w = (seg >= 0).sum() / active / np.maximum(counts, 20.0)
        w = np.where(seg >= 0, seg_w[np.maximum(seg, 0)], 1.0)
    data = float(np.sum(w * d * d) / np.sum(w))

    def world(k: int, p: np.ndarray) -> np.ndarray:
        return P[k, :3, :3] @ p + P[k, :3, 3]

    pen = sum((np.sum(x[7 * k + 3 : 7 * k + 7] ** 2) - 1.0) ** 2 for k in range(4))
    pen += np.sum((world(0, model.hip_in_pelvis_m) - world(1, model.hip_in_thigh_m)) ** 2)
    pen += np.sum((world(1, model.knee_in_thigh_m) - world(2, model.knee_in_shank_m)) ** 2)
    pen += np.sum((world(2, model.ankle_in_shank_m) - world(3, model.ankle_in_foot_m)) ** 2)
    ka = np.cross(P[1, :3, :3] @ model.knee_axis_thigh,
                  P[2, :3, :3] @ model.R0_thigh_shank.T @ model.knee_axis_thigh)  # fmt: skip
    aa = np.cross(P[2, :3, :3] @ model.ankle_axis_shank,
                  P[3, :3, :3] @ model.R0_shank_foot.T @ model.ankle_axis_shank)  # fmt: skip
    pen += np.sum(ka**2) + np.sum(aa**2)
    return data + config.complex_penalty_weight * float(pen)


def solve_complex(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    q0: np.ndarray,
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    *,
    seed: int = 0,
    max_points: int = 300,
) -> SolveResult:
    """Minimise the full-coordinate objective from the pose q0 by the Complex method."""
    rng = np.random.default_rng(seed)
    pts = frame.points
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), size=max_points, replace=False)]
    x0 = q_to_full(model, q0)
    n = len(x0)
    span = np.tile(np.r_[np.full(3, 0.02), np.full(4, 0.04)], 4)
    X = x0 + span * rng.uniform(-1, 1, size=(2 * n, n))
    X[0] = x0
    f = np.array([complex_objective(model, index, pts, x, config) for x in X])
    evals = len(X)
    converged = False
    alpha = config.complex_reflection
    while evals < config.complex_max_evaluations:
        spread = (f.max() - f.min()) / max(abs(f.mean()), 1e-12)
        if spread < config.complex_tolerance:
            converged = True
            break
        w = int(np.argmax(f))
        c = (X.sum(0) - X[w]) / (len(X) - 1)
        xn = c + alpha * (c - X[w])
        fn = complex_objective(model, index, pts, xn, config)
        evals += 1
        tries = 0
        while fn >= f[w] and tries < 8 and evals < config.complex_max_evaluations:
            xn = 0.5 * (xn + c)
            fn = complex_objective(model, index, pts, xn, config)
            evals += 1
            tries += 1
        if fn >= f[w]:  # stuck: pull the worst point toward the best one (Box's remedy)
            xn = 0.5 * (X[w] + X[int(np.argmin(f))])
            fn = complex_objective(model, index, pts, xn, config)
            evals += 1
        X[w], f[w] = xn, fn
    q = full_to_q(model, X[int(np.argmin(f))], q0)
    state: ChainState = chain_state(model, q)
    dt = data_to_model(state, index, frame.points, config)
    stats = fit_stats(dt.distances, dt.segment, len(frame.points), config.inlier_distance_m)
    _, _, _, rms, cover = model_to_data(state, index, frame, intrinsics, config)
    stats = with_coverage(stats, cover, rms)
    return SolveResult(q=q, converged=converged, iterations=evals, stats=stats)
