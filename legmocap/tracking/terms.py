"""Residual terms of the articulated fit, each returning rows of a weighted least-squares system.

* data-to-model: every (subsampled) data point to its closest visible model point of the
  segment it is nearest to, point-to-point and point-to-plane, points beyond a segment's
  transition plane ignored for that segment, back-facing model points attract no data;
  each segment's residuals weighted by 1 / its point count (thesis); robust kernel (IRLS;
  the pelvis has its own, redescending, against the hanging arm's points beside it).
* model-to-data (visibility): model points that face the camera and project into the image
  are checked against the observed depth image. A model point in front of the observed
  foreground surface is pushed back along the ray (Ganapathi et al. 2012, free space); a
  model point that projects onto background (observed depth behind it) is pulled in the
  image plane toward the nearest foreground pixel (exact Euclidean nearest, searched per
  point; the 2D registration term of Tagliasacchi et al. 2015).
* priors: constant-velocity temporal prior and soft joint limits on q.

Terms return the normal equations (H (n, n), g (n,)) of their weighted rows in the n = 11
(or 14, with the left thigh) increment coordinates of ``chain.py`` (accumulated by the
compiled kernels of ``kernels.py``); the priors return rows (A, r, w).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from legmocap.config import TrackConfig
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix
from legmocap.tracking.chain import MOVES, ChainState, increment_between
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.kernels import (
    ROBUST_KERNELS,
    correspond_all,
    data_rows,
    visibility_rows,
    visible_samples,
)

__all__ = [
    "JOINT_LIMITS_RAD",
    "FrameData",
    "frame_data",
    "DataTerm",
    "data_to_model",
    "model_to_data",
    "robust_weights",
    "prior_rows",
    "hip_spring_rows",
]

#: soft bounds of q[6:11] (hip flexion, adduction, internal rotation, knee, ankle), radians
JOINT_LIMITS_RAD = np.radians(
    np.array([[-35.0, 140.0], [-45.0, 50.0], [-55.0, 55.0], [-12.0, 165.0], [-55.0, 45.0]])
)
#: soft bounds of the left hip's q[11:14] (about the same axes: adduction mirrored)
LEFT_HIP_LIMITS_RAD = np.radians(np.array([[-35.0, 140.0], [-50.0, 45.0], [-55.0, 55.0]]))
#: lever arm (m) turning rotation coordinates into lengths in the priors
LEVER_M = 0.1
#: the coverage counts of a frame without a depth image (explained, tested per segment) and
#: the unread fractions (none: NaN)
_NO_COVER = (np.zeros(4, np.int64), np.zeros(4, np.int64), np.full(4, np.nan))
#: the silhouette term acts within the foreground's bounding box grown by this (pixels)
SILHOUETTE_MARGIN_PX = 40


@dataclass(frozen=True)
class FrameData:
    """One frame prepared for the solver.

    points : (n, 3) subsampled data points (camera frame); depth_m, foreground : (H, W) or
    None; crop : (r0, r1, c0, c1) the image region of the silhouette term (the foreground's
    bounding box grown by ``SILHOUETTE_MARGIN_PX``; half-open), or None.
    """

    points: np.ndarray
    n_points_total: int
    depth_m: np.ndarray | None
    foreground: np.ndarray | None
    crop: tuple[int, int, int, int] | None


def frame_data(
    cloud, config: TrackConfig, rng: np.random.Generator, max_points: int | None = None
) -> FrameData:
    """Subsample the cloud and find the silhouette term's image region."""
    pts = np.asarray(cloud.points_m, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    n_total = len(pts)
    limit = config.max_data_points if max_points is None else max_points
    if n_total > limit:
        pts = pts[np.sort(rng.choice(n_total, size=limit, replace=False))]
    depth = getattr(cloud, "depth_m", None)
    fg = getattr(cloud, "foreground", None)
    crop = None
    if depth is not None and fg is not None and np.any(fg):
        fg = np.ascontiguousarray(fg, bool)
        rows = np.flatnonzero(fg.any(axis=1))
        cols = np.flatnonzero(fg.any(axis=0))
        m = SILHOUETTE_MARGIN_PX
        crop = (
            int(max(rows[0] - m, 0)),
            int(min(rows[-1] + m + 1, fg.shape[0])),
            int(max(cols[0] - m, 0)),
            int(min(cols[-1] + m + 1, fg.shape[1])),
        )
    return FrameData(pts, n_total, depth, fg, crop)


def robust_weights(r: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """IRLS weights of residual magnitudes r for the robust kernel."""
    a = np.abs(r) / scale
    if kernel == "huber":
        return np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-12))
    if kernel == "cauchy":
        return 1.0 / (1.0 + a * a)
    if kernel == "tukey":
        c = 3.0
        return np.where(a < c, (1 - (a / c) ** 2) ** 2, 0.0)
    return np.ones_like(a)


