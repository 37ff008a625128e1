"""Build the subject-specific articulated leg from a scan and its landmarks (no I/O).

Steps (the thesis's model build, ``docs/model-format.md``):

1. check the landmarks (:mod:`legmocap.models.checks`);
2. segmentation by the transition planes of the landmarks as placed, margins dropped,
   pelvis cut at the navel (:mod:`legmocap.models.segmentation`);
3. the pelvis pairs against the scan's midsagittal plane (:mod:`legmocap.models.symmetry`;
   made mirror images on request, for every step below but not the segmentation);
4. joint centres: RHJC by Harrington et al. (2007), RKJC and RAJC as epicondyle and
   malleolus midpoints;
5. segment frames of ``docs/conventions.md`` with the thesis's origins
   (:mod:`legmocap.models.frames`);
6. a voxel grid per segment averaging points and normals; normals oriented outward;
7. the kinematic chain: joint centres in both neighbouring frames, hinge axes, reference
   rotations and the scan pose's coordinates ``q_scan``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from legmocap.config import ModelConfig
from legmocap.errors import ModelBuildError
from legmocap.geometry.rotations import (
    euler_zxy,
    invert_transform,
    make_transform,
    matrix_to_rotvec,
    transform_points,
    unit,
)
from legmocap.kinematics.angles import angles_from_frames
from legmocap.kinematics.landmarks import (
    JOINT_CENTRE_SEGMENT,
    JOINT_CENTRES,
    LANDMARK_SEGMENT,
    LANDMARKS,
    OPTIONAL_LANDMARKS,
)
from legmocap.models.articulated import (
    SEGMENTS,
    ArticulatedModel,
    CutPlane,
    Segment,
)
from legmocap.models.checks import check_landmarks, check_segment_points
from legmocap.models.frames import scan_joint_centres, scan_segment_poses
from legmocap.models.segmentation import (
    TransitionPlane,
    drop_limb_outliers,
    label_points,
    left_thigh_mask,
    orient_normals_outward,
    radial_outliers,
    segment_axis,
    transition_planes,
    voxel_average,
)
from legmocap.models.symmetry import (
    PELVIS_PAIRS,
    midsagittal_plane,
    pelvis_asymmetry,
    symmetrised_pelvis_landmarks,
)

__all__ = ["build_model", "estimate_normals", "kinematic_chain", "scan_labels"]

log = logging.getLogger(__name__)

#: the transition planes bounding each segment
_SEGMENT_PLANES: dict[str, tuple[str, ...]] = {
    "pelvis": ("hip", "hip_left", "navel"),
    "thigh": ("hip", "knee"),
    "shank": ("knee", "ankle"),
    "foot": ("ankle",),
}
#: with ``ModelConfig.hip_lateral_plane``: the thigh lies below both hip planes; the pelvis
#: takes data above the transverse one (the lower of the two at its lateral side, which
#: the sensor sees; medially it drops the groin's few hidden points)
_SEGMENT_PLANES_LATERAL: dict[str, tuple[str, ...]] = {
    **_SEGMENT_PLANES,
    "pelvis": ("hip_lateral", "navel"),
    "thigh": ("hip", "hip_lateral", "knee"),
}


def estimate_normals(points_m: np.ndarray, radius_m: float, max_neighbours: int = 16) -> np.ndarray:
    """Unit normals (n, 3) by local PCA (Open3D hybrid radius / k search); sign arbitrary."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, float)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius_m, max_neighbours))
    return np.asarray(cloud.normals).copy()


def _cut_plane(plane: TransitionPlane, segment: str, T_scan_segment: np.ndarray) -> CutPlane:
    """The plane in the segment's frame, normal pointing away from the segment."""
    r, t = T_scan_segment[:3, :3], T_scan_segment[:3, 3]
    n_local = r.T @ plane.normal
    p_local = r.T @ (plane.point - t)
    if plane.beyond == segment:  # the segment lies on the positive side: flip
        n_local, neighbour = -n_local, plane.before
    else:
        neighbour = plane.beyond
    return CutPlane(normal=n_local, offset_m=float(n_local @ p_local), neighbour=neighbour)


def scan_labels(
    points_m: np.ndarray,
    landmarks: Mapping[str, np.ndarray],
    config: ModelConfig,
    navel_height: float | None = None,
) -> np.ndarray:
    """Segment label (index into ``SEGMENTS``, -1 dropped) of every scan point, (n,) int.

    The segmentation of :func:`build_model` before the voxel grid (no checks).
    """
    lm = {k: np.asarray(v, float) for k, v in landmarks.items()}
    points_m = np.asarray(points_m, float)
    centres = scan_joint_centres(lm)
    labels = label_points(points_m, transition_planes(lm, centres, config, navel_height))
    return drop_limb_outliers(points_m, labels, centres, config.limb_radius_factor)


