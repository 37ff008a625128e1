"""A synthetic subject: procedural closed surfaces skinned to a leg chain, with landmarks.

The body is built standing in the *body frame* (OpenSim lab convention: X forward, the
direction the subject faces; Y up; Z to the subject's right; origin on the floor between the
feet). Parts are closed triangle surfaces (see :mod:`legmocap.simulate.surfaces`): trunk with
pelvis, neck, head, both legs (thigh and shank in one tube, blended at the knee), both feet
(heel to toes), both arms (upper arm, forearm, hand).

Proportions follow de Leva (1996) segment lengths as fractions of stature (male: thigh
0.2425 H, shank 0.2493 H, foot 0.1482 H, upper arm 0.1862 H, forearm 0.1457 H, hand
0.1079 H); girths scale with stature and sqrt(BMI / 23.5).

The right leg chain (pelvis 6 DOF, hip spherical at RHJC, knee hinge, ankle hinge) is built
in the segment frames of ``conventions.md`` computed from the body's own landmarks, so the
five reported angles are exactly the commanded joint coordinates:

- RHJC is the Harrington et al. (2007) centre of the pelvis landmarks (the hip rotates there);
- the knee rotates about the thigh frame's Z axis through RKJC = mid(RKNE, RKNM), the ankle
  about the shank frame's Z axis through RAJC = mid(RANK, RANM);
- landmarks are ray-cast onto the surface at their anatomical places and carried rigidly by
  their segment.

Reference: de Leva, P. (1996) Adjustments to Zatsiorsky-Seluyanov's segment inertia
parameters. J Biomech 29:1223-1230.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from legmocap.errors import SimulationError
from legmocap.geometry.rotations import euler_zxy, make_transform, rot_x, rot_y, unit
from legmocap.kinematics.angles import segment_frames
from legmocap.kinematics.landmarks import LANDMARKS, harrington_rhjc, pelvis_frame
from legmocap.simulate.surfaces import Sweep, ellipsoid_mesh, profile, sweep_mesh

__all__ = [
    "BodySize",
    "BODY_SIZES",
    "BONES",
    "SEGMENT_IDS",
    "Body",
    "build_body",
]

#: Bones of the rig, in the order of every bone axis.
BONES: tuple[str, ...] = (
    "pelvis", "thigh", "shank", "foot", "lthigh", "lshank", "lfoot",
    "ruarm", "rfarm", "rhand", "luarm", "lfarm", "lhand",
)  # fmt: skip
#: True segment ids of surface points (pelvis, right thigh, shank, foot; everything else).
SEGMENT_IDS: dict[str, int] = {"pelvis": 0, "thigh": 1, "shank": 2, "foot": 3, "other": 4}

_BONE = {name: k for k, name in enumerate(BONES)}


@dataclass(frozen=True)
class BodySize:
    """A subject's stature and mass."""

    name: str
    height_m: float
    mass_kg: float

    @property
    def bmi(self) -> float:
        return self.mass_kg / self.height_m**2


BODY_SIZES: dict[str, BodySize] = {
    "small": BodySize("small", 1.55, 50.0),
    "medium": BodySize("medium", 1.75, 72.0),
    "large": BodySize("large", 1.92, 100.0),
}


