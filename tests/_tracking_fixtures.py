"""A synthetic articulated leg and synthetic depth clouds for the tracking tests.

The leg is made of sampled ellipsoids and tapered elliptic cylinders (not a real body), with
the landmarks of the vocabulary, in a scan frame that is a camera looking at the subject's
right side from 1.5 m. ``render_cloud`` moves a dense sample of the same surfaces by
``forward_kinematics`` at a known q, z-buffers it into a Kinect v2 depth image (so only the
camera-facing surface is kept) and returns a ProcessedCloud-like object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics
from legmocap.geometry.rotations import (
    invert_transform,
    make_transform,
    matrix_to_rotvec,
    transform_points,
    unit,
)
from legmocap.kinematics.angles import segment_frames
from legmocap.kinematics.landmarks import harrington_rhjc
from legmocap.models.articulated import (
    ArticulatedModel,
    CutPlane,
    Segment,
    forward_kinematics,
    left_thigh_pose,
)
from legmocap.models.build import kinematic_chain

try:  # E1's ProcessedCloud when it exists; the tracker only reads these five fields
    from legmocap.preprocess.cloud import ProcessedCloud  # type: ignore
except ImportError:  # pragma: no cover - until legmocap.preprocess.cloud exists

    @dataclass(frozen=True)
    class ProcessedCloud:  # type: ignore[no-redef]
        points_m: np.ndarray
        normals: np.ndarray | None
        depth_m: np.ndarray
        foreground: np.ndarray
        time_s: float


INTRINSICS: CameraIntrinsics = KINECT_V2_DEPTH
#: camera looks at the subject's right side: subject X (anterior) = camera x,
#: subject Y (up) = camera -y, subject Z (right) = camera -z
R_CAM_SUBJECT = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])


def _ellipsoid(centre, axes, spacing_m, rng):
    a, b, c = axes
    area = 4 * np.pi * ((a * b) ** 1.6 + (a * c) ** 1.6 + (b * c) ** 1.6) ** (1 / 1.6) / 3
    n = int(area / spacing_m**2)
    v = unit(rng.normal(size=(4 * n, 3)))
    p = v * np.array(axes)
    g = unit(p / np.array(axes) ** 2)
    # thin by the surface-area element so the density is about uniform
    keep_p = np.linalg.norm(v * np.array([b * c, a * c, a * b]), axis=1)
    keep = rng.random(len(p)) < keep_p / keep_p.max()
    p, g = p[keep][:n], g[keep][:n]
    return p + np.asarray(centre), g


def _union(a, b):
    """Points of two closed surfaces that lie outside the other one (approximately)."""
    return np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]])


def _frustum(p0, p1, r0, r1, spacing_m, rng, bulge=(0.0, 0.0)):
    """Tapered elliptic cylinder from p0 to p1 along subject Y; radii (rx, rz) at each end.

    bulge (amplitude_m, angle_rad): a smooth bump in the cross-section (muscle belly) that
    breaks the rotational symmetry about the long axis.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = np.linalg.norm(p1 - p0)
    mean_r = 0.25 * (sum(r0) + sum(r1))
    n = int(2 * np.pi * mean_r * length / spacing_m**2)
    t = rng.random(n)
    th = rng.random(n) * 2 * np.pi
    rx = r0[0] + (r1[0] - r0[0]) * t
    rz = r0[1] + (r1[1] - r0[1]) * t
    amp, ang = bulge
    bump = 1 + amp * np.exp(-(((th - ang + np.pi) % (2 * np.pi) - np.pi) ** 2) / 0.5) * np.sin(
        np.pi * t
    )
    x = rx * bump * np.cos(th)
    z = rz * bump * np.sin(th)
    centre = p0 + np.outer(t, p1 - p0)
    pts = centre + np.column_stack([x, np.zeros(n), z])
    nrm = unit(np.column_stack([np.cos(th) / rx, np.zeros(n), np.sin(th) / rz]))
    return pts, nrm


