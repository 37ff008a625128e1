"""Frame-by-frame tracking: prediction, articulated fit, failure detection and recovery.

``Tracker.step(cloud)`` fits one ProcessedCloud and returns a :class:`FrameFit`:

* the first frame (or an optional initial q) is found by global registration
  (``initialise.py``);
* later frames start from a constant-velocity prediction of the last good frames, which is
  also the temporal prior of the fit;
* after each fit of the default solver that is as tight as the recent good frames, the
  pelvis's tilt is fitted again on the pelvis's own data, the leg held in place
  (``pelvis_tilt.py``, ``pelvis_tilt_refit``);
* a fit whose inlier ratio falls below ``min_inlier_ratio``, whose RMS residual exceeds
  ``max_rmse_m``, whose thigh, shank or foot has fewer than ``min_segment_inliers`` data
  inliers or an RMS above ``max_segment_rmse_m`` (or above twice its median over the recent
  tracked frames plus 1 mm: a smeared swing fitted loosely), whose thigh or shank lies
  mostly on pixels without a reading (``max_limb_unread_fraction``), whose pelvis moved
  faster than ``max_pelvis_speed_m_s`` (turned faster than ``max_pelvis_turn_speed_deg_s``;
  the hip rotation than ``max_hip_rotation_speed_deg_s``) or points down has collapsed: it
  is searched again,
  by the articulated grid search around the prediction (``chain_search.py``), then
  perturbations of the last good pose, then the global registration (at once after
  ``reinit_after_failures`` consecutive failures); a recovered fit must also be about as
  tight as the trial's recent good frames, and one of the global registration must give
  the pelvis ``min_segment_inliers``;
  a frame that still fails is marked ``failed`` with q NaN, never kept; after a first fit
  that failed with its thigh or shank on pixels without a reading (a smeared limb) the
  global registration is not tried (seconds; no pose far from the prediction shows it);
* a foot the depth image did not see (``max_foot_unread_fraction``: blurred by a fast
  swing; up to ``max_tight_foot_unread_fraction`` when what is left fits tightly) fails
  nothing: the frame is tracked and ``FrameFit.segment_observed[3]`` says that
  its ankle was not measured;
* a frame that still fails with its shank on pixels without a reading is fitted again
  without the shank and foot (``fit_thigh_without_shank``): tracked with the hip flexion
  and adduction measured, ``segment_observed[2:]`` False (the hip rotation, knee and ankle
  not measured: the hip rotation held at its prediction, the knee placed by the blurred
  shank's silhouette, ``silhouette.py``, the ankle held at its last measured value);
* an empty cloud is ``no_data`` (q NaN) and does not move the prediction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from legmocap.config import TrackConfig
from legmocap.errors import TrackingError
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix
from legmocap.models.articulated import (
    ANKLE_COORDINATE,
    HIP_ROTATION_COORDINATE,
    KNEE_COORDINATE,
    N_COORDINATES,
    SEGMENTS,
    ArticulatedModel,
)
from legmocap.tracking.chain import apply_increment, chain_state, increment_between
from legmocap.tracking.chain_search import chain_hypotheses
from legmocap.tracking.closest import config_index, without_segments
from legmocap.tracking.initialise import best_of, initialise, local_hypotheses, scan_pose_prior
from legmocap.tracking.lm import FitStats, SolveResult, solve_lm
from legmocap.tracking.pelvis_tilt import refit_pelvis_tilt
from legmocap.tracking.silhouette import hinge_from_silhouette
from legmocap.tracking.terms import JOINT_LIMITS_RAD, correspondences, frame_data
from legmocap.tracking.tissue import surface_offset_m, tissue_profile, with_surface_offset

__all__ = ["FrameFit", "Tracker", "STATUSES"]

log = logging.getLogger(__name__)

STATUSES = ("tracked", "reinitialised", "failed", "no_data")
#: fewest data points a frame needs to be fitted at all
MIN_POINTS = 50
#: longest gap (s) over which the constant-velocity prediction is extrapolated
MAX_PREDICTION_GAP_S = 0.25
#: pelvis displacement allowed on top of max_pelvis_speed_m_s x the time since the last good
PELVIS_SLACK_M = 0.05
#: hip rotation change (deg) allowed on top of max_hip_rotation_speed_deg_s x the time since
#: the last good frame
HIP_ROTATION_SLACK_DEG = 10.0
#: pelvis turn (deg) allowed on top of max_pelvis_turn_speed_deg_s x the time since the last
#: good frame
PELVIS_TURN_SLACK_DEG = 5.0
#: ankle change (deg) allowed on top of max_ankle_speed_deg_s x the time since the last
#: frame whose ankle was measured
ANKLE_SLACK_DEG = 10.0
#: a recovered fit must be as tight as the recent good frames (their median over the last
#: QUALITY_FRAMES, once there are QUALITY_MIN): RMS <= RMSE_FACTOR x theirs + RMSE_SLACK_M,
#: coverage >= theirs - COVERAGE_DROP
QUALITY_FRAMES = 15
QUALITY_MIN = 5
RMSE_FACTOR = 1.5
RMSE_SLACK_M = 0.0005
COVERAGE_DROP = 0.25
#: a thigh with fewer data inliers than this share of its median over the recent tracked
#: frames fails the frame (realistic kick, medium body, seed 3: after a dropped frame a fit
#: with 12 thigh inliers, against 300-500, had the thigh 77 deg off and was kept)
THIGH_INLIER_DROP = 0.1
#: every fit (not only recovered ones): each leg segment's RMS at most SEGMENT_RMSE_FACTOR x
#: its median over the recent tracked frames plus SEGMENT_RMSE_SLACK_M (realistic gait at
#: 15 Hz: a swing frame with the shank at 6.9 mm against 2.3-2.9 was kept 50 mm wrong)
SEGMENT_RMSE_FACTOR = 2.0
SEGMENT_RMSE_SLACK_M = 0.001
#: a foot between max_foot_unread_fraction and max_tight_foot_unread_fraction unread is seen
#: when its fit is this tight: RMS (m) at most, coverage at least (realistic gait and kick at
#: 15 Hz, 14 trials: 21 such frames, ankle RMS 2.5 deg, none above 5; docs/tracking.md)
TIGHT_FOOT_RMSE_M = 0.005
TIGHT_FOOT_COVERAGE = 0.7
#: good frames with the pelvis seen whose median pelvis rotation a held pelvis's tilt
#: returns to (10 s at 30 Hz)
TILT_FRAMES = 300
#: the thigh's and the shank's entries of the per-segment statistics
THIGH, SHANK = slice(1, 2), slice(2, 3)


@dataclass(frozen=True)
class FrameFit:
    """The fit of one frame.

    q : (11,) coordinates (NaN unless tracked or reinitialised); status : one of STATUSES;
    rmse_m, inlier_ratio : data-to-model fit; segment_rmse_m : (4,); segment_inliers : (4,)
    int; time_s : the frame's time; segment_coverage : (4,) each segment's model-side
    coverage (NaN: too few of its points could be tested); segment_observed : (4,) bool,
    False for a segment the depth image did not see (``Tracker._observed``: the pelvis often
    in a lateral view; a foot blurred by a fast swing, whose ankle is then not measured).
    """

    q: np.ndarray
    status: str
    converged: bool
    iterations: int
    rmse_m: float
    inlier_ratio: float
    segment_rmse_m: np.ndarray
    segment_inliers: np.ndarray
    time_s: float
    segment_coverage: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    segment_observed: np.ndarray = field(default_factory=lambda: np.ones(4, bool))

    @property
    def tracked(self) -> bool:
        return self.status in ("tracked", "reinitialised")


def _column_nanmedian(rows) -> np.ndarray:
    """np.nanmedian(rows, axis=0) of a few short rows, without its masked-array path for
    small inputs (0.6 ms a call, two calls a frame); NaN where a column has no number."""
    a = np.asarray(rows, float)
    out = np.full(a.shape[1], np.nan)
    for j in range(a.shape[1]):
        col = a[:, j][np.isfinite(a[:, j])]
        if len(col):
            out[j] = np.median(col)
    return out


class Tracker:
    """Articulated ICP tracker of one trial (see module docstring).

    Parameters
    ----------
    model : the subject's ArticulatedModel; config : TrackConfig; intrinsics : the depth
    camera (to project model points for the visibility terms); initial_q : (11,) optional
    first pose (tried first, kept when it fits); floor_plane : (4,) ``[n, d]`` with n up in
    the camera frame (``FrameProcessor.floor_plane``), optional: it tells the first-frame
    search which way is up (without it the search is wider and slower).
    """

    def __init__(
        self,
        model: ArticulatedModel,
        config: TrackConfig,
        intrinsics: CameraIntrinsics,
        initial_q: np.ndarray | None = None,
        *,
        floor_plane: np.ndarray | None = None,
    ) -> None:
        if len(model.segments) != 4:
            raise TrackingError(
                f"model {model.subject_id!r}: expected 4 segments, got {len(model.segments)}"
            )
        if initial_q is not None:
            initial_q = np.asarray(initial_q, float)
            if initial_q.shape != (N_COORDINATES,) or not np.all(np.isfinite(initial_q)):
                raise TrackingError(f"initial pose must be {N_COORDINATES} finite numbers")
        self.config = config
        self.intrinsics = intrinsics
        self.initial_q = initial_q
        self.up = None
        if floor_plane is not None and np.all(np.isfinite(floor_plane)):
            n = np.asarray(floor_plane, float)[:3]
            if np.linalg.norm(n) > 0:
                self.up = n / np.linalg.norm(n)
        self._use_model(model)  # self.model, self.index
        self._rng = np.random.default_rng(0)
        self._good: list[tuple[float, np.ndarray]] = []  # (time_s, q) of recent good frames
        self._anchor: np.ndarray | None = None  # q of the trial's first good frame
        self._recent: list[FitStats] = []  # stats of the last QUALITY_FRAMES tracked fits
        self._failures = 0
        #: the last good fit saw (almost) no pelvis, with the thigh not flexed in front of it
        self._hold_pelvis = False
        #: pelvis rotations (camera rotvecs) of the last TILT_FRAMES good frames whose pelvis
        #: was seen with the hip flexed at most pelvis_hold_max_hip_flexion_deg; their median
        #: is the tilt a held pelvis returns to (``_tilt_ref``)
        self._seen_pelvis: list[np.ndarray] = []
        self._tilt_ref: np.ndarray | None = None
        #: (time_s, ankle rad) of the last frame whose ankle was measured
        self._ankle_ref: tuple[float, float] | None = None
        self._initialised = False
        self._now = 0.0
        #: the index without the shank and foot (``_fit_without_shank``), built when needed
        self._thigh_index = None
        #: the last tracked frame was fitted without its shank (lost in a swing's blur)
        self._shank_lost = False
        #: segment -> offset (m) of its surface along its normals, set by the first good
        #: frame (``tissue_offset_segments``; ``tracking/tissue.py``)
        self.tissue_offsets_m: dict[str, float] = {}

    # -- checkpoints (``pipeline.track`` resumes an interrupted run) ---------------------
    def get_state(self) -> dict:
        """The mutable state (picklable) of the trial so far: what the constructor does not
        rebuild from (model, config, intrinsics, initial_q). The model's soft-tissue offsets
        are in it; the adapted model and its indexes are rebuilt from them."""
        rebuilt = {"model", "config", "intrinsics", "index", "initial_q", "_thigh_index"}
        return {k: v for k, v in vars(self).items() if k not in rebuilt}

    def set_state(self, state: dict) -> None:
        """Put back a :meth:`get_state` on a freshly constructed tracker."""
        vars(self).update(state)
        offsets = {k: v for k, v in self.tissue_offsets_m.items() if v}
        if offsets:
            self._use_model(with_surface_offset(self.model, offsets))

    def _use_model(self, model: ArticulatedModel) -> None:
        """Track with ``model`` from now on (its indexes rebuilt)."""
        cfg = self.config
        self.model = model
        self.index = config_index(model, cfg, left_thigh=cfg.left_thigh and cfg.solver == "lm")
        self._thigh_index = None

    def _adapt_tissue(self, frame, res: SolveResult) -> SolveResult:
        """Move the configured segments' surfaces to the trial's soft tissue as the first
        good fit measures it (``tissue.surface_offset_m``), then fit the frame again."""
        cfg = self.config
        names = [n.strip() for n in cfg.tissue_offset_segments.split(",") if n.strip()]
        state = chain_state(self.model, res.q)
        seg, _, dist, xm, nw = correspondences(state, self.index, frame.points, cfg)
        offsets = {}
        for name in names:
            k = SEGMENTS.index(name)
            T = state.poses[k]
            share = tissue_profile(self.model, name, (xm - T[:3, 3]) @ T[:3, :3])
            off, _ = surface_offset_m(frame.points, seg, dist, xm, nw, k, cfg, share)
            if np.isfinite(off) and abs(off) >= cfg.tissue_offset_min_m:
                offsets[name] = float(
                    np.clip(off, -cfg.tissue_offset_max_m, cfg.tissue_offset_max_m)
                )
        self.tissue_offsets_m = offsets or {n: 0.0 for n in names}
        if not offsets:
            return res
        log.info("soft tissue: %s", ", ".join(f"{n} {1e3 * v:+.1f} mm" for n, v in offsets.items()))
        self._use_model(with_surface_offset(self.model, offsets))
        # the first frame's last step again (initialise: the scan pose's weak pull on the hip
        # adduction and rotation, which the pelvis yaw trades against)
        again = solve_lm(self.model, self.index, frame, res.q, cfg, self.intrinsics,
                         max_iterations=max(cfg.max_iterations, 30),
                         pose_prior=scan_pose_prior(self.model, cfg))  # fmt: skip
        return again if self._ok(again) else res

    # -- prediction -------------------------------------------------------------------
    def predict(self, time_s: float) -> tuple[np.ndarray | None, bool]:
        """(predicted q or None, whether it may serve as the temporal prior)."""
        if not self._good:
            return None, False
        t1, q1 = self._good[-1]
        if len(self._good) >= 2:
            t0, q0 = self._good[-2]
            gap = time_s - t1
            if 0 < gap <= MAX_PREDICTION_GAP_S and t1 - t0 > 0 and t1 - t0 <= MAX_PREDICTION_GAP_S:
                v = increment_between(q0, q1) * (gap / (t1 - t0))
                v[3:6] *= self.config.pelvis_velocity_factor
                return apply_increment(q1, v), True
        return q1.copy(), time_s - t1 <= MAX_PREDICTION_GAP_S

    def _ok(self, res: SolveResult, strict: bool = False, pelvis_count: bool = False) -> bool:
        """Whether a fit is good.

        ``strict`` (a fit found by recovery, re-entering after a failure) also requires a fit
        as tight as this trial's recent good frames (:meth:`_like_recent`): the wider
        search finds postures that explain part of the data loosely, e.g. the leg model
        hanging onto the standing leg while the kicking leg is up (realistic kick: RMS 5.3 mm,
        coverage 0.59 against 2.7 mm and 0.85 on the good frames around it). ``pelvis_count``
        (a fit of the global registration) also requires the pelvis to have
        ``min_segment_inliers`` data inliers: the global search can fit the leg model tightly
        onto the other leg with the pelvis in mid-air, which then tracks smoothly for many
        frames. Fits of the grid search and the perturbations start from the predicted
        pelvis and keep its temporal prior, so they are not held to the count (the pelvis
        shows no points at all behind a thigh flexed by 60 deg)."""
        s = res.stats
        if pelvis_count and int(s.segment_inliers[0]) < self.config.min_segment_inliers:
            return False
        if strict and not self._like_recent(s):
            return False
        foot_seen = self._foot_seen(s, res.q)
        if not self._segments_like_recent(s, foot_seen):
            return False
        return bool(
            np.all(np.isfinite(res.q))
            and s.inlier_ratio >= self.config.min_inlier_ratio
            and s.rmse_m <= self.config.max_rmse_m
            and self._segments_ok(s, foot_seen)
            and self._plausible(res.q)
            and self._upright(res.q)
        )

    def _like_recent(self, s) -> bool:
        """A fit about as tight as the median of the last good frames (once there are
        QUALITY_MIN of them): RMS at most RMSE_FACTOR x theirs plus RMSE_SLACK_M, coverage at
        least theirs minus COVERAGE_DROP."""
        if len(self._recent) < QUALITY_MIN:
            return True
        rmse = np.median([f.rmse_m for f in self._recent])
        cover = np.median([f.inlier_ratio for f in self._recent])
        return bool(
            s.rmse_m <= RMSE_FACTOR * rmse + RMSE_SLACK_M
            and s.inlier_ratio >= cover - COVERAGE_DROP
        )

    def _segments_like_recent(self, s, foot_seen: bool | None = None) -> bool:
        """Every leg segment with data fits about as tightly as it did on the recent tracked
        frames: RMS at most SEGMENT_RMSE_FACTOR x its median there plus SEGMENT_RMSE_SLACK_M
        (the foot only when ``foot_seen``; None: :meth:`_foot_seen` of the stats)."""
        limit = self._recent_segment_limits()
        if limit is None:
            return True
        if foot_seen is None:
            foot_seen = self._foot_seen(s)
        rms = np.asarray(s.segment_rmse_m, float)[1:]
        checked = np.isfinite(rms) & np.isfinite(limit)
        checked[-1] &= foot_seen  # a foot the image did not see is not judged
        return bool(np.all(rms[checked] <= limit[checked]))

    def _recent_segment_limits(self) -> np.ndarray | None:
        """(3,) the RMS each leg segment (thigh, shank, foot) may have: SEGMENT_RMSE_FACTOR x
        its median over the recent tracked frames plus SEGMENT_RMSE_SLACK_M (NaN: no
        median); None before QUALITY_MIN such frames."""
        if len(self._recent) < QUALITY_MIN:
            return None
        ref = _column_nanmedian([np.asarray(f.segment_rmse_m, float)[1:] for f in self._recent])
        return SEGMENT_RMSE_FACTOR * ref + SEGMENT_RMSE_SLACK_M

    def _segments_ok(self, s, foot_seen: bool | None = None) -> bool:
        """Per-segment fit: every leg segment (thigh, shank, foot) has data of its own, and
        no segment with data fits loosely.

        A leg segment with (almost) no data is not tracked (e.g. the leg model on the other
        leg), nor is a thigh with less than THIGH_INLIER_DROP of its recent inliers. A foot
        the depth image did not see (:meth:`_foot_seen`: blurred by a fast swing, so that
        its pixels have no reading, or behind nearer foreground) is neither counted nor
        judged: the frame's hip and knee are measured, the ankle is not
        (``FrameFit.segment_observed``; the chain and the temporal prior carry the foot).
        A thigh or shank without data fails the frame (held by the prior alone, they
        drifted into the unread pixels and stayed there: kick with motion smear at 30 Hz,
        hip rotation 58 deg off for 14 frames), and so does one with more than
        ``max_limb_unread_fraction`` of its model points on pixels without a reading
        (realistic kick: a shank 91 % unread, fitted 9 deg off, landmarks 53 mm). The pelvis
        is exempt from the count: a lateral view sees 0-25 of its points even when the fit
        is right (realistic flex90 and gait: 0-9 inliers on good frames), and failing those
        frames sent good tracking into recovery. A leg lost onto the trunk
        or the other leg fits loosely everywhere: thigh/shank/foot RMS ~9-12 mm against
        2-7.5 mm when right (realistic kick, flex90, gait), hence ``max_segment_rmse_m``
        on the leg segments (the pelvis's few points are noisier: 8 mm on good gait frames).
        The Complex method (thesis baseline) leaves looser fits (10 mm on noise-free data):
        it is held to ``max_rmse_m`` instead.
        """
        n = np.asarray(s.segment_inliers)[1:]
        if foot_seen is None:
            foot_seen = self._foot_seen(s)
        few = n < self.config.min_segment_inliers
        few[-1] &= foot_seen
        if np.any(few):
            return False
        if len(self._recent) >= QUALITY_MIN:
            usual = float(np.median([f.segment_inliers[1] for f in self._recent]))
            if n[0] < THIGH_INLIER_DROP * usual:
                return False
        if self._limb_unread(s):
            return False
        rms = np.asarray(s.segment_rmse_m, float)[1:]
        limit = self.config.max_segment_rmse_m
        if self.config.solver != "lm":
            limit = max(limit, self.config.max_rmse_m)
        checked = n >= max(self.config.min_segment_inliers, 1)
        checked[-1] &= foot_seen
        return bool(np.all(rms[checked] <= limit))

    def _limb_unread(self, s: FitStats, segments: slice = slice(1, 3)) -> bool:
        """Whether more of the thigh's or the shank's (``segments``) camera-facing model
        points than ``max_limb_unread_fraction`` project onto pixels without a reading (NaN:
        not tested)."""
        unread = np.asarray(s.segment_unread, float)[segments]
        return bool(np.any(unread > self.config.max_limb_unread_fraction))

    def _foot_seen(self, s: FitStats, q: np.ndarray | None = None) -> bool:
        """Whether the depth image saw the foot: it could test MIN_TESTED of its model points
        and at most ``max_foot_unread_fraction`` of them project onto pixels without a
        reading (realistic gait at 15 Hz, four seeds: the ankle 5-38 deg off on frames above
        0.4; below, the medium body's within 4 deg; docs/tracking.md), or up to
        ``max_tight_foot_unread_fraction`` with a tight fit (:meth:`_foot_tight`), and
        (``q`` given) its fit did not turn the ankle faster than ``max_ankle_speed_deg_s``
        (plus ANKLE_SLACK_DEG) since the last frame whose ankle was measured (a foot fitted
        to a few of its points: realistic rotation, small body, seed 2, 30-50 deg off)."""
        unread = float(np.asarray(s.segment_unread, float)[3])
        blurred = unread > self.config.max_foot_unread_fraction  # False when NaN (untested)
        if bool(s.segment_unobserved[3]) or (blurred and not self._foot_tight(s, unread)):
            return False
        return q is None or self._ankle_plausible(q)

    def _foot_tight(self, s: FitStats, unread: float) -> bool:
        """Whether a foot partly blurred (at most ``max_tight_foot_unread_fraction`` of its
        camera-facing model points unread) fits its readable core tightly enough to
        measure the ankle: RMS <= TIGHT_FOOT_RMSE_M and coverage >= TIGHT_FOOT_COVERAGE."""
        rms = float(np.asarray(s.segment_rmse_m, float)[3])
        coverage = float(np.asarray(s.segment_coverage, float)[3])
        return bool(
            unread <= self.config.max_tight_foot_unread_fraction
            and rms <= TIGHT_FOOT_RMSE_M
            and coverage >= TIGHT_FOOT_COVERAGE
        )

    def _ankle_plausible(self, q: np.ndarray) -> bool:
        if self._ankle_ref is None or self.config.max_ankle_speed_deg_s <= 0:
            return True
        t_ref, a_ref = self._ankle_ref
        gap = max(self._now - t_ref, 0.0)
        limit = np.radians(ANKLE_SLACK_DEG + self.config.max_ankle_speed_deg_s * gap)
        return bool(abs(float(q[ANKLE_COORDINATE]) - a_ref) <= limit)

    def _plausible(self, q: np.ndarray) -> bool:
        """False when the pelvis jumped farther than ``max_pelvis_speed_m_s`` allows (plus
        PELVIS_SLACK_M) since the last good frame: the global search of recovery can put
        the leg model on the other leg with a tight fit (realistic kick: 5.6 m/s; good
        frames <= 0.7 m/s); or turned faster than ``max_pelvis_turn_speed_deg_s`` (plus
        PELVIS_TURN_SLACK_DEG; an unseen pelvis turned 23 deg in a recovered fit: realistic
        gait, small body, seed 2, with the knee axis moved 1.7 deg); or when the hip
        rotation turned faster than ``max_hip_rotation_speed_deg_s`` (plus
        HIP_ROTATION_SLACK_DEG): the thigh's nearly circular section lets a recovered fit
        turn it (realistic gait, small body, seed 2: 56 deg in one frame; the simulated
        movements turn it at 124 deg/s at most)."""
        if not self._good or not np.all(np.isfinite(q)):
            return True
        t1, q1 = self._good[-1]
        gap = max(self._now - t1, 0.0)
        allowed = PELVIS_SLACK_M + self.config.max_pelvis_speed_m_s * gap
        turn = np.radians(HIP_ROTATION_SLACK_DEG + self.config.max_hip_rotation_speed_deg_s * gap)
        turned = abs(q[HIP_ROTATION_COORDINATE] - q1[HIP_ROTATION_COORDINATE])
        ok = float(np.linalg.norm(q[:3] - q1[:3])) <= allowed and turned <= turn
        if ok and self.config.max_pelvis_turn_speed_deg_s > 0:
            limit = PELVIS_TURN_SLACK_DEG + self.config.max_pelvis_turn_speed_deg_s * gap
            R = rotvec_to_matrix(q1[3:6]).T @ rotvec_to_matrix(q[3:6])
            ok = float(np.degrees(np.linalg.norm(matrix_to_rotvec(R)))) <= limit
        return bool(ok)

    def _upright(self, q: np.ndarray) -> bool:
        """False when the floor is known and the pelvis Y (superior) axis points down: a
        leg fitted upside down can fit the cloud well by rmse and coverage."""
        if self.up is None or not np.all(np.isfinite(q)):
            return True
        return float(rotvec_to_matrix(q[3:6])[:, 1] @ self.up) > 0.0

    def _solve(self, frame, q0, q_pred) -> SolveResult:
        if self.config.solver == "complex":
            from legmocap.tracking.complex import solve_complex

            return solve_complex(self.model, self.index, frame, q0, self.config, self.intrinsics)
        cfg = self._solver_config()
        res = solve_lm(self.model, self.index, frame, q0, cfg, self.intrinsics, q_pred,
                       q_anchor=self._anchor, tilt_ref_rotvec=self._held_tilt_ref())  # fmt: skip
        # a loose fit (a smeared swing) leaves the pelvis's own data untrusted: realistic kick,
        # medium body, seed 3, its refit turned the tilt 5 deg in a frame fitted at 5.5 mm
        if not cfg.pelvis_tilt_refit or not self._like_recent(res.stats):
            return res
        return refit_pelvis_tilt(self.model, self.index, frame, res, cfg, self.intrinsics,
                                 q_pred, self._anchor, self._held_tilt_ref())  # fmt: skip

    def _update_tilt_ref(self, q: np.ndarray) -> None:
        """After a good frame (``_hold_pelvis`` updated): the median pelvis rotation of the
        recent frames whose pelvis was seen with the hip not flexed deep (the first frame's
        until there is one)."""
        if self._tilt_ref is None:
            self._tilt_ref = q[3:6].copy()
        if self._hold_pelvis or np.degrees(q[6]) > self.config.pelvis_hold_max_hip_flexion_deg:
            return
        self._seen_pelvis = (self._seen_pelvis + [q[3:6].copy()])[-TILT_FRAMES:]
        self._tilt_ref = np.median(np.array(self._seen_pelvis), axis=0)

    def _held_tilt_ref(self) -> np.ndarray | None:
        """The pelvis rotation whose tilt this frame's fits pull a held pelvis toward."""
        return self._tilt_ref if self._hold_pelvis else None

    def _solver_config(self) -> TrackConfig:
        """The configuration of this frame's fit: the pelvis orientation is held harder while
        the pelvis is not seen (``pelvis_hold_inliers``)."""
        cfg = self.config
        if not self._hold_pelvis:
            return cfg
        w = cfg.pelvis_hold_weight
        # the tilt returns to its seen median instead, when pelvis_hold_tilt_weight is on
        tilt = cfg.pelvis_tilt_prior_weight if cfg.pelvis_hold_tilt_weight > 0 else w
        # with the left thigh the yaw stays free (the thigh observes it, or the anchor holds it)
        return replace(cfg, pelvis_prior_weight=max(w, cfg.pelvis_prior_weight),
                       pelvis_tilt_prior_weight=max(tilt, cfg.pelvis_tilt_prior_weight),
                       left_thigh_list_prior_weight=max(w, cfg.left_thigh_list_prior_weight),
                       )  # fmt: skip

    # -- one frame ----------------------------------------------------------------------
    def step(self, cloud) -> FrameFit:
        """Fit one ProcessedCloud (points_m, depth_m, foreground, time_s)."""
        time_s = float(cloud.time_s)
        self._now = time_s
        pts = np.asarray(cloud.points_m, float).reshape(-1, 3)
        if len(pts) < MIN_POINTS:
            return self._empty(time_s, "no_data")
        # the first fit sets the pelvis yaw anchor: it takes the whole cloud
        limit = self.config.init_data_points if not self._good else None
        frame = frame_data(cloud, self.config, self._rng, max_points=limit)
        status = "tracked"
        from_global = False
        without_shank = None
        q_pred = None
        if not self._good:  # first frame, or nothing good yet: global registration
            initial = None if self._initialised else self.initial_q
            res = initialise(self.model, self.index, frame, self.config, self.intrinsics, initial,
                             up=self.up)  # fmt: skip
            self._initialised = True
            if self.config.tissue_offset_segments and not self.tissue_offsets_m and self._ok(res):
                res = self._adapt_tissue(frame, res)
        else:
            q_pred, use_prior = self.predict(time_s)
            res = self._solve(frame, q_pred, q_pred if use_prior else None)
            first_ok = self._ok(res)
            if not first_ok or self._shank_lost:
                # a fit on a limb's smear: the search near the prediction may find the
                # limb's pose that shows, the global registration (seconds) would not.
                # After a frame fitted without its shank the prediction's knee is stale
                # (realistic kick: 70 deg off after two such frames) and a first fit that
                # passes may have turned the pelvis to make up for it: the grid search
                # runs too, and the better of its fits and the first one wins
                first = res
                res, from_global, without_shank = self._recover(frame, q_pred, first, first_ok)
                if not first_ok or res is not first:
                    status = "reinitialised"
        if without_shank is None and not self._ok(
            res, strict=status == "reinitialised", pelvis_count=from_global
        ):
            self._failures += 1
            log.debug("frame at %.3f s failed: rmse %.4f m, inliers %.2f", time_s,
                      res.stats.rmse_m, res.stats.inlier_ratio)  # fmt: skip
            return self._fit(res, "failed", time_s, keep_q=False)
        self._failures = 0
        self._shank_lost = without_shank is not None
        if without_shank is not None:
            res, status = without_shank, "reinitialised"
        seen = self._observed(res.stats, res.q)
        if without_shank is not None:
            seen[2:] = False  # hip rotation, knee and ankle: held or placed, not measured
        elif seen[3]:
            self._ankle_ref = (time_s, float(res.q[ANKLE_COORDINATE]))
        elif (
            q_pred is not None
            and self._foot_seen(res.stats)
            and np.isfinite(q_pred[ANKLE_COORDINATE])
        ):
            # the foot was seen but its fit turned it implausibly: not measured, and the
            # chain carries the predicted ankle, not the fitted one, into the next frames
            q_fixed = res.q.copy()
            q_fixed[ANKLE_COORDINATE] = q_pred[ANKLE_COORDINATE]
            res = replace(res, q=q_fixed)
        if self._good:
            res = SolveResult(
                q=np.concatenate(
                    [res.q[:3], _continuous(res.q[3:6], self._good[-1][1][3:6]), res.q[6:]]
                ),  # fmt: skip
                converged=res.converged,
                iterations=res.iterations,
                stats=res.stats,
            )
        self._good = (self._good + [(time_s, res.q.copy())])[-3:]
        self._hold_pelvis = bool(
            int(res.stats.segment_inliers[0]) < self.config.pelvis_hold_inliers
            and np.degrees(res.q[6]) <= self.config.pelvis_hold_max_hip_flexion_deg
        )
        self._update_tilt_ref(res.q)
        observed = 0 < self.config.left_thigh_observes_inliers <= res.stats.left_inliers
        if self._anchor is None or observed:
            # the yaw anchor: the trial's first pose, or the last whose yaw the left thigh
            # observed (gait: the anchor then holds it only while the legs cross)
            self._anchor = res.q.copy()
        if status == "tracked":
            self._recent = (self._recent + [res.stats])[-QUALITY_FRAMES:]
        return self._fit(res, status, time_s, keep_q=True, observed=seen)

    def _recover(self, frame, q_pred, first: SolveResult, first_ok: bool,
                 ) -> tuple[SolveResult, bool, SolveResult | None]:  # fmt: skip
        """The wider search of a frame whose first fit failed (or follows a frame fitted
        without its shank), cheapest first:

        1. the articulated grid search around the prediction and the last good pose
           (``chain_search.py``: a fast swing), in which a passing first fit competes;
        2. when a fit so far had its shank on unread pixels (or the last frame was fitted
           without it), the fit without the shank (:meth:`_fit_without_shank`): the wider
           searches cannot find a limb the image did not read (realistic kick: 11 local
           fits and a 2.8 s global registration, all failing, came before it);
        3. perturbations of the last good pose (``local_hypotheses``), unless
           ``reinit_after_failures`` frames have failed in a row;
        4. the first fit when it lay on a limb's smear, else the global registration; the
           fit without the shank when that fails and a local fit had the shank unread.

        Returns the fit, whether it came from the global registration, and the fit without
        the shank (None: not needed or none passed; when given, it is the frame's fit)."""
        cfg = self.config
        iters = max(cfg.max_iterations, 20)
        q_last = self._good[-1][1]
        results = []
        starts = []
        for q_ref in [q_pred, q_last]:
            starts += chain_hypotheses(self.model, self.index, frame, self.intrinsics, q_ref,
                                       n_keep=3)  # fmt: skip
        for q in starts:  # the pelvis is held to its prediction (few points of its own)
            results.append(solve_lm(self.model, self.index, frame, q, cfg, self.intrinsics,
                                    q_pred, max_iterations=iters,
                                    q_anchor=self._anchor,
                                    tilt_ref_rotvec=self._held_tilt_ref()))  # fmt: skip
        good = [r for r in results if self._ok(r, strict=True)]
        if first_ok:
            good.append(first)
        if good:
            return best_of(good), False, None
        tried = self._shank_lost or self._any_shank_unread([first, *results])
        if tried:
            without_shank = self._fit_without_shank(frame, q_pred)
            if without_shank is not None:
                return first, False, without_shank
        results = []
        if self._failures < cfg.reinit_after_failures:
            for q in local_hypotheses(q_last, q_pred, frame.points, self.model):
                results.append(solve_lm(self.model, self.index, frame, q, cfg, self.intrinsics,
                                        max_iterations=iters))  # fmt: skip
            good = [r for r in results if self._ok(r, strict=True)]
            if good:
                return best_of(good), False, None
        if self._limb_unread(first.stats):
            res, from_global = first, False
        else:
            res, from_global = initialise(self.model, self.index, frame, cfg, self.intrinsics,
                                          up=self.up), True  # fmt: skip
        if (
            not tried
            and self._any_shank_unread(results)
            and not self._ok(res, strict=True, pelvis_count=from_global)
        ):
            return res, from_global, self._fit_without_shank(frame, q_pred)
        return res, from_global, None

    def _any_shank_unread(self, fits: list[SolveResult]) -> bool:
        """Whether a fit had its shank more than ``max_limb_unread_fraction`` unread."""
        return any(self._limb_unread(r.stats, SHANK) for r in fits)

    def _fit_without_shank(self, frame, q_pred) -> SolveResult | None:
        """The fit of a frame whose shank the depth image did not see (blurred by a fast
        swing; realistic kick at 15 Hz: 94-99 % of the shank's camera-facing points unread
        while the thigh shows 1800-2800 points), called when recovery found no full fit
        and the first fit or one of the search's had its shank mostly on unread pixels (or
        the last frame was such a fit): the pelvis, hip flexion and adduction fitted to the
        pelvis's and thigh's data (the shank and foot weigh nothing,
        ``closest.without_segments``); the hip rotation, knee and ankle held at their
        prediction (the thigh's near-circular section does not show its rotation, the shank
        does: free, it turned 8-18 deg). From the prediction and from the last good pose,
        the better fit that passes :meth:`_thigh_ok`, its knee and ankle then placed
        (:meth:`_place_blurred_shank`); None when neither does (or no prediction, or the
        option is off)."""
        cfg = self.config
        if q_pred is None or not cfg.fit_thigh_without_shank or cfg.solver != "lm":
            return None
        if self._thigh_index is None:
            self._thigh_index = without_segments(self.index, (2, 3))
        held = [HIP_ROTATION_COORDINATE, KNEE_COORDINATE, ANKLE_COORDINATE]
        free = np.ones(N_COORDINATES, bool)
        free[held] = False
        good = []
        for q_ref in (q_pred, self._good[-1][1]):
            q0 = q_ref.copy()
            q0[held] = q_pred[held]
            res = solve_lm(self.model, self._thigh_index, frame, q0, cfg, self.intrinsics, q_pred,
                           free=free, max_iterations=max(cfg.max_iterations, 20),
                           q_anchor=self._anchor,
                           tilt_ref_rotvec=self._held_tilt_ref())  # fmt: skip
            if self._thigh_ok(res):
                good.append(res)
        return self._place_blurred_shank(frame, best_of(good)) if good else None

    def _place_blurred_shank(self, frame, res: SolveResult) -> SolveResult:
        """The fit without the shank with its knee placed by the blurred shank's silhouette
        (``silhouette_knee``; ``silhouette.hinge_from_silhouette`` over the shank's and
        foot's samples) and its ankle held at the last measured value. The prediction's
        knee and ankle extrapolate the swing's speed into the unseen frames (realistic kick
        at 15 Hz: 20-54 deg off at the knee, 66-142 at the ankle, which the next frame's
        fit had to recover from); the silhouette's knee is 1.3-16 deg off there, the held
        ankle 0.4-7. Both stay marked not measured."""
        cfg = self.config
        if not cfg.silhouette_knee:
            return res
        q = res.q.copy()
        if self._ankle_ref is not None:
            q[ANKLE_COORDINATE] = self._ankle_ref[1]
        if frame.depth_m is not None and frame.foreground is not None:
            sweep = hinge_from_silhouette(
                self.model, self.index, frame.depth_m, frame.foreground, self.intrinsics, q,
                KNEE_COORDINATE, (2, 3), tuple(JOINT_LIMITS_RAD[KNEE_COORDINATE - 6]),  # q[6:]
                cfg.free_space_margin_m,
            )  # fmt: skip
            if sweep is not None and sweep.violations <= (
                cfg.max_silhouette_free_fraction * sweep.n_samples
            ):
                q[KNEE_COORDINATE] = sweep.value
        return replace(res, q=q)

    def _thigh_ok(self, res: SolveResult) -> bool:
        """Whether a fit without the shank is good: the thigh passes the checks of a full
        fit (``min_segment_inliers``, ``max_limb_unread_fraction``, ``max_segment_rmse_m``,
        as tight and covered as on the recent tracked frames), the pelvis the speed and
        upright checks."""
        s, cfg = res.stats, self.config
        rms = float(np.asarray(s.segment_rmse_m, float)[1])
        ok = (
            np.all(np.isfinite(res.q))
            and not self._limb_unread(s, THIGH)
            and int(s.segment_inliers[1]) >= max(cfg.min_segment_inliers, 1)
            and rms <= cfg.max_segment_rmse_m
        )
        limit = self._recent_segment_limits()
        if ok and limit is not None:
            ref_cover = _column_nanmedian([np.asarray(f.segment_coverage, float)[1:2]
                                           for f in self._recent])[0]  # fmt: skip
            cover = float(np.asarray(s.segment_coverage, float)[1])
            ok = not (rms > limit[0]) and not (cover < ref_cover - COVERAGE_DROP)
        return bool(ok and self._plausible(res.q) and self._upright(res.q))

    def _fit(self, res: SolveResult, status: str, time_s: float, keep_q: bool,
             observed: np.ndarray | None = None) -> FrameFit:  # fmt: skip
        s = res.stats
        if observed is None:
            observed = self._observed(s, res.q) if keep_q else np.zeros(4, bool)
        return FrameFit(
            q=res.q[:N_COORDINATES].copy() if keep_q else np.full(N_COORDINATES, np.nan),
            status=status,
            converged=bool(res.converged),
            iterations=int(res.iterations),
            rmse_m=float(s.rmse_m),
            inlier_ratio=float(s.inlier_ratio),
            segment_rmse_m=np.asarray(s.segment_rmse_m, float),
            segment_inliers=np.asarray(s.segment_inliers, int),
            time_s=time_s,
            segment_coverage=np.asarray(s.segment_coverage, float),
            segment_observed=observed,
        )

    def _observed(self, s: FitStats, q: np.ndarray | None = None) -> np.ndarray:
        """(4,) bool: False for a segment with fewer than ``min_segment_inliers`` data
        inliers that the depth image could not test (``FitStats.segment_unobserved``), and
        for a foot it did not see (:meth:`_foot_seen`): the pelvis often (a lateral view),
        the foot in a fast swing; thigh and shank never in a tracked frame
        (``_segments_ok``)."""
        few = np.asarray(s.segment_inliers) < max(self.config.min_segment_inliers, 1)
        seen = ~(few & np.asarray(s.segment_unobserved))
        seen[3] &= self._foot_seen(s, q)
        return seen

    def _empty(self, time_s: float, status: str) -> FrameFit:
        return FrameFit(
            q=np.full(N_COORDINATES, np.nan),
            status=status,
            converged=False,
            iterations=0,
            rmse_m=float("nan"),
            inlier_ratio=0.0,
            segment_rmse_m=np.full(4, np.nan),
            segment_inliers=np.zeros(4, int),
            time_s=time_s,
            segment_observed=np.zeros(4, bool),
        )


def _continuous(rotvec: np.ndarray, previous: np.ndarray) -> np.ndarray:
    from legmocap.tracking.chain import continuous_rotvec

    return continuous_rotvec(rotvec, previous)