@dataclass(frozen=True)
class Body:
    """A skinned synthetic subject in its standing (rest) pose, body frame, metres.

    vertices_m : (n, 3) rest vertices; triangles : (m, 3) outward; weights : (n, B) skinning
    weights over ``BONES`` (rows sum to 1); part : (n,) part index into ``part_names``;
    segment_id : (n,) true segment (``SEGMENT_IDS``); T_body_bone : (B, 4, 4) rest bone
    frames (right leg: the conventions.md segment frames, origins at mid-ASIS, RHJC, RKJC,
    RAJC); landmarks_m : name -> (3,) rest landmarks (the 11 of ``LANDMARKS`` plus RPER and
    NAVEL); landmark_bone : name -> bone; rest_angles_rad : (5,) the reported angles of the
    rest pose; K_knee / K_ankle : (3, 3) fixed parts of the hinge rotations; tissue : name ->
    (n, 3) soft-tissue displacement fields in the rest frame (per unit coefficient);
    tissue_depth_m : (n,) soft-tissue thickness used by the effects.
    """

    size: BodySize
    vertices_m: np.ndarray
    triangles: np.ndarray
    weights: np.ndarray
    part: np.ndarray
    part_names: tuple[str, ...]
    segment_id: np.ndarray
    T_body_bone: np.ndarray
    landmarks_m: dict[str, np.ndarray]
    landmark_bone: dict[str, str]
    rest_angles_rad: np.ndarray
    K_knee: np.ndarray
    K_ankle: np.ndarray
    tissue: dict[str, np.ndarray] = field(default_factory=dict)
    navel_height_m: float = 0.0

    @property
    def joint_centres_m(self) -> dict[str, np.ndarray]:
        """Rest RHJC, RKJC, RAJC (the origins of the thigh, shank and foot bones)."""
        return {
            "RHJC": self.T_body_bone[_BONE["thigh"], :3, 3].copy(),
            "RKJC": self.T_body_bone[_BONE["shank"], :3, 3].copy(),
            "RAJC": self.T_body_bone[_BONE["foot"], :3, 3].copy(),
        }

    def landmarks_local(self) -> dict[str, tuple[int, np.ndarray]]:
        """name -> (bone index, (3,) position in that bone's rest frame)."""
        out = {}
        for name, p in self.landmarks_m.items():
            b = _BONE[self.landmark_bone[name]]
            t = self.T_body_bone[b]
            out[name] = (b, t[:3, :3].T @ (p - t[:3, 3]))
        return out

    @property
    def triangle_segment_id(self) -> np.ndarray:
        """(m,) segment id of each triangle (of its first vertex)."""
        return self.segment_id[self.triangles[:, 0]]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _bump(x: np.ndarray) -> np.ndarray:
    """1 at 0, falling smoothly to 0 at |x| = 1."""
    return _smoothstep(1.0 - np.abs(x))


class _Caster:
    """Ray casts against a set of closed parts."""

    def __init__(self, parts: list[tuple[np.ndarray, np.ndarray]]):
        self.scene = o3d.t.geometry.RaycastingScene()
        for v, t in parts:
            self.scene.add_triangles(v.astype(np.float32), t.astype(np.uint32))

    def hit(self, origin: np.ndarray, direction: np.ndarray, what: str) -> np.ndarray:
        d = unit(np.asarray(direction, float))
        rays = np.concatenate([origin, d]).astype(np.float32)[None]
        t = float(self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()[0])
        if not np.isfinite(t):
            raise SimulationError(f"body: cannot place landmark {what} (ray missed)")
        # refine in double precision on the hit triangle's plane is not needed: float32 t
        # is exact to ~0.1 um at these distances
        return np.asarray(origin, float) + t * d


