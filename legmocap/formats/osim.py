"""The subject-specific single-leg OpenSim model (``model.osim``) and its coordinates.

The model is generated from the tracked :class:`~legmocap.models.articulated.ArticulatedModel`
so that OpenSim reproduces the tracked segment poses exactly
(research notes ``opensim-anybody.md`` §4.1, "route A"):

Bodies (frames of ``docs/conventions.md``, axes X anterior, Y up/proximal, Z right)

============  ======================  ==================================================
body          segment                 origin
============  ======================  ==================================================
``pelvis``    pelvis                  mid-ASIS
``femur_r``   thigh                   RHJC
``tibia_r``   shank                   RAJC (as conventions.md; the knee is at +Y)
``calcn_r``   foot                    RAJC (foot axes: X heel to toes)
============  ======================  ==================================================

Joints (at the tracked model's joint centres) and coordinates (radians and metres inside
OpenSim, degrees in the MOT):

- ``ground_pelvis`` (CustomJoint): ``R = Rz(pelvis_tilt) Rx(pelvis_list) Ry(pelvis_rotation)``
  then ``pelvis_tx/ty/tz``, the pelvis origin (mid-ASIS) in ground (the lab frame).
- ``hip_r`` (CustomJoint, body-fixed Z-X-Y): ``R_pelvis_femur = Rz(hip_flexion_r)
  Rx(hip_adduction_r) Ry(hip_rotation_r)``: exactly the ISB / Grood-Suntay hip angles of
  conventions.md (flexion, adduction, internal rotation positive).
- ``knee_r`` (PinJoint) about the tracked model's knee hinge axis (RKNE-RKNM at the scan),
  joint frames' Z = -hinge axis so that ``knee_angle_r`` > 0 is **flexion** (as Rajagopal
  and Grood-Suntay; gait2392's sign is the opposite). ``knee_angle_r`` is the tracked
  model's hinge coordinate q[9]: 0 at full extension (thigh and shank frames aligned up to
  the obliquity of the hinge axis); it differs from the reported Grood-Suntay knee flexion
  only by that obliquity (a few tenths of a degree).
- ``ankle_r`` (PinJoint) about the ankle hinge axis (RANK-RANM), ``ankle_angle_r`` > 0 is
  dorsiflexion; it is q[10], 0 with the foot's X axis at right angles to the shank's Y.

Masses, centres of mass and radii of gyration: de Leva (1996) J Biomech 29:1223-1230, male
fractions (pelvis: the lower trunk "LPT" segment); approximate, for display and rough
dynamics only. Display geometry: each segment's scanned surface, reconstructed as a
triangle mesh, one Wavefront ``.obj`` per body in ``Geometry/`` beside the model (OpenSim
searches ``<model dir>/Geometry``). Markers: every TRC marker on the body that carries it.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.errors import ExportError
from legmocap.formats.atomic import atomic_path, atomic_write_text
from legmocap.geometry.rotations import (
    axis_angle_matrix,
    euler_zxy,
    invert_transform,
    make_transform,
    transform_points,
    unit,
)
from legmocap.models.articulated import SEGMENTS, ArticulatedModel, forward_kinematics

__all__ = [
    "BODY_NAMES",
    "COORDINATES",
    "GAIT2392_COORDINATES",
    "OsimLeg",
    "osim_leg",
    "body_poses",
    "opensim_coordinates",
    "gait2392_coordinates",
    "to_mot_units",
    "write_osim",
    "write_obj",
]

_log = logging.getLogger(__name__)

#: OpenSim body name of each segment.
BODY_NAMES: dict[str, str] = {
    "pelvis": "pelvis", "thigh": "femur_r", "shank": "tibia_r", "foot": "calcn_r",
}  # fmt: skip
#: The 11 coordinates of model.osim, in MOT column order.
COORDINATES: tuple[str, ...] = (
    "pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz",
    "hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
)  # fmt: skip
#: gait2392's names for the same columns (signs differ for the knee).
GAIT2392_COORDINATES: tuple[str, ...] = COORDINATES
_TRANSLATIONS = ("pelvis_tx", "pelvis_ty", "pelvis_tz")
#: (lower, upper) range of each coordinate (rad or m); none is clamped.
_RANGES: dict[str, tuple[float, float]] = {
    "pelvis_tilt": (-np.pi, np.pi), "pelvis_list": (-np.pi, np.pi),
    "pelvis_rotation": (-np.pi, np.pi), "pelvis_tx": (-10.0, 10.0), "pelvis_ty": (-3.0, 5.0),
    "pelvis_tz": (-10.0, 10.0), "hip_flexion_r": (-0.7, 2.4), "hip_adduction_r": (-0.9, 0.7),
    "hip_rotation_r": (-1.0, 1.0), "knee_angle_r": (-0.3, 2.6), "ankle_angle_r": (-1.2, 0.9),
}  # fmt: skip
#: gait2392 pelvis origin in its pelvis frame relative to mid-ASIS (research notes §3.3).
_GAIT2392_PELVIS_FROM_MID_ASIS_M = np.array([-0.02, -0.03, 0.0])

# de Leva (1996), male: mass fraction, CoM fraction from the proximal end, radii of gyration
# (sagittal, transverse, longitudinal) as fractions of the segment length.
_DE_LEVA = {
    "pelvis": (0.1117, 0.6115, (0.615, 0.551, 0.587)),
    "thigh": (0.1416, 0.4095, (0.329, 0.329, 0.149)),
    "shank": (0.0433, 0.4459, (0.255, 0.249, 0.103)),
    "foot": (0.0137, 0.4415, (0.257, 0.245, 0.124)),
}
_PELVIS_LENGTH_M = 0.1457  # de Leva's mean LPT length (omphalion to mid hip centres)


@dataclass(frozen=True)
class OsimLeg:
    """The OpenSim model's geometry, derived from an ArticulatedModel (metres, radians).

    T_segment_body : (4, 4, 4) each OpenSim body frame in its tracked segment's frame;
    joint locations are in body frames: hip_in_pelvis, hip_in_femur, knee_in_femur,
    knee_in_tibia, ankle_in_tibia, ankle_in_calcn (3,); R_knee_parent / R_knee_child and
    R_ankle_parent / R_ankle_child (3, 3): the PinJoint frames' orientations in the parent
    and child bodies; markers : name -> (body name, (3,) location in that body);
    segment_lengths_m : segment -> length used for the inertia.
    """

    T_segment_body: np.ndarray
    hip_in_pelvis: np.ndarray
    hip_in_femur: np.ndarray
    knee_in_femur: np.ndarray
    knee_in_tibia: np.ndarray
    ankle_in_tibia: np.ndarray
    ankle_in_calcn: np.ndarray
    R_knee_parent: np.ndarray
    R_knee_child: np.ndarray
    R_ankle_parent: np.ndarray
    R_ankle_child: np.ndarray
    markers: dict[str, tuple[str, np.ndarray]]
    segment_lengths_m: dict[str, float]
    foot_heel_toe_body: tuple[np.ndarray, np.ndarray]


def _orth(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return unit(v - (v @ axis) * axis)


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """A proper rotation whose third column is the unit vector z."""
    z = unit(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = _orth(helper, z)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def _local_points(model: ArticulatedModel) -> dict[str, dict[str, np.ndarray]]:
    """segment -> name -> (3,) every landmark and joint centre in that segment's frame."""
    T_scan = {s.name: s.T_scan_segment for s in model.segments}
    scan = {}
    for s in model.segments:
        for k, v in s.landmarks_m.items():
            scan[k] = transform_points(s.T_scan_segment, np.asarray(v, float)[None])[0]
    out = {}
    for seg in SEGMENTS:
        Ti = invert_transform(T_scan[seg])
        local = {k: transform_points(Ti, v[None])[0] for k, v in scan.items()}
        own = model.segment(seg).landmarks_m
        local.update({k: np.asarray(v, float) for k, v in own.items()})
        out[seg] = local
    out["pelvis"]["RHJC"] = np.asarray(model.hip_in_pelvis_m, float)
    out["thigh"]["RHJC"] = np.asarray(model.hip_in_thigh_m, float)
    out["thigh"]["RKJC"] = np.asarray(model.knee_in_thigh_m, float)
    out["shank"]["RKJC"] = np.asarray(model.knee_in_shank_m, float)
    out["shank"]["RAJC"] = np.asarray(model.ankle_in_shank_m, float)
    out["foot"]["RAJC"] = np.asarray(model.ankle_in_foot_m, float)
    return out


