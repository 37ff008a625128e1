"""First-frame pose without a manual guess, and the wider search of failure recovery.

Global registration of the model in its scan pose to the cloud: the principal axis of the
model (the leg's long axis) is aligned with the cloud's, in both directions, and the model
is turned about that axis to ``init_hypotheses`` evenly spaced angles; each hypothesis is
placed so that its camera-facing points share the cloud's centroid, then refined by rigid
ICP (pelvis 6 DOF, joints at the scan pose), and the best few by fit are refined by the
full articulated solver. The best by fit score wins. An optional initial q (a pose file)
is tried first and kept when it fits and the search does not fit better. The search's
fits use the leg's robust kernel on the pelvis too (its own, redescending one reaches
1.5 cm), the last fit the configured one. The placements are scored by a compiled loop
(:func:`placement_score`, checked in ``tests/test_tracking_initialise.py`` against its numpy
statement :func:`placement_score_reference`).
"""

from __future__ import annotations

from dataclasses import replace

import numba
import numpy as np

from legmocap.config import TrackConfig
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import (
    axis_angle_matrix,
    make_transform,
    matrix_to_rotvec,
    perpendicular,
    rotvec_to_matrix,
    unit,
)
from legmocap.models.articulated import ArticulatedModel, forward_kinematics
from legmocap.tracking.chain import apply_increment, turn_pelvis_about_hip
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.kernels import CONFIRMED, FREE_SPACE, depth_test
from legmocap.tracking.lm import SolveResult, solve_lm
from legmocap.tracking.terms import FrameData

__all__ = [
    "global_hypotheses",
    "initialise",
    "local_hypotheses",
    "best_of",
    "placement_score",
    "placement_score_reference",
]

PELVIS_ONLY = np.array([True] * 6 + [False] * 5)


def _principal_axis(points: np.ndarray) -> np.ndarray:
    c = points - points.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)
    return vecs[:, -1]


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit a to unit b."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.clip(a @ b, -1, 1))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        return axis_angle_matrix(perpendicular(a), np.pi)
    return axis_angle_matrix(axis / s, np.arctan2(s, c))