def _leg_sweep(
    hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, lt: float, ls: float, g: float
) -> tuple[Sweep, float, float]:
    """The right leg tube (thigh + shank) through its joint centres; returns (sweep, s_knee,
    s_ankle) with s measured from the top (s = 0.075 at the hip)."""
    top_len, bot_len = 0.075 * g / 1.0, 0.045
    s_h = top_len
    s_k = s_h + np.linalg.norm(hip - knee)
    s_a = s_k + np.linalg.norm(knee - ankle)
    s_end = s_a + bot_len
    down_shank = unit(ankle - knee)
    pts = np.stack(
        [
            hip + np.array([-0.004, top_len, 0.004]),
            hip,
            knee,
            ankle,
            ankle + bot_len * down_shank + np.array([-0.01, 0.0, 0.0]),
        ]
    )
    from scipy.interpolate import PchipInterpolator

    path = PchipInterpolator(np.array([0.0, s_h, s_k, s_a, s_end]), pts, axis=0)
    dpath = path.derivative()
    lat = np.array([0.0, 0.0, 1.0])

    def axes(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = unit(dpath(s))
        e2 = unit(lat - (t @ lat)[:, None] * t)
        e1 = np.cross(e2, t)
        return e1, e2

    rows = [  # s, +anterior, -posterior, +lateral, -medial (medium subject, metres)
        (0.0, 0.080, 0.088, 0.080, 0.058),
        (s_h, 0.078, 0.090, 0.085, 0.066),
        (s_h + 0.25 * lt, 0.074, 0.081, 0.077, 0.068),
        (s_h + 0.55 * lt, 0.066, 0.070, 0.066, 0.063),
        (s_h + 0.85 * lt, 0.054, 0.056, 0.053, 0.053),
        (s_k, 0.051, 0.052, 0.050, 0.050),
        (s_k + 0.12 * ls, 0.046, 0.054, 0.049, 0.049),
        (s_k + 0.32 * ls, 0.042, 0.067, 0.052, 0.054),
        (s_k + 0.60 * ls, 0.034, 0.050, 0.040, 0.041),
        (s_k + 0.85 * ls, 0.027, 0.034, 0.031, 0.031),
        (s_a, 0.028, 0.032, 0.035, 0.035),
        (s_end, 0.030, 0.030, 0.030, 0.030),
    ]
    widths = profile([(r[0], *(g * np.array(r[1:]))) for r in rows])
    sw = Sweep(centre=path, axes=axes, widths=widths, s0=0.0, s1=s_end, cap0_m=0.045, cap1_m=0.03)
    return sw, s_k, s_a


def _foot_sweep(ankle: np.ndarray, length: float, toe_out_rad: float, w: float) -> Sweep:
    """The right foot from the heel (s = 0) to the toes (s = length), sole near the floor."""
    f = np.array([np.cos(toe_out_rad), 0.0, np.sin(toe_out_rad)])
    up = np.array([0.0, 1.0, 0.0])
    e2 = np.cross(f, up)
    heel = np.array([ankle[0], 0.0, ankle[2]]) - 0.24 * length * f
    h = length / 0.259  # heights scale with foot length
    rows = [  # s/L, centre height, +up, -down, +lateral, -medial
        (0.00, 0.042, 0.026, 0.038, 0.031, 0.031),
        (0.15, 0.042, 0.024, 0.038, 0.033, 0.033),
        (0.26, 0.038, 0.025, 0.034, 0.034, 0.035),
        (0.45, 0.036, 0.030, 0.032, 0.041, 0.044),
        (0.70, 0.026, 0.021, 0.022, 0.047, 0.050),
        (0.85, 0.020, 0.014, 0.016, 0.045, 0.046),
        (1.00, 0.016, 0.010, 0.012, 0.040, 0.040),
    ]
    prof = profile(
        [(r[0] * length, r[1] * h, r[2] * h, r[3] * h, r[4] * w, r[5] * w) for r in rows]
    )

    def centre(s: np.ndarray) -> np.ndarray:
        return heel + s[:, None] * f + prof(s)[:, 0:1] * up

    return Sweep(
        centre=centre,
        axes=lambda s: (np.tile(up, (len(s), 1)), np.tile(e2, (len(s), 1))),
        widths=lambda s: prof(s)[:, 1:],
        s0=0.0,
        s1=length,
        cap0_m=0.04 * h,
        cap1_m=0.05 * h,
        step_m=0.006,
    )


def _trunk_sweep(y0: float, hs: float, g: float, b: float) -> Sweep:
    """Pelvis and trunk from the crotch (y0) to the neck base; widths of a medium subject
    scaled by g (soft tissue) and b (bony breadth)."""
    rows = [  # height above y0 (medium), +anterior, -posterior, lateral half-width, x centre
        (0.00, 0.070, 0.095, 0.120, -0.01),
        (0.06, 0.085, 0.118, 0.160, -0.01),
        (0.11, 0.090, 0.125, 0.172, -0.01),
        (0.17, 0.094, 0.110, 0.165, 0.00),
        (0.24, 0.098, 0.096, 0.146, 0.00),
        (0.36, 0.103, 0.100, 0.150, 0.00),
        (0.46, 0.114, 0.105, 0.165, 0.00),
        (0.56, 0.100, 0.095, 0.190, -0.01),
        (0.62, 0.070, 0.070, 0.150, -0.01),
    ]
    prof = profile(
        [(r[0] * hs, r[1] * g, r[2] * g, r[3] * g * b, r[3] * g * b, r[4] * hs) for r in rows]
    )
    x_axis, z_axis, up = np.eye(3)[0], np.eye(3)[2], np.eye(3)[1]

    def centre(s: np.ndarray) -> np.ndarray:
        return prof(s)[:, 4:5] * x_axis + (y0 + s[:, None]) * up

    return Sweep(
        centre=centre,
        axes=lambda s: (np.tile(z_axis, (len(s), 1)), np.tile(x_axis, (len(s), 1))),
        widths=lambda s: prof(s)[:, [2, 3, 0, 1]],  # e1 = Z (lateral), e2 = X (anterior)
        s0=0.0,
        s1=0.62 * hs,
        cap0_m=0.05 * hs,
        cap1_m=0.06 * hs,
        step_m=0.01,
        n_around=64,
    )


def _limb_sweep(start: np.ndarray, end: np.ndarray, r0: float, r1: float, flat: float = 1.0):
    axis = unit(end - start)
    ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = unit(ref - (ref @ axis) * axis)
    e2 = np.cross(axis, e1)
    length = float(np.linalg.norm(end - start))
    prof = profile([(0.0, r0, r0 * flat), (length, r1, r1 * flat)])
    return Sweep(
        centre=lambda s: start + s[:, None] * axis,
        axes=lambda s: (np.tile(e1, (len(s), 1)), np.tile(e2, (len(s), 1))),
        widths=lambda s: prof(s)[:, [0, 0, 1, 1]],
        s0=0.0,
        s1=length,
        cap0_m=min(r0, length / 3),
        cap1_m=min(r1, length / 3),
        step_m=0.01,
        n_around=24,
        n_cap=6,
    )


def _mirror(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return v * np.array([1.0, 1.0, -1.0]), t[:, ::-1].copy()


def build_body(size: BodySize | str = "medium") -> Body:
    """Build the standing synthetic subject of the given size (name in ``BODY_SIZES``)."""
    if isinstance(size, str):
        if size not in BODY_SIZES:
            raise SimulationError(
                f"unknown body size {size!r} (use one of: {', '.join(BODY_SIZES)})"
            )
        size = BODY_SIZES[size]
    height = size.height_m
    hs = height / 1.75
    g = hs * np.sqrt(size.bmi / 23.5)  # soft-tissue girth
    bb = (size.bmi / 23.5) ** 0.15  # bony breadth (skin over the iliac spines)
    l_thigh, l_shank, l_foot = 0.2425 * height, 0.2493 * height, 0.1482 * height
    h_ankle = 0.039 * height
    h_hip = h_ankle + l_shank + l_thigh

    # --- trunk and pelvis landmarks (placed at a nominal height, then shifted) ---
    y_crotch0 = h_hip - 0.09 * hs
    trunk = sweep_mesh(_trunk_sweep(y_crotch0, hs, g, bb))
    caster = _Caster([trunk])
    y_asis = y_crotch0 + 0.175 * hs
    asis_z, psis_z = 0.118 * hs * bb, 0.045 * hs
    lm: dict[str, np.ndarray] = {}
    for side, sgn in (("R", 1.0), ("L", -1.0)):
        lm[f"{side}ASI"] = caster.hit(np.array([1.0, y_asis, sgn * asis_z]), [-1, 0, 0], "ASIS")
        lm[f"{side}PSI"] = caster.hit(
            np.array([-1.0, y_asis + 0.03 * hs, sgn * psis_z]), [1, 0, 0], "PSIS"
        )
    dy = h_hip - harrington_rhjc(lm)[1]
    shift = np.array([0.0, dy, 0.0])
    trunk = (trunk[0] + shift, trunk[1])
    for k in list(lm):
        lm[k] = lm[k] + shift
    hip = harrington_rhjc(lm)
    r_pelvis, mid_asis = pelvis_frame(lm)
    caster = _Caster([trunk])
    navel_y = mid_asis[1] + 0.06
    lm["NAVEL"] = caster.hit(np.array([1.0, navel_y, 0.0]), [-1, 0, 0], "NAVEL")

    # --- right leg skeleton in a sagittal plane (knee hinge axis = lab Z) ---
    knee = np.array([hip[0] + 0.008 * hs, h_ankle + l_shank, hip[2]])
    ankle = np.array([hip[0] - 0.004 * hs, h_ankle, hip[2]])
    leg_sw, s_k, s_a = _leg_sweep(hip, knee, ankle, l_thigh, l_shank, g)
    leg = sweep_mesh(leg_sw)
    foot = sweep_mesh(_foot_sweep(ankle, l_foot, np.radians(7.0), hs * bb))
    caster = _Caster([leg, foot])
    z = np.array([0.0, 0.0, 1.0])
    # knee: epicondyles on the surface along the knee axis, RKJC their midpoint (iterated so
    # the axis is exactly perpendicular to the thigh's long axis)
    kc = knee.copy()
    for _ in range(6):
        y_t = unit(hip - kc)
        d = unit(z - (z @ y_t) * y_t)
        lm["RKNE"] = caster.hit(kc, d, "RKNE")
        lm["RKNM"] = caster.hit(kc, -d, "RKNM")
        kc = 0.5 * (lm["RKNE"] + lm["RKNM"])
    # ankle: malleoli along an axis externally rotated 20 deg (tibial torsion)
    tors = np.radians(20.0)
    d_ank = np.array([-np.sin(tors), 0.0, np.cos(tors)])
    ac = ankle.copy()
    for _ in range(6):
        y_s = unit(kc - ac)
        d = unit(d_ank - (d_ank @ y_s) * y_s)
        lm["RANK"] = caster.hit(ac, d, "RANK")
        lm["RANM"] = caster.hit(ac, -d, "RANM")
        ac = 0.5 * (lm["RANK"] + lm["RANM"])
    # foot landmarks
    fdir = np.array([np.cos(np.radians(7.0)), 0.0, np.sin(np.radians(7.0))])
    fsw = _foot_sweep(ankle, l_foot, np.radians(7.0), hs * bb)
    flat = np.cross(fdir, [0.0, 1.0, 0.0])
    c_mt1 = fsw.centre(np.array([0.70 * l_foot]))[0]
    c_mt5 = fsw.centre(np.array([0.62 * l_foot]))[0]
    lm["RMT1"] = caster.hit(c_mt1, -flat, "RMT1")
    lm["RMT5"] = caster.hit(c_mt5, flat, "RMT5")
    c_heel = fsw.centre(np.array([0.2 * l_foot]))[0]
    c_heel[1] = 0.032 * hs
    lm["RHEE"] = caster.hit(c_heel - 0.3 * fdir, fdir, "RHEE")  # from behind: outer surface
    # perineum: under the trunk, just right of the midline
    caster = _Caster([trunk])
    lm["RPER"] = caster.hit(np.array([hip[0], 0.3, 0.012 * hs]), [0, 1, 0], "RPER")

    lm_all = {k: lm[k] for k in (*LANDMARKS, "RPER", "NAVEL")}
    frames = segment_frames(lm_all, use_given_centres=False)
    jc = {"RHJC": hip, "RKJC": kc, "RAJC": ac}

    # --- other parts ---
    lleg = _mirror(*leg)
    lfoot = _mirror(*foot)
    neck_base = np.array([-0.01 * hs, y_crotch0 + dy + 0.58 * hs, 0.0])
    neck = sweep_mesh(_limb_sweep(neck_base, neck_base + [0.01, 0.14 * hs, 0], 0.058 * g, 0.05))
    head = ellipsoid_mesh(
        neck_base + np.array([0.02, 0.23 * hs, 0.0]),
        np.array([0.11, 0.075, 0.10]) * hs,
        rotation=np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        n=32,
    )
    shoulder_y = y_crotch0 + dy + 0.555 * hs
    arm_parts = []
    arm_joints = {}
    for side, sgn in (("r", 1.0), ("l", -1.0)):
        sh = np.array([-0.01 * hs, shoulder_y, sgn * (0.175 * hs * bb + 0.01 * g)])
        el = sh + np.array([0.0, -0.1862 * height, 0.0])
        wr = el + np.array([0.0, -0.1457 * height, 0.0])
        tip = wr + np.array([0.0, -0.1079 * height, 0.0])
        arm_joints[side] = (sh, el, wr)
        arm_parts += [
            (
                f"{side}_upper_arm",
                f"{side}uarm",
                _limb_sweep(sh + [0, 0.03, 0], el, 0.048 * g, 0.04 * g),
            ),
            (
                f"{side}_forearm",
                f"{side}farm",
                _limb_sweep(el + [0, 0.02, 0], wr, 0.04 * g, 0.027 * g),
            ),
            (f"{side}_hand", f"{side}hand", _limb_sweep(wr, tip, 0.03 * hs, 0.02 * hs, flat=0.4)),
        ]

    # --- bones (rest frames) ---
    T = np.tile(np.eye(4), (len(BONES), 1, 1))
    T[_BONE["pelvis"]] = make_transform(r_pelvis, mid_asis)
    T[_BONE["thigh"]] = make_transform(frames["thigh"], hip)
    T[_BONE["shank"]] = make_transform(frames["shank"], kc)
    T[_BONE["foot"]] = make_transform(frames["foot"], ac)
    mirror = np.array([1.0, 1.0, -1.0])
    T[_BONE["lthigh"], :3, 3] = hip * mirror
    T[_BONE["lshank"], :3, 3] = kc * mirror
    T[_BONE["lfoot"], :3, 3] = ac * mirror
    for side in ("r", "l"):
        sh, el, wr = arm_joints[side]
        T[_BONE[f"{side}uarm"], :3, 3] = sh
        T[_BONE[f"{side}farm"], :3, 3] = el
        T[_BONE[f"{side}hand"], :3, 3] = wr

    # --- assemble parts with weights and labels ---
    parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    nb = len(BONES)

    def rigid(bone: str, n: int) -> np.ndarray:
        w = np.zeros((n, nb))
        w[:, _BONE[bone]] = 1.0
        return w

    v, t = trunk
    seg = np.where(v[:, 1] < navel_y, SEGMENT_IDS["pelvis"], SEGMENT_IDS["other"])
    parts.append(("trunk", v, t, rigid("pelvis", len(v)), seg))
    for name, (v, t) in (("neck", neck), ("head", head)):
        parts.append((name, v, t, rigid("pelvis", len(v)), np.full(len(v), 4)))
    for prefix, (v, t), mirror_sign in (("", leg, 1.0), ("l", lleg, -1.0)):
        w, seg = _leg_weights(v * np.array([1.0, 1.0, mirror_sign]), hip, kc, ac, prefix, frames)
        if prefix:
            seg = np.full(len(v), SEGMENT_IDS["other"])
        parts.append((f"{'left' if prefix else 'right'}_leg", v, t, w, seg))
    parts.append(("right_foot", *foot, rigid("foot", len(foot[0])), np.full(len(foot[0]), 3)))
    parts.append(("left_foot", *lfoot, rigid("lfoot", len(lfoot[0])), np.full(len(lfoot[0]), 4)))
    for name, bone, sw in arm_parts:
        v, t = sweep_mesh(sw)
        parts.append((name, v, t, rigid(bone, len(v)), np.full(len(v), 4)))

    verts, tris, weights, part_ix, segs = [], [], [], [], []
    offset = 0
    for k, (_, v, t, w, s) in enumerate(parts):
        verts.append(v)
        tris.append(t + offset)
        weights.append(w)
        part_ix.append(np.full(len(v), k))
        segs.append(s)
        offset += len(v)
    vertices = np.concatenate(verts)
    part_arr = np.concatenate(part_ix)
    part_names = tuple(p[0] for p in parts)
    landmark_bone = {k: _LM_BONE[k] for k in lm_all}

    rel = lambda a, b: frames[a].T @ frames[b]  # noqa: E731
    ha, hb, hc = euler_zxy(rel("pelvis", "thigh"))
    ka, kb, kcc = euler_zxy(rel("thigh", "shank"))
    aa, ab, ac_ = euler_zxy(rel("shank", "foot"))
    rest = np.array([ha, hb, hc, -ka, aa], float)
    body = Body(
        size=size,
        vertices_m=vertices,
        # the sweeps are wound clockwise seen from outside: reversed, every part's triangle
        # and vertex normals point outward (the tissue fields and the scan's normals need it)
        triangles=np.ascontiguousarray(np.concatenate(tris)[:, ::-1]),
        weights=np.concatenate(weights).astype(np.float64),
        part=part_arr,
        part_names=part_names,
        segment_id=np.concatenate(segs).astype(np.int8),
        T_body_bone=T,
        landmarks_m=lm_all,
        landmark_bone=landmark_bone,
        rest_angles_rad=rest,
        K_knee=rot_x(kb) @ rot_y(kcc),
        K_ankle=rot_x(ab) @ rot_y(ac_),
        navel_height_m=float(navel_y),
    )
    assert np.allclose(jc["RHJC"], body.joint_centres_m["RHJC"])
    return _with_tissue(body, part_names)


_LM_BONE = {
    "RASI": "pelvis", "LASI": "pelvis", "RPSI": "pelvis", "LPSI": "pelvis",
    "RPER": "pelvis", "NAVEL": "pelvis", "RKNE": "thigh", "RKNM": "thigh",
    "RANK": "shank", "RANM": "shank", "RMT1": "foot", "RMT5": "foot", "RHEE": "foot",
}  # fmt: skip


def _leg_weights(
    v: np.ndarray,
    hip: np.ndarray,
    knee: np.ndarray,
    ankle: np.ndarray,
    prefix: str,
    frames: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """Skinning weights of a leg tube (given in right-leg coordinates) and its segment ids.

    Blending bands (soft tissue over the joints): hip 5 cm above/below the transverse plane
    through RHJC, knee +-4 cm and ankle +-2.5 cm about the planes through the joint centres
    normal to the bisector of the neighbouring segments' long axes.
    """
    nb = len(BONES)
    up = np.array([0.0, 1.0, 0.0])
    n_knee = unit(frames["thigh"][:, 1] + frames["shank"][:, 1])
    n_ankle = frames["shank"][:, 1]
    d_hip = (v - hip) @ up
    d_knee = (v - knee) @ n_knee
    d_ankle = (v - ankle) @ n_ankle
    s_pelvis = _smoothstep((d_hip + 0.05) / 0.10)
    s_shank = _smoothstep((0.04 - d_knee) / 0.08)
    s_foot = _smoothstep((-0.01 - d_ankle) / 0.05)
    w = np.zeros((len(v), nb))
    w[:, _BONE["pelvis"]] = s_pelvis
    w[:, _BONE[prefix + "thigh"]] = (1 - s_pelvis) * (1 - s_shank)
    w[:, _BONE[prefix + "shank"]] = (1 - s_pelvis) * s_shank * (1 - s_foot)
    w[:, _BONE[prefix + "foot"]] = (1 - s_pelvis) * s_shank * s_foot
    seg = np.where(
        d_hip > 0,
        SEGMENT_IDS["pelvis"],
        np.where(d_knee > 0, SEGMENT_IDS["thigh"], SEGMENT_IDS["shank"]),
    )
    seg = np.where((d_knee < 0) & (d_ankle < 0), SEGMENT_IDS["foot"], seg)
    return w, seg.astype(np.int8)


def _vertex_normals(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    mesh.compute_vertex_normals()
    return np.asarray(mesh.vertex_normals)


def _with_tissue(body: Body, part_names: tuple[str, ...]) -> Body:
    """Add the soft-tissue displacement fields (rest frame, metres per unit coefficient).

    thigh_post / thigh_ant / calf : outward normal bulges (hamstrings, quadriceps, triceps
    surae); wobble_{thigh,shank}_{x,y,z} : rigid shift of the mid-segment soft tissue along
    the bone's axes (wobbling mass); slide_knee / slide_hip : tangential skin sliding along
    the proximal segment's long axis near the joint; radial_{thigh,shank} : uniform
    outward growth (scan soft-tissue state).
    """
    v = body.vertices_m
    n = _vertex_normals(v, body.triangles)
    right_leg = body.part == part_names.index("right_leg")
    T = body.T_body_bone
    fields: dict[str, np.ndarray] = {}
    for seg, bone in (("thigh", "thigh"), ("shank", "shank")):
        tb = T[_BONE[bone]]
        axis_y = tb[:3, 1]
        prox, dist = tb[:3, 3], T[_BONE["shank" if bone == "thigh" else "foot"], :3, 3]
        length = np.linalg.norm(prox - dist)
        s = ((v - prox) @ -axis_y) / length  # 0 at the proximal joint, 1 at the distal one
        mob = right_leg * _bump((s - 0.5) / 0.45)  # mobile mass mid-segment
        ant = (n @ tb[:3, 0]).clip(0, 1)
        post = (-(n @ tb[:3, 0])).clip(0, 1)
        if seg == "thigh":
            fields["thigh_post"] = (right_leg * _bump((s - 0.55) / 0.4) * post**2)[:, None] * n
            fields["thigh_ant"] = (right_leg * _bump((s - 0.45) / 0.45) * ant**2)[:, None] * n
        else:
            fields["calf"] = (right_leg * _bump((s - 0.3) / 0.3) * post**2)[:, None] * n
        for k, ax in enumerate("xyz"):
            fields[f"wobble_{seg}_{ax}"] = mob[:, None] * tb[:3, k][None, :]
        fields[f"radial_{seg}"] = (right_leg * _bump((s - 0.5) / 0.55))[:, None] * n

    def slide(centre: np.ndarray, axis: np.ndarray, width: float) -> np.ndarray:
        d = (v - centre) @ axis
        tang = axis[None, :] - (n @ axis)[:, None] * n
        return (right_leg * _bump(d / width))[:, None] * tang

    fields["slide_knee"] = slide(T[_BONE["shank"], :3, 3], T[_BONE["thigh"], :3, 1], 0.09)
    fields["slide_hip"] = slide(T[_BONE["thigh"], :3, 3], T[_BONE["thigh"], :3, 1], 0.10)
    from dataclasses import replace

    return replace(body, tissue=fields)
