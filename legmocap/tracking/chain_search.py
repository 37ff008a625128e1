"""Articulated search of a lost leg: a grid over hip flexion and knee flexion, scored in the image.

When a fast movement leaves the leg far from its prediction (a kick swings the knee by
30-40 deg between two frames at 15 Hz), ICP from the prediction falls into the wrong valley
and the rigid global registration of ``initialise.py`` cannot help either: the leg is no
longer in its scan posture. The pelvis, however, moves slowly and stays well predicted. So
the recovery keeps the pelvis (and hip adduction, rotation and the ankle) of a reference
pose and samples the two coordinates that move fast in the sagittal plane: hip flexion x
knee flexion on a grid. Each grid posture is scored without ICP, vectorised over all
postures, by projecting the camera-facing model samples of the thigh, shank and foot into
the observed depth image: confirmed (foreground within ``CONFIRM_M`` of the model's depth)
minus free space (background seen behind the model, or outside the image), over the visible
samples (generate-and-test; cf. the hypothesis scoring of Ganapathi et al. 2012). The best
few, kept apart in the grid, are refined by the articulated solver. The scoring is a
compiled loop (:func:`score_postures`, about 6 ms for the 315 postures of a frame); ``tests/
test_tracking_chain_search.py`` checks it against the numpy statement
:func:`score_postures_reference` (about 115 ms).
"""

from __future__ import annotations

import numba
import numpy as np

from legmocap.geometry.camera import CameraIntrinsics
from legmocap.models.articulated import ArticulatedModel, forward_kinematics
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.kernels import CONFIRMED, FREE_SPACE, depth_test
from legmocap.tracking.terms import FrameData

__all__ = ["chain_hypotheses", "score_postures", "score_postures_reference"]

#: grids of the search (deg): hip flexion and knee flexion
HIP_FLEXION_DEG = np.arange(-30.0, 120.1, 7.5)
KNEE_FLEXION_DEG = np.arange(0.0, 140.1, 10.0)
#: a model sample within this of the observed depth is confirmed (m)
CONFIRM_M = 0.03
#: segments scored: thigh, shank, foot (the pelvis is held)
LEG_SEGMENTS = (1, 2, 3)


def score_postures(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    intrinsics: CameraIntrinsics,
    q: np.ndarray,
) -> np.ndarray:
    """Image score of postures q (N, 11): confirmed minus free-space fraction of the leg's
    camera-facing model samples (N,), -1 where fewer than 20 samples face the camera."""
    poses = forward_kinematics(model, np.atleast_2d(q))  # (N, 4, 4, 4)
    counts = np.zeros((len(poses), 3))  # confirmed, free space, camera-facing
    for k in LEG_SEGMENTS:
        sel = index.sample_idx[k]
        _score_segment(
            np.ascontiguousarray(poses[:, k, :3, :3]),
            np.ascontiguousarray(poses[:, k, :3, 3]),
            np.ascontiguousarray(index.segments[k].points[sel], dtype=np.float64),
            np.ascontiguousarray(index.segments[k].normals[sel], dtype=np.float64),
            np.ascontiguousarray(frame.depth_m, dtype=np.float64),
            np.ascontiguousarray(frame.foreground, dtype=np.bool_),
            float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx),
            float(intrinsics.cy), counts,
        )  # fmt: skip
    conf, free, front_n = counts.T
    return np.where(front_n >= 20, (conf - free) / np.maximum(front_n, 1), -1.0)