def _q_from_rigid(model: ArticulatedModel, T_cam_scan: np.ndarray,
                  q_scan_frame: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """q of a scan-frame posture (default the scan pose) moved rigidly by T_cam_scan."""
    q = (model.q_scan if q_scan_frame is None else q_scan_frame).copy()
    T_scan_pelvis = make_transform(rotvec_to_matrix(q[3:6]), q[0:3])
    T = T_cam_scan @ T_scan_pelvis
    q[0:3] = T[:3, 3]
    q[3:6] = matrix_to_rotvec(T[:3, :3])
    return q


def global_hypotheses(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    intrinsics: CameraIntrinsics,
    n_angles: int,
    n_keep: int = 32,
    per_rotation: int = 2,
    up: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Rigid placements of the scan-pose model on the cloud, best first.

    Postures: the scan pose and four stepping postures (``_posture_variants``). Rotations:
    the scan's up (foot to pelvis at the standing scan pose) on the camera's up direction when
    it is known (``up``, the floor normal), otherwise the leg's long axis (mid shank-foot to
    pelvis) on the cloud's principal
    axis both ways and tilted by +-12 deg about two axes (the cloud may lean, and may hold
    the whole body); each turned to ``n_angles`` angles about that axis. Translations: a
    grid along the cloud's long axis and across the image
    around the centroid (the cloud may hold the whole body), the depth of each set so the
    model's camera-facing points sit on the observed depth. Each placement is scored by
    the fraction of its visible points the depth image confirms minus the fraction that
    falls on background (free space), without any ICP; the best ``per_rotation`` of each
    rotation compete and the best ``n_keep`` are returned.
    """
    points = frame.points
    cd = points.mean(0)
    view = unit(cd)
    if up is not None:
        axes = [unit(np.asarray(up, float))]
    else:
        a = _principal_axis(points)
        b = unit(np.cross(a, view))
        axes = []
        for sign in (1.0, -1.0):
            axes.append(sign * a)
            for tilt_axis in (b, unit(np.cross(a, b))):
                for t in (-12.0, 12.0):
                    axes.append(axis_angle_matrix(tilt_axis, np.radians(t)) @ (sign * a))
    axis_d = axes[0]
    across = unit(np.cross(axis_d, view))
    offsets = np.array([a * axis_d + b * across for a in np.arange(-0.6, 0.61, 0.05)
                        for b in np.arange(-0.4, 0.41, 0.05)])  # fmt: skip
    depth, fg = frame.depth_m, frame.foreground
    scored: list[tuple[float, np.ndarray, np.ndarray]] = []
    # the subject stands straight in the scan: up is from the foot to the pelvis there
    scan_up = unit(
        model.segments[0].T_scan_segment[:3, 3] - model.segments[3].T_scan_segment[:3, 3]
    )
    for variant in _posture_variants(model):
        poses = forward_kinematics(model, variant)  # in the scan frame
        pts, nrm = [], []
        for k, seg in enumerate(model.segments):
            sel = index.sample_idx[k]
            pts.append(seg.points_m[sel] @ poses[k, :3, :3].T + poses[k, :3, 3])
            nrm.append(seg.normals[sel] @ poses[k, :3, :3].T)
        mp, mn = np.concatenate(pts), np.concatenate(nrm)
        cm = mp.mean(0)
        if up is not None:  # the trunk stays upright whatever the leg does: the scan's up
            axis_m = scan_up
        else:  # only the cloud's long axis is known: align the leg's
            axis_m = unit(poses[0, :3, 3] - 0.5 * (poses[2, :3, 3] + poses[3, :3, 3]))
        scored += _score_rotations(mp, mn, cm, axis_m, axes, n_angles, offsets, cd, view,
                                   depth, fg, intrinsics, per_rotation, variant)  # fmt: skip
    scored.sort(key=lambda st: -st[0])
    out = [_q_from_rigid(model, T, v) for _, T, v in scored[:n_keep]]
    # the scan frame may be the camera frame (e.g. a scan made with the same sensor)
    out.append(model.q_scan.copy())
    return out


def _posture_variants(model: ArticulatedModel) -> list[np.ndarray]:
    """The scan pose and four stepping postures (leg forward by three amounts, back)."""
    out = []
    for hip_deg, knee_deg in ((0.0, 0.0), (15.0, 10.0), (30.0, 5.0), (45.0, 5.0), (-15.0, 25.0)):
        q = model.q_scan.copy()
        q[6] += np.radians(hip_deg)
        q[9] += np.radians(knee_deg)
        out.append(q)
    return out


def _score_rotations(mp, mn, cm, axis_m, axes, n_angles, offsets, cd, view, depth, fg,
                     intrinsics, per_rotation, variant):  # fmt: skip
    scored = []
    for axis_up in axes:
        R_align = _rotation_between(axis_m, axis_up)
        for k in range(n_angles):
            R = axis_angle_matrix(axis_up, 2 * np.pi * k / n_angles) @ R_align
            x0 = (mp - cm) @ R.T + cd
            front = (mn @ R.T) @ view < -0.2
            if front.sum() < 10:
                continue
            vis = x0[front][:: max(1, int(front.sum()) // 150)]  # ~150 points score well
            if depth is None or fg is None:
                scored += [(0.0, make_transform(R, cd - R @ cm + o), variant) for o in offsets[:1]]
                continue
            # each placement's visible side put on the observed depth (two rounds), scored
            score, shift = placement_score(vis, offsets, view, depth, fg, intrinsics, rounds=2)
            t_all = offsets + shift[:, None] * view + cd - R @ cm
            for j in np.argsort(-score)[:per_rotation]:  # keep the hypotheses diverse
                scored.append((float(score[j]), make_transform(R, t_all[j]), variant))
    return scored


def placement_score(
    points: np.ndarray,
    offsets: np.ndarray,
    view: np.ndarray,
    depth: np.ndarray,
    fg: np.ndarray,
    intrinsics: CameraIntrinsics,
    rounds: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Placements of the points (P, 3) moved by offsets (O, 3) and then along the unit view
    direction (3,) by ``rounds`` depth shifts (each the mean observed minus model depth over
    the points on foreground pixels): the shift (O,) and the score (O,) after it, the
    fraction of the points the depth image confirms (foreground within 5 cm) minus the
    fraction over free space (outside the image, or background seen behind them)."""
    score, shift = np.empty(len(offsets)), np.zeros(len(offsets))
    _placement_kernel(np.ascontiguousarray(points, dtype=np.float64),
                      np.ascontiguousarray(offsets, dtype=np.float64),
                      np.ascontiguousarray(view, dtype=np.float64),
                      np.ascontiguousarray(depth, dtype=np.float64),
                      np.ascontiguousarray(fg, dtype=np.bool_), float(intrinsics.fx),
                      float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy),
                      int(rounds), score, shift)  # fmt: skip
    return score, shift