def build_model(
    points_m: np.ndarray,
    normals: np.ndarray | None,
    landmarks: Mapping[str, np.ndarray],
    config: ModelConfig,
    navel_height: float | None = None,
    *,
    subject_id: str = "",
) -> ArticulatedModel:
    """The articulated leg model of a scan.

    Parameters
    ----------
    points_m : (n, 3) scan points in any frame, metres.
    normals : (n, 3) outward unit normals of the points, or None (estimated within
        ``config.normal_radius_m`` and oriented away from each segment's inner axis).
    landmarks : name -> (3,) the landmarks of ``docs/conventions.md`` in the scan frame
        (RPER and NAVEL optional).
    config : the model-build thresholds.
    navel_height : height (m) of the pelvis cut above mid-ASIS along the pelvis Y axis, when
        there is no NAVEL landmark (default ``config.pelvis_top_above_asis_m``).
    subject_id : stored in the model.

    Returns
    -------
    ArticulatedModel
        Its ``q_scan`` reproduces every ``T_scan_segment`` through ``forward_kinematics``.

    Raises
    ------
    ModelBuildError
        A landmark is missing, duplicated, far from the surface or anatomically impossible,
        or a segment keeps fewer than ``config.min_segment_points`` points.

    References
    ----------
    Harrington, M.E., et al. (2007) J Biomech 40:595-602 (hip joint centre).
    """
    points_m = np.asarray(points_m, float)
    if points_m.ndim != 2 or points_m.shape[1] != 3:
        raise ModelBuildError(f"scan points must be (n, 3), got shape {points_m.shape}")
    finite = np.all(np.isfinite(points_m), axis=1)
    if normals is not None:
        normals = np.asarray(normals, float)
        if normals.shape != points_m.shape:
            raise ModelBuildError(
                f"scan normals have shape {normals.shape}, points {points_m.shape}"
            )
        finite &= np.all(np.isfinite(normals), axis=1) & (np.linalg.norm(normals, axis=1) > 0)
    points_m = points_m[finite]
    normals = None if normals is None else unit(normals[finite])
    if len(points_m) < config.min_segment_points * len(SEGMENTS):
        raise ModelBuildError(f"the scan has only {len(points_m)} points")

    lm = check_landmarks(landmarks, points_m, config)
    given_normals = normals is not None
    if normals is None:
        normals = estimate_normals(points_m, config.normal_radius_m)
    # the segmentation (the left thigh's too) is the placed landmarks', symmetrised or not:
    # cuts moved by millimetres move realistic fits chaotically (docs/tracking.md)
    placed_centres = scan_joint_centres(lm)
    planes = transition_planes(lm, placed_centres, config, navel_height)
    labels = label_points(points_m, planes)
    cuts = _SEGMENT_PLANES_LATERAL if "hip_lateral" in planes else _SEGMENT_PLANES
    labels = drop_limb_outliers(points_m, labels, placed_centres, config.limb_radius_factor)
    lm, symmetry = _pelvis_symmetry(points_m[labels == 0], points_m, normals, lm, config)
    centres = scan_joint_centres(lm)
    poses = scan_segment_poses(lm, centres)
    counts = {name: int(np.sum(labels == k)) for k, name in enumerate(SEGMENTS)}
    log.debug("segment point counts before the voxel grid: %s", counts)
    check_segment_points(counts, config)

    carried: dict[str, list[str]] = {name: [] for name in SEGMENTS}
    for name in LANDMARKS + OPTIONAL_LANDMARKS:
        if name in lm:
            carried[LANDMARK_SEGMENT[name]].append(name)
    for name in JOINT_CENTRES:
        carried[JOINT_CENTRE_SEGMENT[name]].append(name)
    positions = {**lm, **centres}

    segments = []
    voxel_counts = {}
    for k, name in enumerate(SEGMENTS):
        mask = labels == k
        pts, nrm = voxel_average(points_m[mask], normals[mask], config.voxel_size_m)
        assert nrm is not None
        nrm = orient_normals_outward(
            pts, nrm, segment_axis(name, lm, centres), per_point=not given_normals
        )
        voxel_counts[name] = len(pts)
        T = poses[name]
        T_inv = invert_transform(T)
        segments.append(
            Segment(
                name=name,
                points_m=transform_points(T_inv, pts),
                normals=nrm @ T[:3, :3],
                landmarks_m={
                    n: transform_points(T_inv, positions[n][None])[0] for n in carried[name]
                },
                T_scan_segment=T,
                cut_planes=tuple(_cut_plane(planes[p], name, T) for p in cuts[name]),
            )
        )
    check_segment_points(voxel_counts, config)
    left = _left_thigh(points_m, normals, given_normals, planes, poses["pelvis"], config)

    chain = kinematic_chain(lm, centres, poses)
    provenance = {
        "builder": "legmocap.models.build",
        "hip_plane": "RPER" if "RPER" in lm else "default",
        "navel_cut": "NAVEL"
        if "NAVEL" in lm
        else ("navel_height" if navel_height is not None else "default"),
        "scan_points": int(len(points_m)),
        "segment_points_before_voxel_grid": counts,
        "left_thigh_points": 0 if left is None else int(len(left.points_m)),
    }
    if symmetry:
        provenance["pelvis_symmetry"] = symmetry
    return ArticulatedModel(
        segments=tuple(segments), subject_id=subject_id, provenance=provenance,
        left_thigh=left, **chain,
    )  # fmt: skip


