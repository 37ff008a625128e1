"""The articulated leg model and its forward kinematics in reduced coordinates.

The chain (``docs/model-format.md``): pelvis free (6 DOF), hip spherical at RHJC, knee a hinge
about the RKNE-RKNM axis through RKJC, ankle a hinge about the RANK-RANM axis through RAJC.

Generalised coordinates ``q`` (11,), radians and metres::

    q[0:3]  pelvis origin in the camera frame (m)
    q[3:6]  pelvis orientation in the camera frame, rotation vector (rad)
    q[6:9]  hip: R_pelvis_thigh = Rz(q6) Rx(q7) Ry(q8)  (flexion, adduction, internal rotation)
    q[9]    knee flexion about the hinge axis (0 at full extension of the scan's frames)
    q[10]   ankle dorsiflexion about the hinge axis

Segment frames are the ISB-style frames of ``docs/conventions.md`` built from the scan's
landmarks; their origins follow the thesis: pelvis mid-ASIS, thigh mid(RHJC, RKJC), shank
mid(RKJC, RAJC), foot mid(RAJC, mid(RMT1, RMT5)). Because the hip coordinates are the Cardan
angles of the relative rotation of these frames, q[6:9] equal the reported hip angles exactly;
the hinge coordinates are offset so that they equal the reported knee and ankle flexion at
the scan pose (and stay close to them, since the hinge axes are close to the frames' Z axes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from legmocap.geometry.rotations import (
    axis_angle_matrix,
    invert_transform,
    make_transform,
    rot_zxy,
    rotvec_to_matrix,
    transform_points,
)

__all__ = [
    "SEGMENTS",
    "N_COORDINATES",
    "COORDINATE_NAMES",
    "ANKLE_COORDINATE",
    "KNEE_COORDINATE",
    "HIP_ROTATION_COORDINATE",
    "unmeasured_coordinates",
    "unmeasured_angles",
    "CutPlane",
    "Segment",
    "ArticulatedModel",
    "forward_kinematics",
    "left_thigh_pose",
    "left_thigh_rest",
    "marker_positions",
]

SEGMENTS: tuple[str, ...] = ("pelvis", "thigh", "shank", "foot")
N_COORDINATES = 11
COORDINATE_NAMES: tuple[str, ...] = (
    "pelvis_x", "pelvis_y", "pelvis_z", "pelvis_rx", "pelvis_ry", "pelvis_rz",
    "hip_flexion", "hip_adduction", "hip_internal_rotation", "knee_flexion",
    "ankle_dorsiflexion",
)  # fmt: skip
#: index of the ankle coordinate in q (not measured where the foot was not seen)
ANKLE_COORDINATE = COORDINATE_NAMES.index("ankle_dorsiflexion")
#: indices of the knee and hip rotation coordinates in q (not measured where the shank was
#: not seen: the thigh's rotation about its long axis shows through the shank)
KNEE_COORDINATE = COORDINATE_NAMES.index("knee_flexion")
HIP_ROTATION_COORDINATE = COORDINATE_NAMES.index("hip_internal_rotation")


def unmeasured_coordinates(segment_observed: np.ndarray) -> dict[int, np.ndarray]:
    """{coordinate index: (T,) bool} where a tracked frame did not measure the coordinate,
    from its segments seen, segment_observed (T, 4) (``FrameFit.segment_observed``): the
    foot not seen, the ankle; the shank not seen, the hip rotation, knee and ankle (the
    tracker held them at their prediction). The joint angles of the same names
    (``kinematics.angles.ANGLES``) are not measured there either."""
    seen = np.asarray(segment_observed, bool).reshape(-1, len(SEGMENTS))
    no_shank = ~seen[:, 2]
    return {
        HIP_ROTATION_COORDINATE: no_shank,
        KNEE_COORDINATE: no_shank,
        ANKLE_COORDINATE: no_shank | ~seen[:, 3],
    }


def unmeasured_angles(segment_observed: np.ndarray) -> np.ndarray:
    """(T, 5) bool, columns in ``kinematics.landmarks.ANGLES`` order: the joint angles a
    tracked frame did not measure, those named as the coordinates of
    :func:`unmeasured_coordinates`."""
    from legmocap.kinematics.landmarks import ANGLES

    gaps = unmeasured_coordinates(segment_observed)
    out = np.zeros((len(next(iter(gaps.values()))), len(ANGLES)), bool)
    for c, g in gaps.items():
        out[:, ANGLES.index(COORDINATE_NAMES[c])] = g
    return out


@dataclass(frozen=True)
class CutPlane:
    """A transition plane in a segment's local frame: points with ``normal . x > offset_m``
    lie beyond it (on the neighbouring segment's side) and are ignored for this segment."""

    normal: np.ndarray  # (3,) unit
    offset_m: float
    neighbour: str


@dataclass(frozen=True)
class Segment:
    """One rigid segment of the model, everything in its local frame (metres).

    points_m : (n, 3) surface points; normals : (n, 3) unit outward normals;
    landmarks_m : name -> (3,) landmarks (and joint-centre virtual markers) it carries;
    T_scan_segment : (4, 4) the segment frame in the scan frame (the scan pose);
    cut_planes : the transition planes bounding it.
    """

    name: str
    points_m: np.ndarray
    normals: np.ndarray
    landmarks_m: dict[str, np.ndarray]
    T_scan_segment: np.ndarray
    cut_planes: tuple[CutPlane, ...] = ()


@dataclass(frozen=True)
class ArticulatedModel:
    """A subject-specific articulated leg (see module docstring).

    Joint geometry, local coordinates in metres:
    hip_in_pelvis_m / hip_in_thigh_m : RHJC; knee_in_thigh_m / knee_in_shank_m : RKJC;
    knee_axis_thigh : unit RKNE-RKNM direction; ankle_in_shank_m / ankle_in_foot_m : RAJC;
    ankle_axis_shank : unit RANK-RANM direction; q_scan : (11,) the scan pose's coordinates
    in the scan frame (camera = scan frame); R0_thigh_shank / R0_shank_foot : relative
    rotations at the hinge coordinates' reference values knee_ref_rad / ankle_ref_rad;
    left_thigh : the other (left) thigh, or None: not part of the leg's chain nor of its
    outputs, an aid of the tracker, whose view of it observes the pelvis (its frame: origin
    at LHJC, axes the pelvis's at the scan pose; see :func:`left_thigh_pose`).
    """

    segments: tuple[Segment, ...]
    hip_in_pelvis_m: np.ndarray
    hip_in_thigh_m: np.ndarray
    knee_in_thigh_m: np.ndarray
    knee_in_shank_m: np.ndarray
    knee_axis_thigh: np.ndarray
    ankle_in_shank_m: np.ndarray
    ankle_in_foot_m: np.ndarray
    ankle_axis_shank: np.ndarray
    R0_thigh_shank: np.ndarray
    R0_shank_foot: np.ndarray
    knee_ref_rad: float
    ankle_ref_rad: float
    q_scan: np.ndarray
    subject_id: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    left_thigh: Segment | None = None

    def segment(self, name: str) -> Segment:
        """The segment called ``name``."""
        for seg in self.segments:
            if seg.name == name:
                return seg
        raise KeyError(name)

    @property
    def marker_names(self) -> tuple[str, ...]:
        """Every landmark and joint-centre marker carried by the segments, in segment order."""
        return tuple(n for seg in self.segments for n in seg.landmarks_m)


def forward_kinematics(model: ArticulatedModel, q: np.ndarray) -> np.ndarray:
    """Segment poses ``T_camera_segment`` for coordinates q.

    q : (11,) or (T, 11). Returns (4, 4, 4) or (T, 4, 4, 4), segments in ``SEGMENTS`` order.
    The joint constraints hold exactly: the hip centre, the knee and ankle centres and the
    hinge axes of neighbouring segments coincide for every q.
    """
    q = np.asarray(q, float)
    single = q.ndim == 1
    if single:
        return _forward_kinematics_one(model, q)
    T_c_pelvis = make_transform(rotvec_to_matrix(q[:, 3:6]), q[:, 0:3])

    r_pt = rot_zxy(q[:, 6], q[:, 7], q[:, 8])
    t_pt = model.hip_in_pelvis_m - np.einsum("tij,j->ti", r_pt, model.hip_in_thigh_m)
    T_pelvis_thigh = make_transform(r_pt, t_pt)

    r_ts = axis_angle_matrix(model.knee_axis_thigh, -(q[:, 9] - model.knee_ref_rad))
    r_ts = r_ts @ model.R0_thigh_shank
    t_ts = model.knee_in_thigh_m - np.einsum("tij,j->ti", r_ts, model.knee_in_shank_m)
    T_thigh_shank = make_transform(r_ts, t_ts)

    r_sf = axis_angle_matrix(model.ankle_axis_shank, q[:, 10] - model.ankle_ref_rad)
    r_sf = r_sf @ model.R0_shank_foot
    t_sf = model.ankle_in_shank_m - np.einsum("tij,j->ti", r_sf, model.ankle_in_foot_m)
    T_shank_foot = make_transform(r_sf, t_sf)

    T_c_thigh = T_c_pelvis @ T_pelvis_thigh
    T_c_shank = T_c_thigh @ T_thigh_shank
    T_c_foot = T_c_shank @ T_shank_foot
    poses = np.stack([T_c_pelvis, T_c_thigh, T_c_shank, T_c_foot], axis=1)
    return poses[0] if single else poses


def _transform(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def _forward_kinematics_one(model: ArticulatedModel, q: np.ndarray) -> np.ndarray:
    """:func:`forward_kinematics` of one q (the solvers' case, several times a frame): the
    same chain in 3 x 3 products, without the trajectory form's broadcasting (5 x faster)."""
    r_pt = rot_zxy(q[6], q[7], q[8])
    r_ts = axis_angle_matrix(model.knee_axis_thigh, -(q[9] - model.knee_ref_rad))
    r_ts = r_ts @ model.R0_thigh_shank
    r_sf = axis_angle_matrix(model.ankle_axis_shank, q[10] - model.ankle_ref_rad)
    r_sf = r_sf @ model.R0_shank_foot
    poses = np.empty((4, 4, 4))
    poses[0] = _transform(rotvec_to_matrix(q[3:6]), q[0:3])
    poses[1] = poses[0] @ _transform(r_pt, model.hip_in_pelvis_m - r_pt @ model.hip_in_thigh_m)
    poses[2] = poses[1] @ _transform(r_ts, model.knee_in_thigh_m - r_ts @ model.knee_in_shank_m)
    poses[3] = poses[2] @ _transform(r_sf, model.ankle_in_shank_m - r_sf @ model.ankle_in_foot_m)
    return poses


def left_thigh_pose(model: ArticulatedModel, T_camera_pelvis: np.ndarray,
                    left_hip_rad: np.ndarray) -> np.ndarray:  # fmt: skip
    """``T_camera_left_thigh`` (4, 4) for the pelvis pose (4, 4) and the left hip's Cardan
    angles (3,) ``R_pelvis_left_thigh = Rz Rx Ry`` (0 at the scan pose), rotating about LHJC
    (the left thigh's origin). Requires ``model.left_thigh``."""
    T0 = left_thigh_rest(model)
    a = np.asarray(left_hip_rad, float)
    R = T0[:3, :3] @ rot_zxy(a[0], a[1], a[2])
    return np.asarray(T_camera_pelvis, float) @ make_transform(R, T0[:3, 3])


def left_thigh_rest(model: ArticulatedModel) -> np.ndarray:
    """``T_pelvis_left_thigh`` (4, 4) at the scan pose (left hip angles 0). Requires
    ``model.left_thigh``."""
    assert model.left_thigh is not None
    return invert_transform(model.segments[0].T_scan_segment) @ model.left_thigh.T_scan_segment


def marker_positions(
    model: ArticulatedModel, poses: np.ndarray
) -> tuple[tuple[str, ...], np.ndarray]:
    """Every marker carried by the segments, moved rigidly by the segment poses.

    poses : (4, 4, 4) or (T, 4, 4, 4) from :func:`forward_kinematics`.
    Returns (names, positions (M, 3) or (T, M, 3)) in the poses' frame.
    """
    poses = np.asarray(poses, float)
    names: list[str] = []
    chunks = []
    for k, seg in enumerate(model.segments):
        if not seg.landmarks_m:
            continue
        local = np.stack(list(seg.landmarks_m.values()))
        chunks.append(transform_points(poses[..., k, :, :], local))
        names.extend(seg.landmarks_m)
    return tuple(names), np.concatenate(chunks, axis=-2)


def relative_scan_pose(model: ArticulatedModel) -> np.ndarray:
    """``T_pelvis_segment`` at the scan pose for every segment, (4, 4, 4)."""
    T_scan = np.stack([s.T_scan_segment for s in model.segments])
    return invert_transform(T_scan[0]) @ T_scan