def osim_leg(model: ArticulatedModel) -> OsimLeg:
    """Body frames, joint frames and markers of model.osim for a tracked model."""
    p = _local_points(model)
    try:
        pv = p["pelvis"]
        z = unit(pv["RASI"] - pv["LASI"])
        mid_asis = 0.5 * (pv["RASI"] + pv["LASI"])
        x = _orth(mid_asis - 0.5 * (pv["RPSI"] + pv["LPSI"]), z)
        R_pelvis = np.stack([x, np.cross(z, x), z], -1)
        th = p["thigh"]
        y = unit(th["RHJC"] - th["RKJC"])
        z = _orth(th["RKNE"] - th["RKNM"], y)
        R_thigh = np.stack([np.cross(y, z), y, z], -1)
        sh = p["shank"]
        y = unit(sh["RKJC"] - sh["RAJC"])
        z = _orth(sh["RANK"] - sh["RANM"], y)
        R_shank = np.stack([np.cross(y, z), y, z], -1)
        ft = p["foot"]
        mid_mt = 0.5 * (ft["RMT1"] + ft["RMT5"])
        x = unit(mid_mt - ft["RHEE"])
        z = _orth(ft["RMT5"] - ft["RMT1"], x)
        R_foot = np.stack([x, np.cross(z, x), z], -1)
    except KeyError as exc:
        raise ExportError(f"model.osim: the tracked model lacks landmark {exc}") from None
    T_seg_body = np.stack(
        [
            make_transform(R_pelvis, mid_asis),
            make_transform(R_thigh, th["RHJC"]),
            make_transform(R_shank, sh["RAJC"]),
            make_transform(R_foot, ft["RAJC"]),
        ]
    )
    inv = invert_transform(T_seg_body)

    def body(k: int, v: np.ndarray) -> np.ndarray:
        return transform_points(inv[k], np.asarray(v, float)[None])[0]

    # PinJoints: R_femur_tibia = P Rz(theta) C^T must equal the tracked
    # B_t^T axis(a, -(theta - ref)) R0 B_s (B = body frames in segment frames).
    a_knee = unit(np.asarray(model.knee_axis_thigh, float))
    P_seg = _frame_with_z(-a_knee)
    C_seg = model.R0_thigh_shank.T @ axis_angle_matrix(a_knee, -model.knee_ref_rad) @ P_seg
    a_ankle = unit(np.asarray(model.ankle_axis_shank, float))
    Pa_seg = _frame_with_z(a_ankle)
    Ca_seg = model.R0_shank_foot.T @ axis_angle_matrix(a_ankle, model.ankle_ref_rad) @ Pa_seg
    markers: dict[str, tuple[str, np.ndarray]] = {}
    for k, seg in enumerate(model.segments):
        for name, v in seg.landmarks_m.items():
            markers[name] = (BODY_NAMES[seg.name], body(k, v))
    lengths = {
        "pelvis": _PELVIS_LENGTH_M,
        "thigh": float(np.linalg.norm(th["RHJC"] - th["RKJC"])),
        "shank": float(np.linalg.norm(sh["RKJC"] - sh["RAJC"])),
        "foot": float(np.linalg.norm(mid_mt - ft["RHEE"])),
    }
    return OsimLeg(
        T_segment_body=T_seg_body,
        hip_in_pelvis=body(0, model.hip_in_pelvis_m),
        hip_in_femur=body(1, model.hip_in_thigh_m),
        knee_in_femur=body(1, model.knee_in_thigh_m),
        knee_in_tibia=body(2, model.knee_in_shank_m),
        ankle_in_tibia=body(2, model.ankle_in_shank_m),
        ankle_in_calcn=body(3, model.ankle_in_foot_m),
        R_knee_parent=R_thigh.T @ P_seg,
        R_knee_child=R_shank.T @ C_seg,
        R_ankle_parent=R_shank.T @ Pa_seg,
        R_ankle_child=R_foot.T @ Ca_seg,
        markers=markers,
        segment_lengths_m=lengths,
        foot_heel_toe_body=(body(3, ft["RHEE"]), body(3, mid_mt)),
    )