@numba.njit(cache=True)
def _score_segment(R, t, p, nrm, depth, fg, fx, fy, cx, cy, counts):  # pragma: no cover - jitted
    # per posture a: the samples p (P, 3) moved by (R[a], t[a]); a camera-facing one is
    # confirmed (foreground within CONFIRM_M of its depth) or lies over free space (outside
    # the image, or background seen behind it); counts[a] += (confirmed, free, facing)
    for a in range(R.shape[0]):
        r = R[a]
        for j in range(p.shape[0]):
            x0 = r[0, 0] * p[j, 0] + r[0, 1] * p[j, 1] + r[0, 2] * p[j, 2] + t[a, 0]
            x1 = r[1, 0] * p[j, 0] + r[1, 1] * p[j, 1] + r[1, 2] * p[j, 2] + t[a, 1]
            x2 = r[2, 0] * p[j, 0] + r[2, 1] * p[j, 1] + r[2, 2] * p[j, 2] + t[a, 2]
            n0 = r[0, 0] * nrm[j, 0] + r[0, 1] * nrm[j, 1] + r[0, 2] * nrm[j, 2]
            n1 = r[1, 0] * nrm[j, 0] + r[1, 1] * nrm[j, 1] + r[1, 2] * nrm[j, 2]
            n2 = r[2, 0] * nrm[j, 0] + r[2, 1] * nrm[j, 1] + r[2, 2] * nrm[j, 2]
            if not (n0 * x0 + n1 * x1 + n2 * x2 < -0.2 * np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)):
                continue
            counts[a, 2] += 1.0
            state, _ = depth_test(x0, x1, x2, depth, fg, fx, fy, cx, cy, CONFIRM_M, 0.1)
            if state == CONFIRMED:
                counts[a, 0] += 1.0
            elif state == FREE_SPACE:
                counts[a, 1] += 1.0


def score_postures_reference(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    intrinsics: CameraIntrinsics,
    q: np.ndarray,
) -> np.ndarray:
    """:func:`score_postures` in numpy (the statement the compiled loop is tested against)."""
    poses = forward_kinematics(model, np.atleast_2d(q))  # (N, 4, 4, 4)
    depth, fg = frame.depth_m, frame.foreground
    H, W = depth.shape
    conf = np.zeros(len(poses))
    free = np.zeros(len(poses))
    front_n = np.zeros(len(poses))
    for k in LEG_SEGMENTS:
        sel = index.sample_idx[k]
        p_local = index.segments[k].points[sel]
        n_local = index.segments[k].normals[sel]
        R, t = poses[:, k, :3, :3], poses[:, k, :3, 3]
        x = np.einsum("nij,pj->npi", R, p_local) + t[:, None, :]  # (N, P, 3)
        nrm = np.einsum("nij,pj->npi", R, n_local)
        front = np.einsum("npi,npi->np", nrm, x) < -0.2 * np.linalg.norm(x, axis=2)
        z = np.maximum(x[..., 2], 1e-3)
        u = np.round(intrinsics.fx * x[..., 0] / z + intrinsics.cx).astype(int)
        v = np.round(intrinsics.fy * x[..., 1] / z + intrinsics.cy).astype(int)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (x[..., 2] > 0.1)
        d = np.where(inside, depth[np.clip(v, 0, H - 1), np.clip(u, 0, W - 1)], 0.0)
        f = inside & fg[np.clip(v, 0, H - 1), np.clip(u, 0, W - 1)]
        confirmed = front & f & (np.abs(d - z) < CONFIRM_M)
        over_bg = front & (~inside | (~f & (d > z + CONFIRM_M)))
        conf += confirmed.sum(1)
        free += over_bg.sum(1)
        front_n += front.sum(1)
    return np.where(front_n >= 20, (conf - free) / np.maximum(front_n, 1), -1.0)


def chain_hypotheses(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    intrinsics: CameraIntrinsics,
    q_ref: np.ndarray,
    n_keep: int = 4,
    min_apart_deg: float = 20.0,
) -> list[np.ndarray]:
    """The best ``n_keep`` grid postures around q_ref (pelvis, hip adduction and rotation,
    ankle held; hip and knee flexion from the grid), at least ``min_apart_deg`` apart in
    hip or knee flexion, best first. Empty without a depth image."""
    if frame.depth_m is None or frame.foreground is None:
        return []
    hip, knee = np.meshgrid(np.radians(HIP_FLEXION_DEG), np.radians(KNEE_FLEXION_DEG))
    q = np.tile(np.asarray(q_ref, float), (hip.size, 1))
    q[:, 6] = hip.ravel()
    q[:, 9] = knee.ravel()
    score = score_postures(model, index, frame, intrinsics, q)
    kept: list[int] = []
    apart = np.radians(min_apart_deg)
    for j in np.argsort(-score):
        if score[j] <= -1.0 or len(kept) == n_keep:
            break
        if all(abs(q[j, 6] - q[i, 6]) >= apart or abs(q[j, 9] - q[i, 9]) >= apart for i in kept):
            kept.append(int(j))
    return [q[j].copy() for j in kept]
