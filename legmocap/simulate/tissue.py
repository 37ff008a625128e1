"""Soft tissue that moves against the bones: bulging, wobbling mass, skin sliding.

Each effect is a time-varying coefficient of one of the body's displacement fields
(:attr:`legmocap.simulate.body.Body.tissue`), applied to the rest vertices before skinning.

- bulging: hamstrings bulge with knee flexion, the quadriceps with hip flexion and the
  triceps surae with plantarflexion (``bulge_m`` at 90 deg / 30 deg) [unverified magnitudes];
- wobbling mass: the mid-segment tissue of thigh and shank is a damped oscillator
  (``wobble_frequency_hz``, damping ratio ``wobble_damping``) driven by the bone's
  acceleration minus gravity, in the bone's frame; the static sag at rest is removed.
  Soft-tissue frequencies of 10-20 Hz and displacements of millimetres to ~1-2 cm are the
  order reported for the thigh and shank (Pain & Challis 2001, J Appl Biomech 17:307-321)
  [unverified];
- skin sliding: skin near the knee and hip slides along the thigh by ``slide_m`` per 90 deg
  of flexion (skin-marker soft-tissue artefact of the order of 1-2 cm near the knee,
  Leardini et al. 2005, Gait Posture 21:212-225) [unverified].
"""

from __future__ import annotations

import numpy as np

from legmocap.simulate.body import BONES, Body
from legmocap.simulate.effects import SimEffects
from legmocap.simulate.rig import PoseTrack, bone_poses

__all__ = ["tissue_coefficients", "displaced_rest"]

_G = np.array([0.0, -9.81, 0.0])


def _wobble(
    body: Body, track: PoseTrack, times_s: np.ndarray, fx: SimEffects, bone: str
) -> np.ndarray:
    """Wobble displacement (T, 3) in the bone's frame (metres)."""
    b = BONES.index(bone)
    child = BONES.index("shank" if bone == "thigh" else "foot")
    # mid-segment point, in the bone frame
    T0 = body.T_body_bone
    mid_local = 0.5 * (np.linalg.inv(T0[b]) @ T0[child, :, 3])[:3]
    poses = bone_poses(body, track)
    p = poses[:, b, :3, :3] @ mid_local + poses[:, b, :3, 3]
    dt = np.gradient(times_s) if len(times_s) > 1 else np.array([1.0])
    acc = np.gradient(np.gradient(p, times_s, axis=0), times_s, axis=0) if len(p) > 2 else p * 0
    drive = np.einsum("tji,tj->ti", poses[:, b, :3, :3], acc - _G)
    rest_drive = T0[b, :3, :3].T @ (-_G)
    gain = fx.wobble_m_per_g / 9.81 * np.array([1.0, 0.3, 1.0])
    target = (drive - rest_drive) * gain  # quasi-static displacement
    w = 2 * np.pi * fx.wobble_frequency_hz
    zeta = fx.wobble_damping
    x = np.zeros(3)
    v = np.zeros(3)
    out = np.zeros_like(target)
    for i in range(len(times_s)):
        # integrate x'' = w^2 (target - x) - 2 zeta w x' with substeps (semi-implicit Euler)
        n_sub = 20
        h = dt[i] / n_sub
        for _ in range(n_sub):
            v += h * (w * w * (target[i] - x) - 2 * zeta * w * v)
            x += h * v
        out[i] = x
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return out * np.minimum(1.0, fx.wobble_max_m / np.maximum(norm, 1e-12))


def tissue_coefficients(
    body: Body, track: PoseTrack, times_s: np.ndarray, fx: SimEffects
) -> dict[str, np.ndarray]:
    """Field name -> (T,) coefficient (metres) for the effects switched on."""
    a = track.angles_rad
    rest = body.rest_angles_rad
    out: dict[str, np.ndarray] = {}
    if fx.muscle_bulging:
        out["thigh_post"] = fx.bulge_m * np.clip(a[:, 3] / (np.pi / 2), 0, 1.2)
        out["thigh_ant"] = 0.6 * fx.bulge_m * np.clip((a[:, 0] - rest[0]) / (np.pi / 2), 0, 1.2)
        out["calf"] = fx.bulge_m * np.clip(-a[:, 4] / np.radians(30), 0, 1.2) * 0.7
    if fx.wobbling_mass and len(times_s) > 3:
        for bone in ("thigh", "shank"):
            w = _wobble(body, track, times_s, fx, bone)
            for k, ax in enumerate("xyz"):
                out[f"wobble_{bone}_{ax}"] = w[:, k]
    if fx.skin_sliding:
        out["slide_knee"] = -fx.slide_m * np.clip(a[:, 3] / (np.pi / 2), -0.2, 1.5)
        out["slide_hip"] = fx.slide_m * np.clip((a[:, 0] - rest[0]) / (np.pi / 2), -0.5, 1.2)
    return out


def displaced_rest(body: Body, coefficients: dict[str, float]) -> np.ndarray:
    """Rest vertices plus the displacement fields times their coefficients (n, 3)."""
    v = body.vertices_m.copy()
    for name, c in coefficients.items():
        if c:
            v += float(c) * body.tissue[name]
    return v