@numba.njit(cache=True)
def _placement_kernel(
    p, offsets, view, depth, fg, fx, fy, cx, cy, rounds, score, shift
):  # pragma: no cover - jitted
    for o in range(offsets.shape[0]):
        for r in range(rounds + 1):
            t0 = offsets[o, 0] + shift[o] * view[0]
            t1 = offsets[o, 1] + shift[o] * view[1]
            t2 = offsets[o, 2] + shift[o] * view[2]
            confirmed = free = on_fg = 0
            diff = 0.0
            for j in range(p.shape[0]):
                state, d = depth_test(p[j, 0] + t0, p[j, 1] + t1, p[j, 2] + t2, depth, fg, fx,
                                      fy, cx, cy, 0.05, -np.inf)  # fmt: skip
                if state == FREE_SPACE:
                    free += 1
                elif state != 0:
                    on_fg += 1
                    diff += d
                    confirmed += state == CONFIRMED
            if r < rounds:
                shift[o] += diff / max(on_fg, 1)
            else:
                score[o] = (confirmed - free) / p.shape[0]


def placement_score_reference(
    points: np.ndarray,
    offsets: np.ndarray,
    view: np.ndarray,
    depth: np.ndarray,
    fg: np.ndarray,
    intrinsics: CameraIntrinsics,
    rounds: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`placement_score` in numpy (the statement the compiled loop is tested
    against)."""
    H, W = depth.shape
    shift = np.zeros(len(offsets))
    for r in range(rounds + 1):
        xs = points[None] + (offsets + shift[:, None] * view)[:, None, :]  # (O, P, 3)
        z = np.maximum(xs[..., 2], 1e-3)
        u = np.round(intrinsics.fx * xs[..., 0] / z + intrinsics.cx).astype(int)
        v = np.round(intrinsics.fy * xs[..., 1] / z + intrinsics.cy).astype(int)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        uc, vc = np.clip(u, 0, W - 1), np.clip(v, 0, H - 1)
        d = np.where(inside, depth[vc, uc], 0.0)
        f = inside & fg[vc, uc]
        if r < rounds:
            shift += np.where(f, d - z, 0.0).sum(1) / np.maximum(f.sum(1), 1)
            continue
        confirmed = f & (np.abs(d - z) < 0.05)
        free = (~inside) | (~f & (d > z + 0.05))
        score = (confirmed.sum(1) - free.sum(1)) / xs.shape[1]
    return score, shift


def local_hypotheses(q_last: np.ndarray, q_pred: np.ndarray | None, points: np.ndarray,
                     model: ArticulatedModel) -> list[np.ndarray]:  # fmt: skip
    """A wider search around the last good pose (failure recovery)."""
    base = [np.array(q_last, float)]
    if q_pred is not None:
        base.append(np.array(q_pred, float))
    out = list(base)
    for dj in ([20, 0, 0, 0, 0], [-20, 0, 0, 0, 0], [0, 0, 0, 30, 0], [0, 0, 0, -30, 0],
               [20, 0, 0, 40, 0], [0, 10, 0, 0, 0], [0, -10, 0, 0, 0], [0, 0, 0, 0, 20],
               [0, 0, 0, 0, -20]):  # fmt: skip
        d = np.zeros(len(base[0]))
        d[6:11] = np.radians(dj)
        out.append(apply_increment(base[0], d))
    return out


def pelvis_tilt_variants(model: ArticulatedModel, q: np.ndarray,
                         angles_deg=(-24.0, -12.0, 12.0, 24.0)) -> list[np.ndarray]:  # fmt: skip
    """q with the pelvis tilted about its own Z axis through the hip, thigh held in place.

    A lateral view barely constrains pelvis tilt against hip flexion (the pelvis surface is
    smooth and its far side unseen): these variants explore that valley explicitly.
    """
    return [turn_pelvis_about_hip(model, q, a) for a in np.radians(angles_deg)]


def best_of(results: list[SolveResult]) -> SolveResult:
    """The hypothesis with the best fit score."""
    return min(results, key=lambda r: r.stats.score)


def initialise(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    initial_q: np.ndarray | None = None,
    up: np.ndarray | None = None,
) -> SolveResult:
    """Pose of a first (or lost) frame by global registration; see module docstring.

    up : (3,) the camera-frame up direction (floor normal) when known.
    """
    full_iters = max(config.max_iterations, 30)
    final = config
    # the pelvis's redescending kernel reaches 3 x its scale: the search's starts are
    # farther off, so they fit with the leg's kernel on the pelvis too, the last fit with it
    config = _wide(config)
    given = None
    if initial_q is not None:
        res = solve_lm(model, index, frame, initial_q, config, intrinsics,
                       max_iterations=full_iters)  # fmt: skip
        res = solve_lm(model, index, frame, res.q, final, intrinsics, max_iterations=full_iters)
        if (
            res.stats.inlier_ratio >= config.min_inlier_ratio
            and res.stats.rmse_m <= config.max_rmse_m
        ):
            given = res
    sub = _thinned(frame, 400)
    mid = _thinned(frame, 1000)
    rigid = []
    hyps = global_hypotheses(model, index, frame, intrinsics, max(config.init_hypotheses, 1),
                             up=up)  # fmt: skip
    for q in hyps:
        r = solve_lm(model, index, sub, q, config, intrinsics, free=PELVIS_ONLY,
                     max_iterations=12)  # fmt: skip
        rigid.append(r)
    rigid.sort(key=lambda r: r.stats.score)
    prior = scan_pose_prior(model, config)
    full = [
        solve_lm(
            model, index, mid, r.q, config, intrinsics, max_iterations=full_iters, pose_prior=prior
        )  # fmt: skip
        for r in rigid[:3]
    ]
    best = explore_tilt(model, index, mid, config, intrinsics, best_of(full), prior)
    found = solve_lm(model, index, frame, best.q, final, intrinsics, max_iterations=full_iters,
                     pose_prior=prior)  # fmt: skip
    # a given pose that fits is kept unless the search fits better: a wrong one can explain
    # half the data loosely (a synthetic leg started 20 cm and 80 deg off: inlier ratio
    # 0.51, RMS 10 mm, against 1.0 and 2.4 mm found)
    return found if given is None else best_of([given, found])


def _wide(config: TrackConfig) -> TrackConfig:
    """The configuration with the leg's robust kernel on the pelvis too."""
    if config.pelvis_robust_kernel == "same" and config.pelvis_robust_scale_m <= 0:
        return config
    return replace(config, pelvis_robust_kernel="same", pelvis_robust_scale_m=0.0)


def _thinned(frame: FrameData, n: int) -> FrameData:
    """The frame with about n of its data points."""
    return FrameData(
        frame.points[:: max(1, len(frame.points) // n)],
        frame.n_points_total,
        frame.depth_m,
        frame.foreground,
        frame.crop,
    )


def scan_pose_prior(model: ArticulatedModel, config: TrackConfig):
    """A weak pull of hip adduction and internal rotation toward the scan pose.

    From one lateral view the pelvis orientation trades almost freely against hip adduction
    and internal rotation (the pelvis shows few points); the subject starts standing as in
    the scan, so the first frame takes the scan's relation where the data cannot tell.
    """
    w = np.zeros(11)
    w[7:9] = config.init_pose_prior_weight
    return (model.q_scan, w) if config.init_pose_prior_weight > 0 else None


def explore_tilt(model, index, frame, config, intrinsics, res: SolveResult,
                 prior=None) -> SolveResult:  # fmt: skip
    """Refine the pelvis-tilt variants of a fit and keep the best (see pelvis_tilt_variants)."""
    iters = max(config.max_iterations, 30)
    cands = [res] + [
        solve_lm(
            model, index, frame, q, config, intrinsics, max_iterations=iters, pose_prior=prior
        )  # fmt: skip
        for q in pelvis_tilt_variants(model, res.q)
    ]
    return best_of(cands)
