"""One frozen configuration per stage, with the thesis values as defaults.

A TOML file holds one table per stage (``[capture]``, ``[model]``, ``[preprocess]``,
``[track]``, ``[export]``); every key is optional and overrides the default::

    [model]
    voxel_size_m = 0.002

Unknown tables or keys, wrong types and impossible values raise :class:`ConfigError` naming
the key. ``dump_toml(Config())`` writes the defaults (``legmocap config dump``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from legmocap.errors import ConfigError

__all__ = [
    "CaptureConfig",
    "ModelConfig",
    "PreprocessConfig",
    "TrackConfig",
    "ExportConfig",
    "Config",
    "load_config",
    "config_from_dict",
    "config_to_dict",
    "dump_toml",
    "config_hash",
]


def _opt(default: Any, doc: str, **rules: Any) -> Any:
    """A config field with its documentation and validation rules.

    rules: ``ge``/``gt``/``le``/``lt`` numeric bounds, ``choices`` allowed values.
    """
    if isinstance(default, list | tuple):
        return field(default_factory=lambda: tuple(default), metadata={"doc": doc, **rules})
    return field(default=default, metadata={"doc": doc, **rules})


@dataclass(frozen=True)
class CaptureConfig:
    """Acquisition: sensor range and decoder filters (libfreenect2 defaults)."""

    fps: float = _opt(30.0, "frame rate asked of the source (Kinect v2: 30 or 15)", gt=0, le=30)
    min_depth_m: float = _opt(0.5, "nearest valid depth", ge=0.0)
    max_depth_m: float = _opt(4.5, "farthest valid depth", gt=0.0, le=18.75)
    bilateral_filter: bool = _opt(True, "decoder bilateral filter (removes flying pixels)")
    edge_aware_filter: bool = _opt(True, "decoder edge-aware filter (removes edge pixels)")
    kinect2_table_rows: str = _opt(
        "output",
        "Kinect v2 x/z-table row orientation, unverified (docs/kinect2-first-contact.md)",
        choices=("output", "processing"),
    )
    kinect2_mirror: bool = _opt(False, "keep libfreenect2's left-right mirrored Kinect v2 images")
    preview_interval_s: float = _opt(1.0, "how often the live preview image is refreshed", gt=0)
    compression_level: int = _opt(4, "gzip level of depth frames in the session", ge=0, le=9)


@dataclass(frozen=True)
class ModelConfig:
    """Model build: segmentation thresholds of the thesis, voxel grid, landmark checks."""

    voxel_size_m: float = _opt(0.002, "voxel grid edge of the model point clouds", gt=0, le=0.05)
    hip_plane_margin_m: float = _opt(0.05, "points this close to the hip plane are dropped", ge=0)
    hip_plane_pelvis_margin_m: float = _opt(
        0.05,
        "points this close to the hip plane on the pelvis side are dropped (the thigh side:"
        " hip_plane_margin_m)",
        ge=0,
    )
    hip_lateral_plane: bool = _opt(
        True,
        "lateral of RHJC, cut pelvis from thigh by the pelvis's transverse plane through RHJC"
        " instead of the oblique hip plane, which rises laterally and gives the lateral hip"
        " (the pelvis surface a lateral sensor sees) to the thigh and its margin (false: the"
        " thesis's oblique plane alone)",
    )
    knee_plane_margin_m: float = _opt(0.05, "points this close to the knee plane are dropped", ge=0)
    ankle_plane_margin_m: float = _opt(
        0.015,
        "points this close to the ankle plane are dropped (a wider margin cuts the foot's "
        "lateral top off when a malleolus is marked low)",
        ge=0,
    )
    pelvis_top_above_asis_m: float = _opt(
        0.06, "pelvis cut height above mid-ASIS when no navel landmark is given", ge=0
    )
    normal_radius_m: float = _opt(0.015, "neighbourhood radius for scan normals", gt=0)
    max_landmark_distance_m: float = _opt(
        0.02, "landmarks farther than this from the scan surface are an error", gt=0
    )
    asis_distance_min_m: float = _opt(0.15, "smallest plausible RASI-LASI distance", gt=0)
    asis_distance_max_m: float = _opt(0.40, "largest plausible RASI-LASI distance", gt=0)
    min_segment_points: int = _opt(150, "fewest points a segment may keep after cutting", ge=1)
    hip_plane_tilt_deg: float = _opt(
        30.0,
        "without RPER: rise of the RPER->RHJC direction above the pelvis mediolateral axis",
        ge=0,
        lt=90,
    )
    limb_radius_factor: float = _opt(
        1.25,
        "thigh/shank points farther from the bone line than this times the limb's local median"
        " radius are dropped (a hand on the thigh); 0 keeps all",
        ge=0,
    )
    min_landmark_separation_m: float = _opt(
        0.005, "two landmarks closer than this are reported as duplicates", ge=0
    )
    merge_max_landmark_rms_m: float = _opt(
        0.02, "partial scans whose shared landmarks fit worse than this are an error", gt=0
    )
    merge_icp_max_distance_m: float = _opt(
        0.01, "ICP correspondence distance when merging partial scans", gt=0
    )
    merge_icp_iterations: int = _opt(30, "ICP iterations when merging partial scans", ge=0)
    symmetric_pelvis_landmarks: bool = _opt(
        False,
        "make RASI/LASI and RPSI/LPSI mirror images about the scan's midsagittal plane for the"
        " joint centres and segment frames (takes the pairs' side-to-side palpation error out"
        " of the pelvis list and yaw; the segmentation stays the placed landmarks'; assumes a"
        " symmetric pelvis; needs both sides of the pelvis in the scan)",
    )
    max_pelvis_frame_asymmetry_deg: float = _opt(
        2.0,
        "warn when the placed ASIS line lists or yaws the pelvis frame more than this out of"
        " the scan's midsagittal plane (a misplaced ASIS); 0 skips the check",
        ge=0,
    )
    scan_voxel_size_m: float = _opt(0.004, "TSDF voxel edge of scan fusion", gt=0, le=0.05)
    scan_truncation_m: float = _opt(0.016, "TSDF truncation distance of scan fusion", gt=0)
    scan_max_depth_m: float = _opt(3.0, "depth beyond this is ignored by scan fusion", gt=0)
    scan_floor_margin_m: float = _opt(
        0.01, "fused points this close above the floor plane are cut", ge=0
    )
    scan_subject_radius_m: float = _opt(
        0.6, "fused points farther than this from the subject's vertical axis are cut", gt=0
    )


@dataclass(frozen=True)
class PreprocessConfig:
    """Frame processing: background subtraction, floor removal, outliers, voxel grid."""

    background_margin_m: float = _opt(
        0.01, "a pixel is foreground when nearer than the background minus this", ge=0
    )
    min_depth_m: float = _opt(0.5, "nearest depth kept", ge=0)
    max_depth_m: float = _opt(4.5, "farthest depth kept", gt=0)
    depth_offset_m: float = _opt(
        0.0,
        "the sensor's systematic depth error, subtracted from every reading (Kinect v2: "
        "1-3 cm too far; measure it with `legmocap calibrate-depth`)",
        ge=-0.1,
        le=0.1,
    )
    floor_margin_m: float = _opt(0.01, "points this close above the floor plane are removed", ge=0)
    outlier_neighbours: int = _opt(150, "k of the statistical outlier removal (thesis: 150)", ge=1)
    outlier_mean_distance_m: float = _opt(
        0.01,
        "outlier when the mean k-neighbour distance exceeds this (thesis: 1 cm)",
        gt=0,
    )
    voxel_size_m: float = _opt(0.002, "voxel grid edge of the processed cloud", gt=0, le=0.05)
    estimate_normals: bool = _opt(
        False, "estimate normals of the processed cloud (the tracker does not use them)"
    )
    normal_neighbours: int = _opt(12, "neighbours used for a normal", ge=3)
    background_fill_radius_px: int = _opt(
        2,
        "a pixel with no background reading takes the nearest background of this "
        "neighbourhood (none there: treated as far)",
        ge=0,
    )
    floor_ransac_threshold_m: float = _opt(
        0.01, "RANSAC inlier distance of the floor plane fit", gt=0
    )
    floor_ransac_iterations: int = _opt(300, "RANSAC iterations of the floor plane fit", ge=1)
    floor_max_tilt_deg: float = _opt(
        45.0, "largest angle between the floor normal and the camera's up (-y)", gt=0, le=90
    )
    floor_min_points: int = _opt(500, "fewest background points on the floor plane", ge=3)
    outlier_removal: bool = _opt(True, "apply the statistical outlier removal")
    outlier_mean_distance_px: float = _opt(
        8.0,
        "the outlier threshold grows to this many pixel pitches (depth / fx) where that "
        "exceeds outlier_mean_distance_m (0 = the thesis's fixed threshold only)",
        ge=0,
    )
    motion_artifact_radius_px: int = _opt(
        2,
        "a pixel whose (2r+1)^2 window has motion_artifact_hole_fraction of its pixels "
        "without a reading is treated as no reading (0: off): the edges of fast movement, "
        "where the sensor's successive phase images disagree, decode to mixed depths or none",
        ge=0,
        le=10,
    )
    motion_artifact_hole_fraction: float = _opt(
        0.25, "fraction of pixels without a reading that marks a motion artifact", gt=0, le=1
    )
    normal_radius_px: int = _opt(
        2, "image-window half-width of the per-pixel normal fit", ge=1, le=10
    )
    normal_max_jump_m: float = _opt(
        0.03, "neighbours farther than this from the pixel are left out of its normal", gt=0
    )


@dataclass(frozen=True)
class TrackConfig:
    """Pose estimation: articulated ICP, initialisation, recovery, filtering."""

    solver: str = _opt(
        "lm", "lm (articulated Levenberg-Marquardt) or complex (thesis)", choices=("lm", "complex")
    )
    max_iterations: int = _opt(30, "solver iterations per frame", ge=1)
    convergence_step: float = _opt(
        3e-4, "stop when the update is smaller than this (m, or 10 x rad)", gt=0
    )
    coarse_data_points: int = _opt(
        0,
        "the solver's first iterations use about this many of the data points, until the "
        "update is below 3 x convergence_step (0: every point always)",
        ge=0,
    )
    max_correspondence_m: float = _opt(0.05, "farthest closest point that counts", gt=0)
    robust_kernel: str = _opt(
        "huber", "robust kernel of the residuals", choices=("none", "huber", "cauchy", "tukey")
    )
    robust_scale_m: float = _opt(0.01, "scale of the robust kernel", gt=0)
    pelvis_robust_kernel: str = _opt(
        "tukey",
        "robust kernel of the pelvis's data residuals (same: robust_kernel): redescending, so "
        "that points of the hanging arm beside the pelvis do not pull it",
        choices=("same", "none", "huber", "cauchy", "tukey"),
    )
    pelvis_robust_scale_m: float = _opt(
        0.005,
        "scale of the pelvis's robust kernel (Tukey: residuals past 3 x this weigh 0; 0: "
        "robust_scale_m)",
        ge=0,
    )
    point_to_plane_weight: float = _opt(1.0, "share of point-to-plane in the residual", ge=0, le=1)
    weight_by_point_count: bool = _opt(True, "weigh each segment by 1/its point count (thesis)")
    left_thigh: bool = _opt(
        True,
        "fit the model's left thigh too (default solver): seen in front of or behind the leg, "
        "it observes the pelvis's yaw, which the leg's lateral view barely does",
    )
    tissue_offset_segments: str = _opt(
        "thigh",
        "segments (thigh, shank; comma-separated) whose surface the first good frame moves "
        "along its normals to the trial's soft tissue, most mid-segment (tracking/tissue.py; "
        "empty: the scan's surfaces as they are)",
        choices=("", "thigh", "shank", "thigh,shank"),
    )
    tissue_offset_min_m: float = _opt(0.0005, "offsets smaller than this are not applied", ge=0)
    tissue_offset_max_m: float = _opt(0.008, "offsets are clipped to this magnitude", gt=0)
    left_thigh_weight: float = _opt(
        1.0, "weight of the left thigh's data relative to a leg segment's", ge=0
    )
    left_hip_rotation: bool = _opt(
        False,
        "fit the left hip's rotation about the thigh's long axis too (a near-cylinder: "
        "barely observed; False holds it at the scan pose's)",
    )
    left_thigh_observes_inliers: int = _opt(
        150,
        "the pelvis-yaw anchor fades out as the left thigh's data inliers (of the solver's "
        "subsample) reach this: the thigh then observes the yaw (0: the anchor stays)",
        ge=0,
    )
    left_thigh_list_prior_weight: float = _opt(
        0.03,
        "pull of the pelvis list toward its prediction when the left thigh is fitted (in "
        "place of pelvis_prior_weight)",
        ge=0,
    )
    left_thigh_yaw_prior_weight: float = _opt(
        0.0,
        "pull of the pelvis yaw toward its prediction when the left thigh is fitted (in "
        "place of pelvis_prior_weight: the thigh observes the yaw)",
        ge=0,
    )
    left_hip_rest_weight: float = _opt(
        0.01, "pull of the left hip toward the scan's standing pose (the thigh when hidden)", ge=0
    )
    hip_taper_m: float = _opt(
        0.12,
        "data matched to model points nearer the hip plane than this weigh by their distance "
        "to it / this (the skin there moves with both segments; 0: off)",
        ge=0,
    )
    free_space_weight: float = _opt(0.5, "penalty of model points in front of the data", ge=0)
    temporal_prior_weight: float = _opt(0.005, "pull toward the predicted pose", ge=0)
    prior_robust_scale_m: float = _opt(
        0.002,
        "Huber scale of the temporal prior (m; rotations through its 0.1 m lever arm): a "
        "larger departure from the constant-velocity prediction is pulled back with a "
        "bounded force, so that accelerations (gait swing, the pelvis's bob) do not lag; "
        "the pelvis orientation stays quadratic (0: all quadratic)",
        ge=0,
    )
    pelvis_prior_weight: float = _opt(
        0.1, "pull of the pelvis list and yaw (about its X, Y axes) toward its prediction", ge=0
    )
    pelvis_tilt_prior_weight: float = _opt(
        0.02,
        "pull of the pelvis tilt (about its medio-lateral Z axis) toward its prediction",
        ge=0,
    )
    pelvis_anchor_weight: float = _opt(
        0.2, "pull of the pelvis yaw (about its superior axis) toward the trial's first pose", ge=0
    )
    pelvis_tilt_range_deg: float = _opt(
        0.0,
        "soft bound (joint_limit_weight) on the pelvis tilt (about its lateral axis) from the "
        "trial's first pose, e.g. 15 for standing trials: a lateral view barely observes the "
        "tilt (0: off)",
        ge=0,
    )
    pelvis_hold_inliers: int = _opt(
        12,
        "while the last good frame's pelvis had fewer data inliers than this (of the "
        "solver's subsample), its orientation prior weighs pelvis_hold_weight (0: off)",
        ge=0,
    )
    pelvis_hold_weight: float = _opt(
        1.5, "pull of the pelvis orientation toward its prediction while it is not seen", ge=0
    )
    pelvis_hold_max_hip_flexion_deg: float = _opt(
        45.0,
        "no hold while the hip is flexed beyond this: the pelvis is then hidden behind the "
        "thigh and tilts with the movement (lumbo-pelvic rhythm)",
        ge=0,
        le=180,
    )
    pelvis_hold_tilt_weight: float = _opt(
        0.1,
        "while the pelvis is held, its tilt is pulled toward its median over the frames where "
        "it was seen with the hip flexed at most pelvis_hold_max_hip_flexion_deg, instead of "
        "to its prediction (a tilt that drifted during a deep flexion stays otherwise; 0: "
        "held like the list and yaw)",
        ge=0,
    )
    pelvis_tilt_refit: bool = _opt(
        True,
        "after each frame's fit, fit the pelvis again on its own data (the leg's out of the "
        "fit) and keep its new tilt, turned about the hip centre: the chain's model errors "
        "(the regressed hip centre, the placed epicondyles) otherwise tilt the pelvis in deep "
        "flexion (default solver)",
    )
    pelvis_refit_hip_spring: float = _opt(
        0.02,
        "that fit's spring from the pelvis's hip centre to the leg's, relative to the data "
        "term, divided by (2 sin(theta / 2))^2, theta the hip's rotation from the scan pose "
        "(the gap a misplaced hip centre opens); 0: no spring",
        ge=0,
    )
    pelvis_refit_iterations: int = _opt(15, "iterations of that fit", ge=1)
    init_pose_prior_weight: float = _opt(
        0.05, "first frame: pull of hip adduction and rotation toward the scan pose", ge=0
    )
    pelvis_velocity_factor: float = _opt(
        0.5, "share of the pelvis angular velocity kept in the prediction", ge=0, le=1
    )
    joint_limit_weight: float = _opt(10.0, "soft joint-limit penalty", ge=0)
    min_inlier_ratio: float = _opt(0.5, "a frame below this inlier ratio has failed", ge=0, le=1)
    max_rmse_m: float = _opt(0.015, "a frame above this RMS residual has failed", gt=0)
    init_hypotheses: int = _opt(
        24, "first-frame rotations about the long axis tried (each both ways up)", ge=1
    )
    filter_cutoff_hz: float = _opt(2.0, "Butterworth low-pass cut-off (thesis: 2 Hz)", gt=0)
    filter_order: int = _opt(2, "Butterworth order (applied forward and backward)", ge=1, le=8)
    complex_tolerance: float = _opt(0.005, "Complex method convergence (thesis: 0.005)", gt=0)
    complex_penalty_weight: float = _opt(100.0, "constraint penalty weight (thesis: 100)", gt=0)
    complex_reflection: float = _opt(1.3, "Complex method reflection coefficient", gt=1)
    complex_max_evaluations: int = _opt(3000, "Complex method objective evaluations", ge=10)
    max_data_points: int = _opt(3000, "data points per frame used by the solver (subsample)", ge=50)
    init_data_points: int = _opt(
        20000, "data points of the first frame's fit (subsample; it anchors the pelvis yaw)", ge=50
    )
    closest_points: str = _opt(
        "grid",
        "per-segment closest points: grid (DART-style field) or kdtree",
        choices=("grid", "kdtree"),
    )
    grid_cell_m: float = _opt(0.004, "cell of the per-segment closest-point field", gt=0)
    model_samples: int = _opt(250, "model points per segment in the visibility terms", ge=10)
    free_space_margin_m: float = _opt(
        0.015, "model points this far in front of the observed depth violate free space", ge=0
    )
    lm_damping: float = _opt(1e-3, "Levenberg-Marquardt damping of diag(J^T W J)", ge=0)
    max_tangential_m: float = _opt(
        0.008,
        "matches farther than this along the model surface are past its edge and "
        "ignored (0: keep all)",
        ge=0,
    )
    inlier_distance_m: float = _opt(
        0.02,
        "a data point this close to the model (and a model point this close to the "
        "observed depth) is an inlier of the fit statistics",
        gt=0,
    )
    reinit_after_failures: int = _opt(
        5, "consecutive failed frames before a global re-initialisation", ge=1
    )
    min_segment_inliers: int = _opt(
        10,
        "a frame fails when the thigh, shank or foot has fewer data inliers than this "
        "(0: off); the pelvis (< 10 at 90 deg hip flexion) is checked only on recovery",
        ge=0,
    )
    max_foot_unread_fraction: float = _opt(
        0.4,
        "the ankle is not measured in a frame where more of the foot's camera-facing model "
        "points than this project onto pixels without a reading (a foot blurred by a fast "
        "swing: the fit of what is left of it turns the foot)",
        ge=0,
        le=1,
    )
    max_tight_foot_unread_fraction: float = _opt(
        0.6,
        "a foot more than max_foot_unread_fraction unread still measures the ankle when at "
        "most this fraction of it is unread and its fit is tight (RMS <= 5 mm, 70 % of its "
        "readable model points confirmed); at or below max_foot_unread_fraction: off",
        ge=0,
        le=1,
    )
    max_limb_unread_fraction: float = _opt(
        0.75,
        "a frame fails when more of the thigh's or shank's camera-facing model points than "
        "this project onto pixels without a reading (a limb blurred by a fast swing)",
        ge=0,
        le=1,
    )
    fit_thigh_without_shank: bool = _opt(
        True,
        "a frame that fails with its shank blurred (more than max_limb_unread_fraction of "
        "it on pixels without a reading) is fitted again without the shank and foot: the "
        "pelvis and thigh (the hip) are measured, the hip rotation, knee and ankle are not "
        "(held at their prediction, or placed: silhouette_knee)",
    )
    silhouette_knee: bool = _opt(
        True,
        "a frame fitted without its shank places the knee by the blurred shank's image-plane "
        "silhouette (the knee swept for the fewest shank and foot points on background seen "
        "behind them) and holds the ankle at its last measured value; False: both held at "
        "their prediction. Either way they are marked not measured",
    )
    max_silhouette_free_fraction: float = _opt(
        0.25,
        "the silhouette's knee is taken when at most this fraction of the shank's and "
        "foot's camera-facing points then lies on background seen behind them",
        ge=0,
        le=1,
    )
    max_segment_rmse_m: float = _opt(
        0.008,
        "a frame fails when the thigh's, shank's or foot's RMS residual (of its data "
        "inliers) exceeds this (default solver only)",
        gt=0,
    )
    max_pelvis_speed_m_s: float = _opt(
        1.5,
        "a frame fails when its pelvis moved faster than this (plus 5 cm) since the last "
        "good frame",
        gt=0,
    )
    max_pelvis_turn_speed_deg_s: float = _opt(
        200.0,
        "a frame fails when its pelvis turned faster than this (plus 5 deg) since the last "
        "good frame (0: no check; walking peaks near 55 deg/s)",
        ge=0,
    )
    max_ankle_speed_deg_s: float = _opt(
        400.0,
        "a tracked frame's ankle is not measured when its fit turned the ankle faster than "
        "this (plus 10 deg) since the last frame whose ankle was measured (0: no check)",
        ge=0,
    )
    max_hip_rotation_speed_deg_s: float = _opt(
        400.0,
        "a frame fails when its hip internal/external rotation changed faster than this "
        "(plus 10 deg) since the last good frame (the thigh's near-circular section lets a "
        "fit turn it)",
        gt=0,
    )


@dataclass(frozen=True)
class ExportConfig:
    """Exports: lab frame, OpenSim and AnyBody."""

    body_mass_kg: float = _opt(
        75.0, "body mass when neither the CLI nor the session gives it", gt=0, le=500
    )
    lab_frame_frames: int = _opt(10, "first tracked frames that define the lab frame", ge=1)
    trc_decimals: int = _opt(5, "decimals of TRC coordinates (mm)", ge=1, le=10)
    trc_untracked: str = _opt(
        "omit",
        "untracked frames in the TRC: 'omit' the rows (OpenSim IK fails on all-empty rows) "
        "or keep them with 'empty' cells",
        choices=("omit", "empty"),
    )


STAGES: dict[str, type] = {
    "capture": CaptureConfig,
    "model": ModelConfig,
    "preprocess": PreprocessConfig,
    "track": TrackConfig,
    "export": ExportConfig,
}


@dataclass(frozen=True)
class Config:
    """All stage configurations."""

    capture: CaptureConfig = field(default_factory=CaptureConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    export: ExportConfig = field(default_factory=ExportConfig)


def _check_value(stage: str, f: dataclasses.Field, hint: Any, value: Any) -> Any:
    key = f"[{stage}] {f.name}"
    origin = get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{key} must be finite, got {value!r}")
    elif hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
    elif origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        (item,) = {a for a in get_args(hint) if a is not Ellipsis}
        value = tuple(float(v) if item is float else v for v in value)
    rules = f.metadata
    if "choices" in rules and value not in rules["choices"]:
        raise ConfigError(
            f"{key} must be one of {', '.join(str(c) or repr(c) for c in rules['choices'])},"
            f" got {value!r}"
        )
    for rule, ok, word in (
        ("ge", lambda v, b: v >= b, ">="),
        ("gt", lambda v, b: v > b, ">"),
        ("le", lambda v, b: v <= b, "<="),
        ("lt", lambda v, b: v < b, "<"),
    ):
        if rule in rules and not ok(value, rules[rule]):
            raise ConfigError(f"{key} must be {word} {rules[rule]}, got {value!r}")
    return value


def _stage_from_dict(stage: str, table: Any) -> Any:
    cls = STAGES[stage]
    if not isinstance(table, dict):
        raise ConfigError(f"[{stage}] must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = get_type_hints(cls)
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"[{stage}] unknown key {unknown[0]!r} (known: {', '.join(fields)})")
    values = {k: _check_value(stage, fields[k], hints[k], v) for k, v in table.items()}
    obj = cls(**values)
    _check_consistency(stage, obj)
    return obj


def _check_consistency(stage: str, obj: Any) -> None:
    if stage in ("capture", "preprocess") and obj.min_depth_m >= obj.max_depth_m:
        raise ConfigError(
            f"[{stage}] min_depth_m must be < max_depth_m, "
            f"got {obj.min_depth_m} >= {obj.max_depth_m}"
        )
    if stage == "model" and obj.asis_distance_min_m >= obj.asis_distance_max_m:
        raise ConfigError("[model] asis_distance_min_m must be < asis_distance_max_m")


def config_from_dict(data: dict[str, Any], base: Config | None = None) -> Config:
    """Config from nested tables; keys absent from ``data`` keep the values of ``base``."""
    base = base or Config()
    unknown = sorted(set(data) - set(STAGES))
    if unknown:
        raise ConfigError(f"unknown config table [{unknown[0]}] (known: {', '.join(STAGES)})")
    stages = {}
    for stage in STAGES:
        merged = {**dataclasses.asdict(getattr(base, stage)), **data.get(stage, {})}
        stages[stage] = _stage_from_dict(stage, merged)
    return Config(**stages)


def load_config(path: str | Path | None, base: Config | None = None) -> Config:
    """Read a TOML config file (None gives the defaults)."""
    if path is None:
        return base or Config()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    try:
        return config_from_dict(data, base)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def config_to_dict(config: Config) -> dict[str, dict[str, Any]]:
    """Nested plain-Python tables (tuples as lists), as written to TOML and provenance."""
    out = {}
    for stage in STAGES:
        table = dataclasses.asdict(getattr(config, stage))
        out[stage] = {k: list(v) if isinstance(v, tuple) else v for k, v in table.items()}
    return out


def dump_toml(config: Config | None = None) -> str:
    """The configuration as a commented TOML document."""
    import tomli_w

    config = config or Config()
    lines = ["# legmocap configuration: every key is optional; these are the defaults.", ""]
    for stage, cls in STAGES.items():
        lines.append(f"[{stage}]")
        obj = getattr(config, stage)
        for f in dataclasses.fields(cls):
            value = getattr(obj, f.name)
            text = tomli_w.dumps({f.name: list(value) if isinstance(value, tuple) else value})
            lines.append(f"# {f.metadata.get('doc', '')}")
            lines.append(text.strip())
        lines.append("")
    return "\n".join(lines)


def config_hash(config: Config, stages: tuple[str, ...] = tuple(STAGES)) -> str:
    """A short stable hash of the given stages' configuration (for provenance)."""
    data = {k: v for k, v in config_to_dict(config).items() if k in stages}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]