def _subject_surfaces(scale: float, spacing_m: float, rng) -> tuple[dict, dict]:
    """Surfaces (name -> points, normals) and landmarks in the subject frame (metres)."""
    s = scale
    lm = {
        "RASI": np.array([0.0, 0.0, 0.12]) * s,
        "LASI": np.array([0.0, 0.0, -0.12]) * s,
        "RPSI": np.array([-0.16, 0.02, 0.045]) * s,
        "LPSI": np.array([-0.16, 0.02, -0.045]) * s,
    }
    hjc = harrington_rhjc(lm)
    kjc = hjc + np.array([0.0, -0.42, 0.0]) * s
    ajc = kjc + np.array([0.0, -0.40, 0.0]) * s
    lm.update(
        RKNE=kjc + np.array([0, 0, 0.045]) * s,
        RKNM=kjc - np.array([0, 0, 0.045]) * s,
        RANK=ajc + np.array([0, 0, 0.035]) * s,
        RANM=ajc - np.array([0, 0, 0.035]) * s,
        RHEE=ajc + np.array([-0.06, -0.05, 0.0]) * s,
        RMT1=ajc + np.array([0.14, -0.07, -0.03]) * s,
        RMT5=ajc + np.array([0.13, -0.07, 0.035]) * s,
    )
    surf = {
        "pelvis": _union(
            _frustum(np.array([-0.05, -0.12, 0.0]) * s, np.array([-0.05, 0.07, 0.0]) * s,
                     np.array([0.13, 0.17]) * s, np.array([0.12, 0.15]) * s, spacing_m, rng,
                     bulge=(0.15, np.pi)),
            _ellipsoid(hjc + np.array([-0.09, 0.0, -0.03]) * s, np.array([0.07, 0.09, 0.08]) * s,
                       spacing_m, rng),
        ),
        "thigh": _frustum(hjc + np.array([0.0, 0.0, 0.01]) * s, kjc + np.array([0.005, 0, 0]) * s,
                          np.array([0.085, 0.08]) * s, np.array([0.055, 0.05]) * s, spacing_m, rng,
                          bulge=(0.12, 0.3)),
        "shank": _frustum(kjc, ajc, np.array([0.055, 0.05]) * s, np.array([0.03, 0.03]) * s,
                          spacing_m, rng, bulge=(0.25, np.pi)),
        "foot": _ellipsoid(ajc + np.array([0.05, -0.045, 0.0]) * s,
                           np.array([0.12, 0.04, 0.045]) * s,
                           spacing_m, rng),
        # the other thigh: the right one mirrored about the midsagittal plane (z -> -z)
        "left_thigh": _frustum(hjc * [1, 1, -1] + np.array([0.0, 0.0, -0.01]) * s,
                               kjc * [1, 1, -1] + np.array([0.005, 0, 0]) * s,
                               np.array([0.085, 0.08]) * s, np.array([0.055, 0.05]) * s,
                               spacing_m, rng, bulge=(0.12, -0.3)),
    }  # fmt: skip
    return surf, lm