def body_poses(leg: OsimLeg, T_lab_segments: np.ndarray) -> np.ndarray:
    """OpenSim body poses in the lab, (..., 4, 4, 4), from tracked segment poses."""
    return np.asarray(T_lab_segments, float) @ leg.T_segment_body


def opensim_coordinates(
    model: ArticulatedModel, leg: OsimLeg, q: np.ndarray, T_lab_camera: np.ndarray
) -> np.ndarray:
    """The 11 coordinates of model.osim (radians, metres), (T, 11) in ``COORDINATES`` order.

    q : (T, 11) tracked coordinates (camera frame); T_lab_camera : (4, 4). Posing model.osim
    at these values puts every body exactly on ``T_lab_camera @ forward_kinematics(q)``.
    Rows of q with NaN give NaN rows. Rotations are unwrapped over time.
    """
    q = np.atleast_2d(np.asarray(q, float))
    ok = np.all(np.isfinite(q), axis=1)
    poses = np.full((len(q), 4, 4, 4), np.nan)
    if ok.any():
        poses[ok] = np.asarray(T_lab_camera, float) @ forward_kinematics(model, q[ok])
    B = body_poses(leg, poses)
    R_p, R_f = B[:, 0, :3, :3], B[:, 1, :3, :3]
    tilt, lst, rot = euler_zxy(R_p)
    hf, ha, hr = euler_zxy(np.swapaxes(R_p, -1, -2) @ R_f)
    out = np.column_stack([tilt, lst, rot, B[:, 0, :3, 3], hf, ha, hr, q[:, 9], q[:, 10]])
    out[~ok] = np.nan
    return _unwrap_rotations(out, ok)