@dataclass(frozen=True)
class DataTerm:
    """Normal equations of the data-to-model term plus the match statistics."""

    H: np.ndarray  # (n, n)
    g: np.ndarray  # (n,)
    weight_sum: float
    distances: np.ndarray  # (n,) distance of each data point to its match (inf: none)
    segment: np.ndarray  # (n,) segment of the match (-1: none)


def normal_equations(H: np.ndarray) -> np.ndarray:
    """The symmetric matrix from an upper-triangle accumulation (the lower one ignored)."""
    iu = _upper_indices(H.shape[0])
    out = np.empty_like(H)
    out[iu] = H[iu]
    out.T[iu] = H[iu]
    return out


@functools.cache
def _upper_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n)


def correspondences(
    state: ChainState, index: ModelIndex, points: np.ndarray, config: TrackConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per data point: segment (-1 none), model point index (over all segments, in order),
    distance, world model point and normal (camera frame)."""
    if index.packed is not None:
        pk = index.packed
        return correspond_all(
            np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(state.poses),
            pk.points, pk.normals, pk.neighbours, pk.grids, pk.lbs, pk.origins, pk.dims, pk.cells,
            pk.cut_n, pk.cut_o, float(config.max_correspondence_m),
        )  # fmt: skip
    n = len(points)
    best_d = np.full(n, np.inf)
    best_s = np.full(n, -1)
    best_i = np.full(n, -1)
    xm_out = np.zeros((n, 3))
    nw_out = np.zeros((n, 3))
    for k, (si, first) in enumerate(zip(index.segments, index.offsets, strict=True)):
        T = state.poses[k]
        R, t = T[:3, :3], T[:3, 3]
        local = (points - t) @ R
        idx, d = si.nearest(local, config.max_correspondence_m)
        ok = (idx >= 0) & ~si.beyond_cuts(local)
        if not ok.any():
            continue
        safe = np.where(ok, idx, 0)
        xm = si.points[safe] @ R.T + t
        nw = si.normals[safe] @ R.T
        # back-facing model points attract no data (camera at the origin)
        ok &= np.einsum("ij,ij->i", nw, xm) < 0.0
        better = ok & (d < best_d)
        best_d[better] = d[better]
        best_s[better] = k
        best_i[better] = idx[better] + first
        xm_out[better] = xm[better]
        nw_out[better] = nw[better]
    return best_s, best_i, best_d, xm_out, nw_out


def data_to_model(
    state: ChainState,
    index: ModelIndex,
    points: np.ndarray,
    config: TrackConfig,
    jacobian: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> DataTerm:
    """Normal equations of the data-to-model term (see module docstring; compiled:
    ``kernels.data_rows``). jacobian : (axes (n, 3), centres (n, 3), moves (S, >= n)) of
    the unknowns when they are not the chain's coordinates (default: ``state.axes``,
    ``state.centres``, ``MOVES``; ``axis_calibration`` adds the knee axis's two)."""
    axes, centres, moves = jacobian or (state.axes, state.centres, MOVES)
    seg, idx, dist, xm, nw = correspondences(state, index, points, config)
    H, g, wsum, seg, dist = data_rows(
        np.ascontiguousarray(points, dtype=float), seg.astype(np.int64), idx.astype(np.int64),
        np.asarray(dist, float), np.ascontiguousarray(xm), np.ascontiguousarray(nw),
        index.weights, float(config.max_tangential_m), bool(config.weight_by_point_count),
        float(config.left_thigh_weight), *_segment_kernels(config, len(state.poses)),
        float(config.point_to_plane_weight), axes, centres, moves, len(state.poses),
    )  # fmt: skip
    return DataTerm(normal_equations(H), g, float(wsum), dist, seg)


def _segment_kernels(config: TrackConfig, n_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """The data term's robust kernel (indices in ROBUST_KERNELS) and scale (m) per segment,
    each (n_segments,): ``robust_kernel`` / ``robust_scale_m``, the pelvis's own
    ``pelvis_robust_kernel`` / ``pelvis_robust_scale_m`` when set."""
    kernels = np.full(n_segments, ROBUST_KERNELS.index(config.robust_kernel), np.int64)
    scales = np.full(n_segments, float(config.robust_scale_m))
    if config.pelvis_robust_kernel != "same":
        kernels[0] = ROBUST_KERNELS.index(config.pelvis_robust_kernel)
    if config.pelvis_robust_scale_m > 0:
        scales[0] = float(config.pelvis_robust_scale_m)
    return kernels, scales


def model_to_data(
    state: ChainState,
    index: ModelIndex,
    frame: FrameData,
    intrinsics: CameraIntrinsics,
    config: TrackConfig,
    jacobian: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, int, float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Normal equations of the free-space and silhouette rows (unit weights per row; the
    caller scales them; ``jacobian`` as in :func:`data_to_model`). Returns (H, g,
    n_checked, rms_m, (n_explained, n_tested, unread)):
    n_checked model points faced the camera; rms_m is the RMS violation over them; of the
    n_tested (4,) per segment that project onto a reading and are not hidden behind nearer
    foreground, n_explained (4,) lie within ``inlier_distance_m`` of the observed depth (the
    coverage); unread (4,) is the fraction of each segment's camera-facing points in the
    image that project onto pixels without a reading (NaN: none in the image).
    """
    axes, centres, moves = jacobian or (state.axes, state.centres, MOVES)
    nq = len(axes)
    if frame.depth_m is None or frame.foreground is None:
        return np.zeros((nq, nq)), np.zeros(nq), 0, 0.0, _NO_COVER
    sp, sn, sseg, sw = index.samples
    dist = np.asarray(intrinsics.distortion, float)
    n_checked, x, s, pw, u, v, d, fg = visible_samples(
        np.ascontiguousarray(state.poses), sp, sn, sseg, sw, float(intrinsics.fx),
        float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy), dist, frame.depth_m,
        frame.foreground,
    )  # fmt: skip
    if len(x) == 0:
        return np.zeros((nq, nq)), np.zeros(nq), n_checked, 0.0, _NO_COVER
    H, g, sq, explained, tested = visibility_rows(
        x, s, pw, u, v, d, fg, frame.foreground, frame.crop or (0, 0, 0, 0),
        float(intrinsics.fx), float(intrinsics.fy), float(config.free_space_margin_m),
        float(config.inlier_distance_m), ROBUST_KERNELS.index(config.robust_kernel),
        float(config.robust_scale_m), axes, centres, moves, len(state.poses),
    )  # fmt: skip
    rms = float(np.sqrt(sq / max(n_checked, 1)))
    kept = np.bincount(s, minlength=4)[:4]
    with np.errstate(invalid="ignore", divide="ignore"):
        unread = np.bincount(s[d <= 0], minlength=4)[:4] / kept
    return normal_equations(H), g, n_checked, rms, (explained, tested, unread)


def _prior_robust_weights(r: np.ndarray, scale_m: float) -> np.ndarray:
    """(n,) Huber IRLS weights of the temporal prior's residuals r (n,) (metres, rotations
    through the lever arm); 1 for the pelvis orientation, which leans on its prediction by
    design (its data cannot hold it). The constant-velocity prediction misses real
    accelerations by centimetres (the knee in swing, the pelvis at a contact change of
    gait): a quadratic pull then drags the hinge angles off the data (docs/tracking.md)."""
    if scale_m <= 0:
        return np.ones(len(r))
    w = robust_weights(r, "huber", scale_m)
    w[3:6] = 1.0
    return w


def prior_rows(
    q: np.ndarray,
    q_pred: np.ndarray | None,
    config: TrackConfig,
    scale: float,
    q_anchor: np.ndarray | None = None,
    left_inliers: int = 0,
    tilt_ref_rotvec: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Temporal prior (toward q_pred, robust: ``prior_robust_scale_m``), the pelvis-yaw anchor
    (toward q_anchor; fading out as the left thigh's data inliers ``left_inliers`` reach
    ``left_thigh_observes_inliers``), the held pelvis's tilt (about its Z axis) toward the
    pelvis rotation ``tilt_ref_rotvec`` (3,) (``pelvis_hold_tilt_weight``; given only while
    the pelvis is held), the pelvis tilt's soft bound about q_anchor's
    (``pelvis_tilt_range_deg``), soft joint limits and, for a 14-coordinate q whose left thigh has
    no data, the left hip's pull toward the scan pose; weights relative to ``scale``."""
    n = len(q)
    left_hidden = n > 11 and left_inliers < config.min_segment_inliers
    anchor_w = config.pelvis_anchor_weight
    if n > 11 and config.left_thigh_observes_inliers > 0:
        # the left thigh seen in front of or behind the leg observes the yaw (gait)
        anchor_w *= max(0.0, 1.0 - left_inliers / config.left_thigh_observes_inliers)
    lever = np.array([1.0, 1, 1] + [LEVER_M] * (n - 3))
    rows_A, rows_r, rows_w = [], [], []
    Rp = rotvec_to_matrix(q[3:6])
    Rp_t = Rp.T  # rows: the pelvis's own axes (X anterior, Y superior, Z lateral)

    def pelvis_row(axis: int, angle_rad: float, weight: float) -> None:
        # one row on the pelvis rotation about its own axis ``axis`` (0 X, 1 Y, 2 Z)
        A = np.zeros((1, n))
        A[0, 3:6] = LEVER_M * Rp_t[axis]
        rows_A.append(A)
        rows_r.append(np.array([LEVER_M * angle_rad]))
        rows_w.append(np.array([weight * scale]))

    if q_anchor is not None and anchor_w > 0:
        # the pelvis yaw (about its superior Y axis) is not observed from a lateral view:
        # without an anchor it creeps (static trial: 1.2 deg in 2 s)
        pelvis_row(1, float((Rp_t @ increment_between(q_anchor, q)[3:6])[1]), anchor_w)
    if q_anchor is not None and config.pelvis_tilt_range_deg > 0 and config.joint_limit_weight > 0:
        # the lateral pelvis surface is nearly a surface of revolution about the pelvis's
        # lateral axis, the sensor's line of sight: the tilt is barely observed (realistic
        # rotation, small body, seed 3: with the landmark error and the arm over the hip it
        # drifted 27 deg); past this range of the first pose it is held like a joint limit
        tilt = float((Rp_t @ increment_between(q_anchor, q)[3:6])[2])
        limit = np.radians(config.pelvis_tilt_range_deg)
        over = tilt - float(np.clip(tilt, -limit, limit))
        if over != 0.0:
            pelvis_row(2, over, config.joint_limit_weight)
    if tilt_ref_rotvec is not None and config.pelvis_hold_tilt_weight > 0:
        # an unseen pelvis returns to the tilt it had when seen: held at its prediction, a
        # tilt that drifted while the hip was flexed deep (no hold) would stay
        R = Rp @ rotvec_to_matrix(tilt_ref_rotvec).T
        pelvis_row(2, float((Rp_t @ matrix_to_rotvec(R))[2]), config.pelvis_hold_tilt_weight)
    if q_pred is not None and (config.temporal_prior_weight > 0 or config.pelvis_prior_weight > 0):
        e = increment_between(q_pred, q)
        w = np.full(n, config.temporal_prior_weight * scale)
        # the pelvis is the least observed segment in a lateral view (its far side is never
        # seen, most of its near side is cut off at the hip): its orientation leans harder
        # on the prediction
        w[3:6] = max(config.pelvis_prior_weight, config.temporal_prior_weight) * scale
        w[5] = max(config.pelvis_tilt_prior_weight, config.temporal_prior_weight) * scale
        if n > 11:  # the left thigh observes the yaw (the anchor holds it while unseen)
            w[3] = max(config.left_thigh_list_prior_weight, config.temporal_prior_weight) * scale
            w[4] = max(config.left_thigh_yaw_prior_weight, config.temporal_prior_weight) * scale
        A = np.diag(lever)
        r = lever * e
        # pelvis rows about the pelvis's own axes
        A[3:6, 3:6] = LEVER_M * Rp_t
        r[3:6] = LEVER_M * (Rp_t @ e[3:6])
        rows_A.append(A)
        rows_r.append(r)
        rows_w.append(w * _prior_robust_weights(r, config.prior_robust_scale_m))
    if n > 11 and left_hidden and config.left_hip_rest_weight > 0:
        # the left thigh is often hidden behind the leg (standing): unseen, it returns to
        # the scan's standing pose instead of wandering off its data's reach (no pull while
        # it has data: gait swings it by +-25 deg)
        A = np.zeros((3, n))
        A[np.arange(3), np.arange(11, 14)] = LEVER_M
        rows_A.append(A)
        rows_r.append(LEVER_M * q[11:14])
        rows_w.append(np.full(3, config.left_hip_rest_weight * scale))
    if config.joint_limit_weight > 0:
        limits = JOINT_LIMITS_RAD if n == 11 else np.vstack([JOINT_LIMITS_RAD, LEFT_HIP_LIMITS_RAD])
        lo, hi = limits[:, 0], limits[:, 1]
        qj = q[6:n]
        over = np.where(qj > hi, qj - hi, np.where(qj < lo, qj - lo, 0.0))
        hit = np.flatnonzero(over)
        if len(hit):
            A = np.zeros((len(hit), n))
            A[np.arange(len(hit)), 6 + hit] = LEVER_M
            rows_A.append(A)
            rows_r.append(LEVER_M * over[hit])
            rows_w.append(np.full(len(hit), config.joint_limit_weight * scale))
    if not rows_A:
        return np.zeros((0, n)), np.zeros(0), np.zeros(0)
    return np.concatenate(rows_A), np.concatenate(rows_r), np.concatenate(rows_w)


def hip_spring_rows(q: np.ndarray, hip_in_pelvis_m: np.ndarray, target_m: np.ndarray,
                    weight: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Rows (A (3, n), r (3,), w (3,)) of a spring from the pelvis's hip centre at q (its
    ``hip_in_pelvis_m`` in the camera frame) to ``target_m`` (3,), each row weighing
    ``weight``: d hip / d t = I, d hip / d omega_j = e_j x (R hip_in_pelvis) (the pelvis
    increment of ``chain.py``)."""
    lever = rotvec_to_matrix(q[3:6]) @ hip_in_pelvis_m
    A = np.zeros((3, len(q)))
    A[:, 0:3] = np.eye(3)
    A[:, 3:6] = np.cross(np.eye(3), lever).T  # column j: e_j x lever
    return A, lever + q[0:3] - target_m, np.full(3, weight)
