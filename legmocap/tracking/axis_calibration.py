"""Functional knee axis: the hinge axis that best explains a tracked trial's depth data.

The model's knee axis and the thigh's anatomical mediolateral axis both come from the
epicondyles marked on the scan (``models.build``), and a palpating person's placement
error of a few millimetres over the 80-100 mm between them turns that line by 2-4 deg;
the part of the error about the thigh's long axis goes straight into the hip rotation
angle (simulated realistic medium body, seed 0: -1.9 deg of its -2.0 to -2.7 deg placement
floor). A trial that flexes the knee shows where the hinge really is: functional axis
calibration (the mean helical / optimal hinge axis of gait labs; Besier et al. 2003,
Ehrig et al. 2007) estimates it from the tracked motion.

Here it is a bundle adjustment over frames of one tracked trial spread over its knee
range: the axis (two coordinates in the plane normal to the placed axis) and every
frame's 11 coordinates are fitted jointly to the frames' depth data with the tracker's
own terms (data-to-model, visibility, joint limits; ``terms.py``); each frame's
coordinates are eliminated by the Schur complement, so an iteration costs one tracker
evaluation per frame. A weak prior (``prior_weight``) holds the axis near the placed one
where the data say little (a rotation about the axis itself never changes it).
``models.functional_axes.with_knee_axis`` then turns the model's epicondyles and hinge to
the result.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from legmocap.config import TrackConfig
from legmocap.errors import TrackingError
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import perpendicular, unit
from legmocap.models.articulated import KNEE_COORDINATE, N_COORDINATES, ArticulatedModel
from legmocap.tracking.chain import MOVES, apply_increment, chain_state
from legmocap.tracking.closest import config_index
from legmocap.tracking.terms import LEVER_M, FrameData, data_to_model, model_to_data, prior_rows

__all__ = ["KneeAxisCalibration", "calibrate_knee_axis", "select_frames"]

#: the knee range (deg) a trial must cover for its axis to be estimated
MIN_KNEE_RANGE_DEG = 30.0
#: frames of the bundle adjustment, by default
N_FRAMES = 20
#: the axis's pull toward the placed one, relative to the data (per frame, through LEVER_M)
PRIOR_WEIGHT = 0.01
#: bundle-adjustment iterations at most, and the axis step (rad) that ends them
ITERATIONS = 10
CONVERGED_RAD = np.radians(0.01)
#: largest axis step of one iteration (rad)
MAX_STEP_RAD = np.radians(3.0)


@dataclass(frozen=True)
class KneeAxisCalibration:
    """The result of :func:`calibrate_knee_axis`.

    axis_thigh : (3,) unit functional knee axis in the thigh's segment frame (the placed
    axis's sense); placed_axis_thigh : (3,) the model's; turned_deg : the angle between
    them; n_frames : frames used; knee_range_deg : (2,) their knee flexion range;
    rmse_before_m / rmse_after_m : the frames' mean data RMS at the placed axis and at the
    end; sd_deg : (2,) standard deviation of the axis about the two directions normal to it
    (from the Schur complement's inverse, scaled by the residual); iterations : run.
    """

    axis_thigh: np.ndarray
    placed_axis_thigh: np.ndarray
    turned_deg: float
    n_frames: int
    knee_range_deg: np.ndarray
    rmse_before_m: float
    rmse_after_m: float
    sd_deg: np.ndarray
    iterations: int


def select_frames(q: np.ndarray, usable: np.ndarray, n_frames: int = N_FRAMES) -> np.ndarray:
    """Indices of up to n_frames frames spread evenly over the knee flexion range.

    q : (T, 11) tracked coordinates (NaN rows: untracked); usable : (T,) bool frames that
    may be used, or (T, 4) the segments each frame saw (``segment_observed``: a frame is
    used when it saw every one). Raises TrackingError when fewer than 3 frames are usable or
    their knee range is below MIN_KNEE_RANGE_DEG."""
    q = np.asarray(q, float)
    usable = np.asarray(usable, bool)
    if usable.ndim == 2:
        usable = usable.all(axis=1)
    ok = np.flatnonzero(usable & np.all(np.isfinite(q), axis=1))
    if len(ok) < 3:
        raise TrackingError(f"only {len(ok)} tracked frames with the whole leg seen")
    knee = np.degrees(q[ok, KNEE_COORDINATE])
    _check_knee_range(knee, "the trial flexes")
    order = ok[np.argsort(knee, kind="stable")]
    pick = np.linspace(0, len(order) - 1, min(n_frames, len(order))).round().astype(int)
    return np.unique(order[pick])


def calibrate_knee_axis(
    model: ArticulatedModel,
    frames: list[FrameData],
    qs: list[np.ndarray],
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    *,
    prior_weight: float = PRIOR_WEIGHT,
    iterations: int = ITERATIONS,
) -> KneeAxisCalibration:
    """Estimate the knee's hinge axis from frames of a tracked trial (module docstring).

    frames : the frames' data (``terms.frame_data`` of their processed clouds); qs : their
    tracked coordinates (11,) each, the starting point. Raises TrackingError when the
    knee range of the frames is below MIN_KNEE_RANGE_DEG."""
    if len(frames) != len(qs) or len(frames) < 3:
        raise TrackingError("the calibration needs 3 or more frames, each with its q")
    knee = np.degrees([np.asarray(q, float)[KNEE_COORDINATE] for q in qs])
    _check_knee_range(knee, "the frames flex")
    n0 = unit(np.asarray(model.knee_axis_thigh, float))
    basis = _tangent_basis(n0)

    def columns(current, st, q, ab):
        return _knee_columns(current, st, q, _axis_tangents(n0, basis, ab))

    def model_at(ab):
        return _with_axis(model, unit(n0 + basis @ ab))

    prior = prior_weight * LEVER_M**2
    ba = bundle_adjust(model, frames, qs, config, intrinsics, 2, columns, model_at, prior,
                       MAX_STEP_RAD, CONVERGED_RAD, iterations)  # fmt: skip
    axis = unit(n0 + basis @ ba.params)
    cov = ba.covariance(frames, prior)
    return KneeAxisCalibration(
        axis_thigh=axis,
        placed_axis_thigh=n0,
        turned_deg=float(np.degrees(np.arccos(np.clip(axis @ n0, -1.0, 1.0)))),
        n_frames=len(frames),
        knee_range_deg=np.array([knee.min(), knee.max()]),
        rmse_before_m=ba.rms_before_m,
        rmse_after_m=ba.rms_m,
        sd_deg=np.degrees(np.sqrt(np.clip(np.diag(cov), 0.0, None))),
        iterations=ba.iterations,
    )


@dataclass(frozen=True)
class BundleAdjustment:
    """What :func:`bundle_adjust` ends with: params (p,) the model's parameters; qs the
    frames' coordinates; rms_before_m / rms_m the frames' mean data RMS at the start and at
    the end; S (p, p) the parameters' reduced normal matrix (the frames eliminated);
    weight the frames' summed data weight; iterations run."""

    params: np.ndarray
    qs: list
    rms_before_m: float
    rms_m: float
    S: np.ndarray
    weight: float
    iterations: int

    def covariance(self, frames: list[FrameData], prior: float) -> np.ndarray:
        """(p, p) the parameters' covariance: the reduced system's inverse (with the prior
        ``prior`` x weight) scaled by the residual variance per degree of freedom."""
        p = len(self.params)
        with np.errstate(invalid="ignore"):
            dof = max(sum(len(f.points) for f in frames) - len(frames) * N_COORDINATES - p, 1)
            sigma2 = (self.rms_m**2) * self.weight / dof if np.isfinite(self.rms_m) else np.nan
            return np.linalg.pinv(self.S + prior * self.weight * np.eye(p)) * sigma2


def bundle_adjust(
    model: ArticulatedModel,
    frames: list[FrameData],
    qs: list[np.ndarray],
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    n_params: int,
    columns,
    model_at,
    prior: float,
    max_step: float,
    converged: float,
    iterations: int,
) -> BundleAdjustment:
    """Fit p = n_params model parameters and every frame's 11 coordinates jointly to the
    frames' depth with the tracker's terms, by Gauss-Newton with each frame's coordinates
    eliminated (Schur complement), starting at zero parameters and the frames' qs.

    columns(current model, ChainState, q, params) -> (axes (p, 3), centres (p, 3), moved
    (4, p) bool): the parameters' Jacobian columns as rotations about world axes through
    world points (``terms.data_to_model``'s form), and the segments each one moves;
    model_at(params) -> the model with those parameters; prior : the pull of the parameters
    toward zero per unit of the frames' data weight; max_step : the largest parameter step
    of one iteration; converged : the step that ends them."""
    qs = [np.asarray(q, float)[:N_COORDINATES].copy() for q in qs]
    index = config_index(model, config)
    params = np.zeros(n_params)
    current = model
    rms0 = rms = float("nan")
    S = np.eye(n_params)
    weight = 0.0
    it = 0
    n = N_COORDINATES
    for it in range(1, iterations + 1):  # noqa: B007 (reported)
        S = np.zeros((n_params, n_params))
        b = np.zeros(n_params)
        weight = 0.0
        costs = []
        solutions = []
        for frame, q in zip(frames, qs, strict=True):
            st = chain_state(current, q)
            extra = columns(current, st, q, params)
            H, g, scale, cost = _frame_system(st, index, frame, q, config, intrinsics, extra)
            Hqq = H[:n, :n].copy()
            Hqq[np.diag_indices(n)] *= 1.0 + 1e-3
            Hqq[np.diag_indices(n)] += 1e-9 * scale
            Hqa, Haa = H[:n, n:], H[n:, n:]
            X = np.linalg.solve(Hqq, np.column_stack([Hqa, g[:n]]))
            S += Haa - Hqa.T @ X[:, :n_params]
            b += g[n:] - Hqa.T @ X[:, n_params]
            solutions.append(X)
            weight += scale
            costs.append(cost)
        rms = float(np.nanmean(costs))
        if it == 1:
            rms0 = rms
        k = prior * weight
        step = -np.linalg.solve(S + k * np.eye(n_params), b + k * params)
        size = float(np.linalg.norm(step))
        if size > max_step:
            step *= max_step / size
        for i, X in enumerate(solutions):
            qs[i] = apply_increment(qs[i], -(X[:, n_params] + X[:, :n_params] @ step))
        params = params + step
        current = model_at(params)
        if size < converged:
            break
    return BundleAdjustment(params, qs, rms0, rms, S, weight, it)


def _check_knee_range(knee_deg: np.ndarray, subject: str) -> None:
    span = float(np.ptp(knee_deg))
    if span < MIN_KNEE_RANGE_DEG:
        raise TrackingError(
            f"{subject} the knee by {span:.0f} deg; the functional axis needs "
            f"{MIN_KNEE_RANGE_DEG:.0f} deg or more"
        )


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """(3, 2) two unit vectors normal to n and to each other."""
    u = perpendicular(n)
    return np.column_stack([u, np.cross(n, u)])


def _axis_tangents(n0: np.ndarray, basis: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """(2, 3) the derivatives of the axis unit(n0 + basis @ ab) by a and b."""
    v = n0 + basis @ ab
    norm = float(np.linalg.norm(v))
    n = v / norm
    return np.stack([(basis[:, j] - (basis[:, j] @ n) * n) / norm for j in range(2)])


def _with_axis(model: ArticulatedModel, axis: np.ndarray) -> ArticulatedModel:
    return replace(model, knee_axis_thigh=axis)


def _knee_columns(
    model: ArticulatedModel, st, q: np.ndarray, tangents: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The knee axis's two Jacobian columns (:func:`bundle_adjust`'s ``columns``). Turning
    the hinge axis n by t (normal to it) turns the shank and foot about the knee centre
    with the angular velocity sin(theta) t + (1 - cos(theta)) n x t (the thigh frame;
    theta the hinge angle)."""
    Rt, tt = st.poses[1][:3, :3], st.poses[1][:3, 3]
    nk = unit(np.asarray(model.knee_axis_thigh, float))
    theta = -(q[KNEE_COORDINATE] - model.knee_ref_rad)
    centre = Rt @ model.knee_in_thigh_m + tt
    axes = np.stack([Rt @ (np.sin(theta) * t + (1.0 - np.cos(theta)) * np.cross(nk, t))
                     for t in tangents])  # fmt: skip
    moved = np.zeros((4, 2), bool)
    moved[2:4] = True  # the shank and the foot
    return axes, np.stack([centre, centre]), moved


def _frame_system(
    st,
    index,
    frame: FrameData,
    q: np.ndarray,
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    extra: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The normal equations (11 + p, 11 + p), (11 + p,) of one frame (chain state st) in
    its 11 coordinates and the p parameters whose columns ``extra`` gives (axes (p, 3),
    centres (p, 3), moved (4, p)), the frame's data weight and its data RMS (m)."""
    n = N_COORDINATES
    ex_axes, ex_centres, ex_moved = extra
    p = len(ex_axes)
    axes = np.vstack([st.axes, ex_axes])
    centres = np.vstack([st.centres, ex_centres])
    n_seg = len(st.poses)
    moves = np.zeros((n_seg, n + p), bool)
    moves[:, :n] = MOVES[:n_seg, :n]
    moves[:4, n:] = ex_moved
    jacobian = (axes, centres, moves)
    dt = data_to_model(st, index, np.ascontiguousarray(frame.points, float), config, jacobian)
    H, g = dt.H, dt.g
    scale = max(dt.weight_sum, 1.0)
    if config.free_space_weight > 0:
        Hm, gm, n_checked, _, _ = model_to_data(st, index, frame, intrinsics, config, jacobian)
        k = config.free_space_weight * scale / max(n_checked, 1)
        H, g = H + k * Hm, g + k * gm
    A, r, w = prior_rows(q, None, config, scale)
    if len(r):
        Ae = np.zeros((len(r), n + p))
        Ae[:, :n] = A
        H = H + Ae.T @ (Ae * w[:, None])
        g = g + Ae.T @ (w * r)
    dist = dt.distances
    inliers = np.isfinite(dist) & (dist <= config.inlier_distance_m)
    cost = float(np.sqrt(np.mean(dist[inliers] ** 2))) if inliers.any() else float("nan")
    return H, g, scale, cost