def gait2392_coordinates(T_lab_pelvis: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """The same motion in gait2392's coordinates (radians, metres), (T, 11).

    T_lab_pelvis : (T, 4, 4) the ISB pelvis frame (origin mid-ASIS) in the lab;
    angles_rad : (T, 5) the reported angles (``ANGLES`` order). gait2392's pelvis origin is
    2 cm posterior and 3 cm inferior of mid-ASIS; its knee_angle_r is **minus** flexion;
    ankle_angle_r ~ dorsiflexion (gait2392's ankle axis is oblique).
    """
    T = np.asarray(T_lab_pelvis, float)
    a = np.asarray(angles_rad, float)
    tilt, lst, rot = euler_zxy(T[:, :3, :3])
    origin = T[:, :3, 3] + np.einsum("tij,j->ti", T[:, :3, :3], _GAIT2392_PELVIS_FROM_MID_ASIS_M)
    out = np.column_stack([tilt, lst, rot, origin, a[:, 0], a[:, 1], a[:, 2], -a[:, 3], a[:, 4]])
    ok = np.all(np.isfinite(out), axis=1)
    out[~ok] = np.nan
    return _unwrap_rotations(out, ok)


def _unwrap_rotations(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    out = values.copy()
    rot = [i for i, c in enumerate(COORDINATES) if c not in _TRANSLATIONS]
    if ok.sum() > 1:
        out[np.ix_(ok, rot)] = np.unwrap(values[np.ix_(ok, rot)], axis=0)
    return out


def to_mot_units(values: np.ndarray, labels: tuple[str, ...] = COORDINATES) -> np.ndarray:
    """Radians to degrees for every rotational column (translations stay metres)."""
    out = np.array(values, float, copy=True)
    for i, c in enumerate(labels):
        if c not in _TRANSLATIONS:
            out[:, i] = np.degrees(out[:, i])
    return out


# ----------------------------------------------------------------------------- meshes
def surface_mesh(points_m: np.ndarray, normals: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh (vertices (n, 3), triangles (m, 3) int) of a scanned segment surface.

    Screened Poisson reconstruction (Kazhdan & Hoppe 2013, Open3D) when normals are given,
    trimmed of its least supported vertices; the convex hull otherwise or if it fails.
    """
    pts = np.asarray(points_m, float)
    if len(pts) < 4:
        raise ExportError("model.osim: a segment has fewer than 4 surface points")
    if normals is not None and len(pts) >= 50:
        try:
            import open3d as o3d

            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                # one thread: multi-threaded Poisson gives different triangles every run
                mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
                    pc, depth=6, linear_fit=True, n_threads=1
                )
            dens = np.asarray(dens)
            if len(dens):
                mesh.remove_vertices_by_mask(dens < np.quantile(dens, 0.1))
            v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
            if len(f) >= 4 and np.all(np.isfinite(v)):
                return v, f
        except (ImportError, RuntimeError, ValueError) as exc:
            _log.debug("Poisson reconstruction failed (%s); using the convex hull", exc)
    from scipy.spatial import ConvexHull

    hull = ConvexHull(pts)
    used = np.unique(hull.simplices)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    return pts[used], remap[hull.simplices]


def write_obj(path: str | Path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """A Wavefront .obj (vertices in metres, 1-based faces), atomically."""
    lines = [f"# legmocap segment surface, metres, body frame ({len(triangles)} triangles)"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(vertices, float)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(triangles, int)]
    atomic_write_text(path, "\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- XML
def _xyz_body_fixed(r: np.ndarray) -> np.ndarray:
    """Angles (a, b, c) with R = Rx(a) Ry(b) Rz(c) (OpenSim's ``orientation`` property)."""
    b = np.arcsin(np.clip(r[0, 2], -1.0, 1.0))
    a = np.arctan2(-r[1, 2], r[2, 2])
    c = np.arctan2(-r[0, 1], r[0, 0])
    return np.array([a, b, c])


def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in np.asarray(v, float).ravel())


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    e = ET.SubElement(parent, tag, attrib)
    if text is not None:
        e.text = text
    return e


def _offset_frame(parent: ET.Element, name: str, socket_parent: str, loc, rot) -> None:
    f = _sub(parent, "PhysicalOffsetFrame", name=name)
    _sub(f, "socket_parent", socket_parent)
    _sub(f, "translation", _vec(loc))
    _sub(f, "orientation", _vec(_xyz_body_fixed(rot)))


def _coordinate(parent: ET.Element, name: str, default: float) -> None:
    c = _sub(parent, "Coordinate", name=name)
    _sub(c, "default_value", repr(float(default)))
    _sub(c, "range", _vec(_RANGES[name]))
    _sub(c, "clamped", "false")
    _sub(c, "locked", "false")


def _transform_axis(st: ET.Element, name: str, coord: str | None, axis) -> None:
    ta = _sub(st, "TransformAxis", name=name)
    _sub(ta, "coordinates", coord or "")
    _sub(ta, "axis", _vec(axis))
    if coord:
        lf = _sub(ta, "LinearFunction", name="function")
        _sub(lf, "coefficients", "1 0")
    else:
        cf = _sub(ta, "Constant", name="function")
        _sub(cf, "value", "0")


def _custom_joint(
    objects: ET.Element, name: str, parent: str, child: str, loc_p, loc_c,
    rotations: list[tuple[str, tuple]], translations: list[tuple[str, tuple]],
    defaults: dict[str, float],
) -> None:  # fmt: skip
    j = _sub(objects, "CustomJoint", name=name)
    _sub(j, "socket_parent_frame", f"{parent}_offset")
    _sub(j, "socket_child_frame", f"{child}_offset")
    coords = _sub(j, "coordinates")
    for c, _ in rotations + translations:
        _coordinate(coords, c, defaults.get(c, 0.0))
    frames = _sub(j, "frames")
    _offset_frame(frames, f"{parent}_offset", "/ground" if parent == "ground" else
                  f"/bodyset/{parent}", loc_p, np.eye(3))  # fmt: skip
    _offset_frame(frames, f"{child}_offset", f"/bodyset/{child}", loc_c, np.eye(3))
    st = _sub(j, "SpatialTransform")
    axes = [(0, 0, 1), (1, 0, 0), (0, 1, 0)]
    for i in range(3):
        coord, axis = rotations[i] if i < len(rotations) else (None, axes[i])
        _transform_axis(st, f"rotation{i + 1}", coord, axis)
    for i in range(3):
        default_axis = [(1, 0, 0), (0, 1, 0), (0, 0, 1)][i]
        coord, axis = translations[i] if i < len(translations) else (None, default_axis)
        _transform_axis(st, f"translation{i + 1}", coord, axis)


def _pin_joint(objects, name, parent, child, loc_p, rot_p, loc_c, rot_c, coord, default):
    j = _sub(objects, "PinJoint", name=name)
    _sub(j, "socket_parent_frame", f"{parent}_offset")
    _sub(j, "socket_child_frame", f"{child}_offset")
    coords = _sub(j, "coordinates")
    _coordinate(coords, coord, default)
    frames = _sub(j, "frames")
    _offset_frame(frames, f"{parent}_offset", f"/bodyset/{parent}", loc_p, rot_p)
    _offset_frame(frames, f"{child}_offset", f"/bodyset/{child}", loc_c, rot_c)


def _mass_properties(leg: OsimLeg, seg: str, body_mass_kg: float):
    frac, com_frac, (r_sag, r_trans, r_long) = _DE_LEVA[seg]
    m = frac * body_mass_kg
    length = leg.segment_lengths_m[seg]
    if seg == "pelvis":
        com = leg.hip_in_pelvis * np.array([1.0, 1.0, 0.0])
        com = com + np.array([0.0, (1.0 - com_frac) * length, 0.0])
        inertia = m * (np.array([r_sag, r_long, r_trans]) * length) ** 2
    elif seg == "thigh":
        com = com_frac * leg.knee_in_femur
        inertia = m * (np.array([r_sag, r_long, r_trans]) * length) ** 2
    elif seg == "shank":
        com = leg.knee_in_tibia + com_frac * (leg.ankle_in_tibia - leg.knee_in_tibia)
        inertia = m * (np.array([r_sag, r_long, r_trans]) * length) ** 2
    else:
        heel, toe = leg.foot_heel_toe_body
        com = heel + com_frac * (toe - heel)
        inertia = m * (np.array([r_long, r_sag, r_trans]) * length) ** 2
    return m, com, np.r_[inertia, 0.0, 0.0, 0.0]


def write_osim(
    path: str | Path,
    model: ArticulatedModel,
    body_mass_kg: float,
    *,
    name: str = "legmocap_right_leg",
    default_values: dict[str, float] | None = None,
    geometry: bool = True,
) -> list[Path]:
    """Write model.osim (and its meshes in ``Geometry/`` beside it), atomically.

    body_mass_kg : the subject's whole-body mass (de Leva fractions give the segments');
    default_values : coordinate name -> default (rad or m), e.g. the first frame of a
    trial; joint defaults otherwise come from the scan pose. Returns the files written.
    """
    path = Path(path)
    if not (np.isfinite(body_mass_kg) and body_mass_kg > 0):
        raise ExportError(f"{path}: body mass must be positive, got {body_mass_kg}")
    leg = osim_leg(model)
    defaults = {
        "pelvis_ty": 0.9,
        "hip_flexion_r": float(model.q_scan[6]),
        "hip_adduction_r": float(model.q_scan[7]),
        "hip_rotation_r": float(model.q_scan[8]),
        "knee_angle_r": float(model.q_scan[9]),
        "ankle_angle_r": float(model.q_scan[10]),
    }
    defaults.update(default_values or {})
    written: list[Path] = []
    mesh_files: dict[str, str] = {}
    if geometry:
        gdir = path.parent / "Geometry"
        gdir.mkdir(exist_ok=True)
        for k, seg in enumerate(model.segments):
            body = BODY_NAMES[seg.name]
            local = transform_points(invert_transform(leg.T_segment_body[k]), seg.points_m)
            nrm = None if seg.normals is None else seg.normals @ leg.T_segment_body[k, :3, :3]
            v, f = surface_mesh(local, nrm)
            mesh_path = gdir / f"legmocap_{body}.obj"
            write_obj(mesh_path, v, f)
            mesh_files[body] = mesh_path.name
            written.append(mesh_path)

    doc = ET.Element("OpenSimDocument", Version="40600")
    m = _sub(doc, "Model", name=name)
    _sub(m, "credits", "legmocap: subject-specific single-leg model from a depth scan")
    _sub(m, "publications", "Masses: de Leva P (1996) J Biomech 29:1223-1230.")
    _sub(m, "length_units", "meters")
    _sub(m, "force_units", "N")
    _sub(m, "gravity", "0 -9.80665 0")
    bodies = _sub(_sub(m, "BodySet", name="bodyset"), "objects")
    for seg in SEGMENTS:
        body = BODY_NAMES[seg]
        mass, com, inertia = _mass_properties(leg, seg, body_mass_kg)
        b = _sub(bodies, "Body", name=body)
        if body in mesh_files:
            geom = _sub(b, "attached_geometry")
            mesh = _sub(geom, "Mesh", name=f"{body}_surface")
            _sub(mesh, "socket_frame", "..")
            appearance = _sub(mesh, "Appearance")
            _sub(appearance, "opacity", "0.8")
            _sub(appearance, "color", "0.9 0.75 0.6")
            _sub(mesh, "mesh_file", mesh_files[body])
        _sub(b, "mass", repr(float(mass)))
        _sub(b, "mass_center", _vec(com))
        _sub(b, "inertia", _vec(inertia))
    joints = _sub(_sub(m, "JointSet", name="jointset"), "objects")
    _custom_joint(
        joints, "ground_pelvis", "ground", "pelvis", np.zeros(3), np.zeros(3),
        [("pelvis_tilt", (0, 0, 1)), ("pelvis_list", (1, 0, 0)), ("pelvis_rotation", (0, 1, 0))],
        [("pelvis_tx", (1, 0, 0)), ("pelvis_ty", (0, 1, 0)), ("pelvis_tz", (0, 0, 1))],
        defaults,
    )  # fmt: skip
    _custom_joint(
        joints, "hip_r", "pelvis", "femur_r", leg.hip_in_pelvis, leg.hip_in_femur,
        [("hip_flexion_r", (0, 0, 1)), ("hip_adduction_r", (1, 0, 0)),
         ("hip_rotation_r", (0, 1, 0))], [], defaults,
    )  # fmt: skip
    _pin_joint(
        joints,
        "knee_r",
        "femur_r",
        "tibia_r",
        leg.knee_in_femur,
        leg.R_knee_parent,
        leg.knee_in_tibia,
        leg.R_knee_child,
        "knee_angle_r",
        defaults["knee_angle_r"],
    )
    _pin_joint(joints, "ankle_r", "tibia_r", "calcn_r", leg.ankle_in_tibia, leg.R_ankle_parent,
               leg.ankle_in_calcn, leg.R_ankle_child, "ankle_angle_r",
               defaults["ankle_angle_r"])  # fmt: skip
    markers = _sub(_sub(m, "MarkerSet", name="markerset"), "objects")
    for mname, (body, loc) in leg.markers.items():
        mk = _sub(markers, "Marker", name=mname)
        _sub(mk, "socket_parent_frame", f"/bodyset/{body}")
        _sub(mk, "location", _vec(loc))
        _sub(mk, "fixed", "true")
    ET.indent(doc, space="\t")
    with atomic_path(path) as tmp:
        ET.ElementTree(doc).write(tmp, encoding="UTF-8", xml_declaration=True)
    written.insert(0, path)
    return written
