"""Articulated ICP in reduced coordinates: Gauss-Newton / Levenberg-Marquardt on q.

Each iteration recomputes the closest points at the current pose (ICP), stacks the rows of
``terms.py`` (data-to-model, model-to-data visibility, temporal prior, joint limits), and
takes one damped Gauss-Newton step ``(J^T W J + lambda diag(J^T W J)) delta = -J^T W r`` in
the 11 increment coordinates of ``chain.py``; robust kernels by iteratively reweighted least
squares. Because the unknowns are the chain's own coordinates, the joint constraints hold
exactly at every iterate (Pellegrini et al. 2008; Tagliasacchi et al. 2015).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from legmocap.config import TrackConfig
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.models.articulated import ArticulatedModel
from legmocap.tracking.chain import apply_increment, chain_state, increment_between
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.terms import (
    LEVER_M,
    FrameData,
    data_to_model,
    hip_spring_rows,
    model_to_data,
    prior_rows,
)

__all__ = ["FitStats", "SolveResult", "fit_stats", "solve_lm", "with_coverage"]

#: consecutive steps undoing the previous one that stop a fit (a two-state cycle)
CYCLE_REVERSALS = 2
#: the coarse iterations (``coarse_data_points``) hand over to every point once the update
#: is below this many convergence steps
COARSE_HANDOVER = 3.0
#: bound of one step: 5 cm of translation, 0.2 rad of rotation
_STEP_LIMIT = np.array([0.05] * 3 + [0.2] * 11)


#: fewest tested model points that make a coverage (of the frame, of a segment)
MIN_TESTED = 20


@dataclass(frozen=True)
class FitStats:
    """Quality of a fit.

    rmse_m : RMS distance of the data inliers (matched within ``inlier_distance_m``);
    inlier_ratio : the coverage, the fraction of the model points that should be seen
    (camera-facing, not hidden behind nearer foreground) which the observed depth confirms
    within ``inlier_distance_m`` (the fraction of data inliers when there is no depth
    image); this stays meaningful when the cloud holds more than the leg (trunk, other leg).
    segment_rmse_m, segment_inliers : per segment; free_space_rms_m : RMS visibility
    violation of the model points; segment_coverage : (4,) the coverage per segment (NaN
    where fewer than MIN_TESTED of its model points could be tested); segment_tested : (4,)
    how many of each segment's model points could be tested (-1: no depth image);
    segment_unread : (4,) the fraction of each segment's camera-facing model points in the
    image that project onto pixels without a reading (NaN: none, or no depth image).
    """

    rmse_m: float
    inlier_ratio: float
    segment_rmse_m: np.ndarray
    segment_inliers: np.ndarray
    free_space_rms_m: float = 0.0
    segment_coverage: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    left_inliers: int = 0  # data inliers of the left thigh (a 14-coordinate fit)
    segment_tested: np.ndarray = field(default_factory=lambda: np.full(4, -1))
    segment_unread: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))

    @property
    def segment_unobserved(self) -> np.ndarray:
        """(4,) bool: the depth image could test fewer than MIN_TESTED of the segment's
        camera-facing model points (no reading where it projects, or hidden behind nearer
        foreground), so its data count says nothing about the fit."""
        t = np.asarray(self.segment_tested)
        return (t >= 0) & (t < MIN_TESTED)

    @property
    def score(self) -> float:
        """Lower is better: RMS residual inflated by the unexplained data (for hypotheses)."""
        return (self.rmse_m + 0.5 * self.free_space_rms_m) / max(self.inlier_ratio, 1e-3) ** 2


@dataclass(frozen=True)
class SolveResult:
    q: np.ndarray
    converged: bool
    iterations: int
    stats: FitStats


def with_coverage(stats: FitStats, cover: tuple, free_space_rms_m: float) -> FitStats:
    """The stats with the model-side coverage of ``model_to_data`` (``cover``: explained,
    tested, unread per segment, (4,) each): the frame's (when at least MIN_TESTED points were
    tested; else the data-side inlier ratio stays) and each segment's."""
    explained, tested, unread = cover
    explained, tested = np.asarray(explained), np.asarray(tested)
    total = int(tested.sum())
    coverage = int(explained.sum()) / total if total >= MIN_TESTED else stats.inlier_ratio
    with np.errstate(invalid="ignore", divide="ignore"):
        per_segment = np.where(tested >= MIN_TESTED, explained / np.maximum(tested, 1), np.nan)
    return FitStats(stats.rmse_m, coverage, stats.segment_rmse_m, stats.segment_inliers,
                    free_space_rms_m, per_segment, stats.left_inliers,
                    tested.astype(int), np.asarray(unread, float))  # fmt: skip