def _tp(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return T[:3, :3] @ p + T[:3, 3]


def make_model(scale: float = 1.0, spacing_m: float = 0.003, seed: int = 0,
               depth_m: float = 1.5, left_thigh: bool = False,
               ) -> tuple[ArticulatedModel, dict]:  # fmt: skip
    """A synthetic ArticulatedModel in its scan pose (scan frame = camera frame).

    Returns (model, dense) where dense maps segment name -> (points, normals) in the
    segment frame sampled at 1.5 mm, for rendering clouds of the same surfaces (the left
    thigh's always: ``render_cloud`` draws it when the model has it, ``left_thigh``).
    """
    rng = np.random.default_rng(seed)
    surf, lm = _subject_surfaces(scale, spacing_m, rng)
    dense_s, _ = _subject_surfaces(scale, 0.0015, np.random.default_rng(seed + 1))
    T_cam_subj = make_transform(R_CAM_SUBJECT, np.array([0.0, -0.30, depth_m + 0.12 * scale]))
    lm_c = {k: _tp(T_cam_subj, v) for k, v in lm.items()}
    frames = segment_frames(lm_c, use_given_centres=False)
    hjc = harrington_rhjc(lm_c)
    kjc = 0.5 * (lm_c["RKNE"] + lm_c["RKNM"])
    ajc = 0.5 * (lm_c["RANK"] + lm_c["RANM"])
    mid_mt = 0.5 * (lm_c["RMT1"] + lm_c["RMT5"])
    origins = {
        "pelvis": 0.5 * (lm_c["RASI"] + lm_c["LASI"]),
        "thigh": 0.5 * (hjc + kjc),
        "shank": 0.5 * (kjc + ajc),
        "foot": 0.5 * (ajc + mid_mt),
    }
    T = {k: make_transform(frames[k], origins[k]) for k in frames}
    lhjc = _tp(T_cam_subj, harrington_rhjc(lm) * [1, 1, -1])
    lkjc = _tp(T_cam_subj, (0.5 * (lm["RKNE"] + lm["RKNM"])) * [1, 1, -1])
    T["left_thigh"] = make_transform(frames["pelvis"], lhjc)
    carried = {
        "pelvis": {k: lm_c[k] for k in ("RASI", "LASI", "RPSI", "LPSI")} | {"RHJC": hjc},
        "thigh": {"RKNE": lm_c["RKNE"], "RKNM": lm_c["RKNM"], "RKJC": kjc},
        "shank": {"RANK": lm_c["RANK"], "RANM": lm_c["RANM"], "RAJC": ajc},
        "foot": {k: lm_c[k] for k in ("RHEE", "RMT1", "RMT5")},
    }
    # transition planes (local frames): thigh above the hip centre belongs to the pelvis, etc.
    joints_c = {"hip": hjc, "knee": kjc, "ankle": ajc, "left_hip": lhjc, "left_knee": lkjc}
    planes = {
        "pelvis": [("thigh", "hip", -1.0)],
        "thigh": [("pelvis", "hip", 1.0), ("shank", "knee", -1.0)],
        "shank": [("thigh", "knee", 1.0), ("foot", "ankle", -1.0)],
        "foot": [("shank", "ankle", 1.0)],
        "left_thigh": [("pelvis", "left_hip", 1.0), ("left_shank", "left_knee", -1.0)],
    }
    up_c = R_CAM_SUBJECT @ np.array([0.0, 1.0, 0.0])
    segments = []
    dense = {}
    for name in ("pelvis", "thigh", "shank", "foot", "left_thigh"):
        Ti = invert_transform(T[name])
        cuts = []
        for neighbour, joint, sign in planes[name]:
            n_local = Ti[:3, :3] @ (sign * up_c)
            off = float(n_local @ _tp(Ti, joints_c[joint]))
            cuts.append(CutPlane(normal=n_local, offset_m=off, neighbour=neighbour))
        out = []
        for pts_s, nrm_s in (surf[name], dense_s[name]):
            pts = transform_points(Ti @ T_cam_subj, pts_s)
            nrm = nrm_s @ (Ti[:3, :3] @ R_CAM_SUBJECT).T
            keep = np.ones(len(pts), bool)
            for c in cuts:
                keep &= pts @ c.normal <= c.offset_m
            out.append((pts[keep], nrm[keep]))
        dense[name] = out[1]
        if name == "left_thigh":
            left = Segment(name, out[0][0], out[0][1], {}, T[name], tuple(cuts))
            break
        segments.append(
            Segment(
                name=name,
                points_m=out[0][0],
                normals=out[0][1],
                landmarks_m={k: _tp(Ti, v) for k, v in carried[name].items()},
                T_scan_segment=T[name],
                cut_planes=tuple(cuts),
            )
        )
    centres = {"RHJC": hjc, "RKJC": kjc, "RAJC": ajc}
    model = ArticulatedModel(
        segments=tuple(segments),
        subject_id=f"synthetic-{scale:g}",
        left_thigh=left if left_thigh else None,
        **kinematic_chain(lm_c, centres, T),
    )
    return model, dense


def pose(model: ArticulatedModel, hip_deg=(0, 0, 0), knee_deg=0.0, ankle_deg=0.0,
         shift_m=(0.0, 0.0, 0.0), pelvis_rot_deg=(0.0, 0.0, 0.0)) -> np.ndarray:  # fmt: skip
    """q at given joint angles (degrees), pelvis moved from the scan pose."""
    from legmocap.geometry.rotations import rotvec_to_matrix

    q = model.q_scan.copy()
    q[0:3] += np.asarray(shift_m)
    R = rotvec_to_matrix(np.radians(pelvis_rot_deg)) @ rotvec_to_matrix(q[3:6])
    q[3:6] = matrix_to_rotvec(R)
    q[6:9] = np.radians(hip_deg)
    q[9] = np.radians(knee_deg)
    q[10] = np.radians(ankle_deg)
    return q


def render_cloud(
    model: ArticulatedModel,
    dense: dict,
    q: np.ndarray,
    *,
    time_s: float = 0.0,
    noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
    occluder: tuple[np.ndarray, float] | None = None,
    keep_columns: tuple[int, int] | None = None,
    background_m: float = 3.0,
    intrinsics: CameraIntrinsics = INTRINSICS,
) -> ProcessedCloud:
    """Depth image and points of the camera-facing surface of the model at q.

    occluder : (centre_m (3,), radius_m) a sphere (a hand) in front of the leg, kept in the
    foreground like background subtraction would. keep_columns : (u0, u1) pixel columns that
    stay in view (the rest reads 0, the subject half out of view). background_m : depth of
    a wall read where the subject is not (0: no reading there).
    """
    rng = rng or np.random.default_rng(0)
    poses = forward_kinematics(model, q)
    pts = []
    for k, seg in enumerate(model.segments):
        p, _ = dense[seg.name]
        pts.append(transform_points(poses[k], p))
    if model.left_thigh is not None:  # q[11:14]: the left hip (default the scan pose)
        left = np.asarray(q, float)[11:14] if len(q) > 11 else np.zeros(3)
        pts.append(transform_points(left_thigh_pose(model, poses[0], left), dense["left_thigh"][0]))
    if occluder is not None:
        c, r = occluder
        s = unit(rng.normal(size=(int(4 * np.pi * r * r / 0.0015**2), 3)))
        pts.append(np.asarray(c) + r * s)
    p = np.concatenate(pts)
    u, v = intrinsics.project(p)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    ok = (ui >= 0) & (ui < intrinsics.width) & (vi >= 0) & (vi < intrinsics.height) & (p[:, 2] > 0)
    ui, vi, z = ui[ok], vi[ok], p[ok, 2]
    depth = np.zeros(intrinsics.height * intrinsics.width)
    order = np.argsort(-z)  # nearest written last wins the pixel
    depth[(vi * intrinsics.width + ui)[order]] = z[order]
    depth = depth.reshape(intrinsics.height, intrinsics.width)
    if keep_columns is not None:
        depth[:, : keep_columns[0]] = 0.0
        depth[:, keep_columns[1] :] = 0.0
    fg = depth > 0
    if noise_m > 0:
        depth[fg] += rng.normal(scale=noise_m, size=int(fg.sum()))
    if background_m > 0:  # a wall behind the subject (not foreground), as the background reads
        wall = ~fg
        if keep_columns is not None:
            wall[:, : keep_columns[0]] = False
            wall[:, keep_columns[1] :] = False
        depth[wall] = background_m
    rays = INTRINSICS.pixel_rays()[fg]
    zf = depth[fg]
    points = np.column_stack([rays[:, 0] * zf, rays[:, 1] * zf, zf])
    return ProcessedCloud(
        points_m=points,
        normals=None,
        depth_m=depth.astype(np.float32),
        foreground=fg,
        time_s=float(time_s),
    )


def empty_cloud(time_s: float, intrinsics: CameraIntrinsics = INTRINSICS) -> ProcessedCloud:
    """An all-zero frame."""
    shape = (intrinsics.height, intrinsics.width)
    return ProcessedCloud(
        points_m=np.zeros((0, 3)),
        normals=None,
        depth_m=np.zeros(shape, np.float32),
        foreground=np.zeros(shape, bool),
        time_s=float(time_s),
    )


def finite_difference_jacobians(model: ArticulatedModel, q: np.ndarray, poses_at) -> list:
    """Check ``chain.point_jacobian`` at q against finite differences of ``poses_at(q)``
    ((S, 4, 4) segment poses; the left thigh fifth when q has 14 coordinates) on five
    points of each segment; returns the analytic Jacobians (5, 3, n) per segment."""
    from legmocap.tracking.chain import apply_increment, chain_state, point_jacobian

    st = chain_state(model, q)
    segments = list(model.segments) + ([model.left_thigh] if len(q) > 11 else [])
    out = []
    for k, seg in enumerate(segments):
        y = seg.points_m[:5]
        x = y @ st.poses[k, :3, :3].T + st.poses[k, :3, 3]
        J = point_jacobian(st, x, np.full(5, k))
        for j in range(len(q)):
            d = np.zeros(len(q))
            d[j] = 1e-7
            P = poses_at(apply_increment(q, d))[k]
            num = (y @ P[:3, :3].T + P[:3, 3] - x) / 1e-7
            np.testing.assert_allclose(J[:, :, j], num, atol=2e-6)
        out.append(J)
    return out


def blur_cloud(model, dense, q, cloud: ProcessedCloud, segments=(3,), keep=0.0) -> ProcessedCloud:
    """The cloud with the pixels of ``segments`` (grown by 2 px) read as nothing but a random
    share ``keep`` of them: a foot (or shank) blurred by a fast swing after the
    motion-artifact mask of the frame processing."""
    poses = forward_kinematics(model, q)
    pts = [transform_points(poses[k], dense[model.segments[k].name][0]) for k in segments]
    u, v = INTRINSICS.project(np.concatenate(pts))
    mask = np.zeros(cloud.depth_m.shape, bool)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    ok = (ui >= 0) & (ui < mask.shape[1]) & (vi >= 0) & (vi < mask.shape[0])
    mask[vi[ok], ui[ok]] = True
    mask = binary_dilation(mask, iterations=2)
    mask &= np.random.default_rng(1).random(mask.shape) >= keep
    depth = np.where(mask, 0.0, cloud.depth_m).astype(np.float32)
    fg = cloud.foreground & ~mask
    rays = INTRINSICS.pixel_rays()[fg]
    z = depth[fg].astype(float)
    points = np.column_stack([rays[:, 0] * z, rays[:, 1] * z, z])
    return ProcessedCloud(points, None, depth, fg, cloud.time_s)