def _pelvis_symmetry(
    pelvis_points_m: np.ndarray,
    points_m: np.ndarray,
    normals: np.ndarray,
    lm: dict[str, np.ndarray],
    config: ModelConfig,
) -> tuple[dict[str, np.ndarray], dict]:
    """The landmarks to build from (the pelvis pairs symmetrised when
    ``config.symmetric_pelvis_landmarks``) and the provenance entry of the check
    (:mod:`legmocap.models.symmetry`): the midsagittal plane, how far the placed pairs are
    from mirror images, and a ``warning`` when they turn the pelvis frame more than
    ``config.max_pelvis_frame_asymmetry_deg``. Without the option a scan showing one side
    only skips the check; with it, that is an error.

    pelvis_points_m : (m, 3) the pelvis segment's scan points (the placed landmarks' cut),
    mirrored onto points_m (n, 3), the whole scan, with its normals (n, 3)."""
    if not config.symmetric_pelvis_landmarks and config.max_pelvis_frame_asymmetry_deg <= 0:
        return lm, {}
    try:
        plane = midsagittal_plane(pelvis_points_m, points_m, normals, lm)
    except ModelBuildError as exc:
        if config.symmetric_pelvis_landmarks:
            raise
        log.info("no pelvis symmetry check: %s", exc)
        return lm, {"not_found": str(exc)}
    asym = pelvis_asymmetry(lm, plane)
    entry: dict = {
        "plane_normal": plane.normal.tolist(),
        "plane_offset_m": plane.offset_m,
        "plane_rms_mm": 1e3 * plane.rms_m,
        "paired_points": plane.n_paired,
        "mismatch_mm": {k: 1e3 * v for k, v in asym.mismatch_m.items()},
        "list_deg": asym.list_deg,
        "yaw_deg": asym.yaw_deg,
        "symmetrised": bool(config.symmetric_pelvis_landmarks),
    }
    turned = max(abs(asym.list_deg), abs(asym.yaw_deg))
    limit = config.max_pelvis_frame_asymmetry_deg
    if not config.symmetric_pelvis_landmarks and 0 < limit < turned:
        pairs = ", ".join(
            f"{r} {1e3 * asym.mismatch_m[r]:.1f} mm from {lf}'s" for r, lf in PELVIS_PAIRS
        )
        entry["warning"] = (
            f"the pelvis landmarks list the pelvis frame {asym.list_deg:+.1f} deg and yaw it "
            f"{asym.yaw_deg:+.1f} deg out of the scan's midsagittal plane ({pairs} mirror "
            "image): check the ASIS and PSIS marks, or set [model] "
            "symmetric_pelvis_landmarks = true"
        )
    if not config.symmetric_pelvis_landmarks:
        return lm, entry
    out = symmetrised_pelvis_landmarks(lm, plane)
    entry["shift_mm"] = {k: 1e3 * float(np.linalg.norm(out[k] - lm[k]))
                         for pair in PELVIS_PAIRS for k in pair}  # fmt: skip
    return out, entry