def fit_stats(
    distances: np.ndarray, segment: np.ndarray, n_points: int, inlier_m: float
) -> FitStats:
    """Statistics of the data-to-model matches of the leg (inliers: matched within inlier_m;
    the left thigh's matches, segment 4, are not the leg's fit)."""
    close = distances <= inlier_m  # (inf: no match)
    s = np.asarray(segment)[close]
    d2 = np.asarray(distances)[close] ** 2
    leg = (s >= 0) & (s < 4)
    n_in = int(np.count_nonzero(leg))
    rmse = float(np.sqrt(np.mean(d2[leg]))) if n_in else float("inf")
    seg_n = np.bincount(s[leg], minlength=4)[:4].astype(int)
    sums = np.bincount(s[leg], weights=d2[leg], minlength=4)[:4]
    with np.errstate(invalid="ignore", divide="ignore"):
        seg_rmse = np.where(seg_n > 0, np.sqrt(sums / np.maximum(seg_n, 1)), np.nan)
    left = int(np.count_nonzero(s == 4))
    return FitStats(rmse, n_in / max(n_points, 1), seg_rmse, seg_n, left_inliers=left)


def solve_lm(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    q0: np.ndarray,
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    q_pred: np.ndarray | None = None,
    *,
    free: np.ndarray | None = None,
    max_iterations: int | None = None,
    use_model_to_data: bool = True,
    pose_prior: tuple[np.ndarray, np.ndarray] | None = None,
    q_anchor: np.ndarray | None = None,
    tilt_ref_rotvec: np.ndarray | None = None,
    hip_spring: tuple[np.ndarray, float] | None = None,
) -> SolveResult:
    """Fit q to one frame starting from q0.

    q0 : (11,) or (14,); when the index holds the left thigh (a fifth segment) the fit is in
    14 coordinates (``chain.ChainState``), an (11,) q0 or q_pred then taking the left hip's
    from q_pred, else the scan pose (0). free : (11,) or (14,) bool coordinates that may
    move (default all; the left hip follows the hip's free[6]); q_pred : the temporal
    prior's prediction (None: no prior); pose_prior : (q_ref (11,), weights (11,)) a pull of
    single coordinates toward q_ref (weights relative to the data term, rotations through
    the priors' lever arm); q_anchor : the trial's first pose, anchor of the pelvis yaw
    (``pelvis_anchor_weight``); tilt_ref_rotvec : (3,) the pelvis rotation whose tilt a held
    pelvis returns to (``pelvis_hold_tilt_weight``; None: no pull); hip_spring : (target (3,),
    weight) a spring from the pelvis's hip centre to a camera-frame point (weight relative
    to the data term; ``pelvis_tilt.refit_pelvis_tilt``). Returns the fit and its
    statistics at the last evaluation.
    """
    n = 14 if len(index.segments) > 4 else 11
    left0 = np.zeros(3)
    if q_pred is not None and len(q_pred) == 14:
        left0 = np.asarray(q_pred, float)[11:14]
    q = _sized(q0, n, left0)
    q_pred = None if q_pred is None else _sized(q_pred, n, q[11:14] if n == 14 else None)
    free = np.ones(n, bool) if free is None else np.asarray(free, bool)
    if len(free) < n:
        free = np.r_[free, np.full(n - len(free), free[6])]
    if n == 14 and not config.left_hip_rotation:
        free[13] = False
    iters = config.max_iterations if max_iterations is None else max_iterations
    converged = False
    lam = config.lm_damping
    stats = None
    it = 0
    prev, reversals = None, 0
    left_out = n == 14  # until its first matches are counted
    # coarse to fine: the first iterations on every k-th data point (the points are in image
    # order, so a stride is an even subsample), the last ones on all of them
    stride = len(frame.points) // config.coarse_data_points if config.coarse_data_points else 1
    coarse = stride >= 2
    for it in range(1, iters + 1):  # noqa: B007 (reported as iterations)
        if coarse and it > iters - 2:
            coarse = False
        points = frame.points[::stride] if coarse else frame.points
        state = chain_state(model, q)
        fit_index = index.without_left_thigh if left_out else index
        dt = data_to_model(state, fit_index, points, config)
        stats = fit_stats(dt.distances, dt.segment, len(points), config.inlier_distance_m)
        # a left thigh without data of its own has no say in the fit (its stray matches and
        # its silhouette turned the pelvis: realistic gait, small body, 17 deg of tilt); it
        # re-enters once its (still counted) matches make min_segment_inliers
        left_out = n == 14 and stats.left_inliers < config.min_segment_inliers
        scale = max(dt.weight_sum, 1.0)
        H, g = dt.H.copy(), dt.g.copy()
        Hm, gm, n_checked, rms, cover = model_to_data(state, fit_index, frame, intrinsics, config)
        if use_model_to_data and config.free_space_weight > 0:
            k = config.free_space_weight * scale / max(n_checked, 1)
            H += k * Hm
            g += k * gm
        stats = with_coverage(stats, cover, rms)
        Ap, rp, wp = prior_rows(q, q_pred, config, scale, q_anchor, stats.left_inliers,
                                tilt_ref_rotvec)  # fmt: skip
        if len(rp):
            H += Ap.T @ (Ap * wp[:, None])
            g += Ap.T @ (wp * rp)
        if hip_spring is not None:
            As, rs, ws = hip_spring_rows(q, model.hip_in_pelvis_m, hip_spring[0],
                                         scale * hip_spring[1])  # fmt: skip
            H += As.T @ (As * ws[:, None])
            g += As.T @ (ws * rs)
        if pose_prior is not None:
            q_ref, w_ref = pose_prior
            e = increment_between(q_ref[:11], q[:11])
            lev2 = np.r_[np.ones(3), np.full(8, LEVER_M**2)]
            H[np.diag_indices(11)] += scale * w_ref * lev2
            g[:11] += scale * w_ref * lev2 * e[:11]
        H = H[np.ix_(free, free)]
        g = g[free]
        if not np.any(H):
            break
        H[np.diag_indices_from(H)] += lam * np.diag(H) + 1e-9 * scale
        try:
            step = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        delta = np.zeros(n)
        delta[free] = step
        over = np.max(np.abs(delta) / _STEP_LIMIT[:n])
        if over > 1.0:
            delta /= over
        undoes = prev is not None and np.linalg.norm(delta + prev) < 0.2 * np.linalg.norm(delta)
        reversals = reversals + 1 if undoes else 0
        if it >= 4 and reversals >= CYCLE_REVERSALS:
            # the step undoes the last one: a two-state cycle (correspondences or silhouette
            # pixels flipping between the states) that more iterations only repeat
            break
        prev = delta
        q = apply_increment(q, delta)
        # converged when the leg's step is small (the left thigh, an aid, may still creep)
        size = max(np.abs(delta[:3]).max(), 0.1 * np.abs(delta[3:11]).max())
        if coarse and size < COARSE_HANDOVER * config.convergence_step:
            coarse, prev, reversals = False, None, 0  # near: on to every point
        elif size < config.convergence_step and not coarse:
            converged = True
            break
    if stats is None:
        stats = FitStats(float("inf"), 0.0, np.full(4, np.nan), np.zeros(4, int))
    return SolveResult(q=q, converged=converged, iterations=it, stats=stats)


def _sized(q: np.ndarray, n: int, left: np.ndarray | None) -> np.ndarray:
    """q as n coordinates: the leg's 11, or those and the left hip's three (``left`` when
    q has only the leg's)."""
    q = np.array(q, float)
    if len(q) == n:
        return q
    if len(q) > n:
        return q[:n]
    return np.r_[q, np.zeros(3) if left is None else left]