def _left_thigh(
    points_m: np.ndarray,
    normals: np.ndarray,
    given_normals: bool,
    planes: dict[str, TransitionPlane],
    T_scan_pelvis: np.ndarray,
    config: ModelConfig,
) -> Segment | None:
    """The left thigh (between the mirrored hip and knee planes), in a frame at LHJC with the
    pelvis's axes; None when the scan holds fewer than ``config.min_segment_points`` of it
    or they span less than half the thigh's length (a scan of the right leg only). No
    landmark marks it: LHJC is RHJC mirrored about the midsagittal plane (Harrington et al.'s
    regression is symmetric), its long axis the mirrored RHJC -> RKJC."""
    mask = left_thigh_mask(points_m, planes)
    if int(mask.sum()) < config.min_segment_points:
        log.info("the scan shows %d points of the left thigh: no left thigh in the model",
                 int(mask.sum()))  # fmt: skip
        return None
    hip, knee = planes["hip_left"], planes["knee_left"]
    axis = (hip.point, knee.point)
    pts, nrm = points_m[mask], normals[mask]
    if config.limb_radius_factor > 0:
        keep = ~radial_outliers(pts, axis, config.limb_radius_factor)
        pts, nrm = pts[keep], nrm[keep]
    pts, nrm = voxel_average(pts, nrm, config.voxel_size_m)
    assert nrm is not None
    if len(pts) < config.min_segment_points:
        return None
    length = float(np.linalg.norm(knee.point - hip.point))
    along = (pts - hip.point) @ ((knee.point - hip.point) / length)
    if np.ptp(along) < 0.5 * length:  # a stub below the pelvis (no left leg in the scan)
        log.info("the scan's left-thigh points span %.0f of %.0f mm: no left thigh in the "
                 "model", 1e3 * np.ptp(along), 1e3 * length)  # fmt: skip
        return None
    nrm = orient_normals_outward(pts, nrm, axis, per_point=not given_normals)
    T = make_transform(T_scan_pelvis[:3, :3], hip.point)
    T_inv = invert_transform(T)
    return Segment(
        name="left_thigh",
        points_m=transform_points(T_inv, pts),
        normals=nrm @ T[:3, :3],
        landmarks_m={},
        T_scan_segment=T,
        # the hip plane's beyond side is the left leg, the knee plane's before side the thigh
        cut_planes=(_cut_plane(hip, "left_leg", T), _cut_plane(knee, "left_thigh", T))
        # the transverse hip plane (its own mirror image) bounds it like the thigh
        + tuple(_cut_plane(planes[p], "thigh", T) for p in ("hip_lateral",) if p in planes),
    )


def kinematic_chain(
    lm: dict[str, np.ndarray], centres: dict[str, np.ndarray], poses: dict[str, np.ndarray]
) -> dict:
    """The chain fields of an ArticulatedModel (joint centres in both frames, hinge axes,
    reference rotations and coordinates, q_scan) from the scan-frame landmarks lm (name ->
    (3,): RKNE, RKNM, RANK, RANM used), joint centres (RHJC, RKJC, RAJC -> (3,)) and
    segment poses (pelvis, thigh, shank, foot -> (4, 4) segment frame in the scan frame)."""
    T_p, T_t, T_s, T_f = (poses[n] for n in SEGMENTS)

    def local(T: np.ndarray, x: np.ndarray) -> np.ndarray:
        return T[:3, :3].T @ (x - T[:3, 3])

    frames = {n: poses[n][:3, :3] for n in SEGMENTS}
    angles = angles_from_frames(frames)
    R_pt = T_p[:3, :3].T @ T_t[:3, :3]
    hip = np.array(euler_zxy(R_pt), float)
    q_scan = np.concatenate([T_p[:3, 3], matrix_to_rotvec(T_p[:3, :3]), hip, angles[3:5]])
    return {
        "hip_in_pelvis_m": local(T_p, centres["RHJC"]),
        "hip_in_thigh_m": local(T_t, centres["RHJC"]),
        "knee_in_thigh_m": local(T_t, centres["RKJC"]),
        "knee_in_shank_m": local(T_s, centres["RKJC"]),
        "knee_axis_thigh": T_t[:3, :3].T @ unit(lm["RKNE"] - lm["RKNM"]),
        "ankle_in_shank_m": local(T_s, centres["RAJC"]),
        "ankle_in_foot_m": local(T_f, centres["RAJC"]),
        "ankle_axis_shank": T_s[:3, :3].T @ unit(lm["RANK"] - lm["RANM"]),
        "R0_thigh_shank": T_t[:3, :3].T @ T_s[:3, :3],
        "R0_shank_foot": T_s[:3, :3].T @ T_f[:3, :3],
        "knee_ref_rad": float(angles[3]),
        "ankle_ref_rad": float(angles[4]),
        "q_scan": q_scan,
    }
