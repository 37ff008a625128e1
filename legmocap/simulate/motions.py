"""The motion library: each motion is a function of time giving pelvis pose and joint angles.

Angles of the right leg are the reported angles of ``conventions.md`` (absolute, so a motion
blends from the subject's standing angles toward its targets). Motions:

``flex90``    the thesis movement: stand, flex the hip to 90 deg with the knee bent to 90 deg,
              hold, return (4 s)
``abduction`` hip abduction to 35 deg and back, knee straight (4 s)
``rotation``  hip internal/external rotation of +-30 deg with the foot off the floor (4 s)
``kick``      a fast kick: wind-up, knee extension at about 1000 deg/s, return (2 s)
``gait``      two treadmill-like gait cycles (stance foot kept on the floor) (2.2 s)
``stand``     quiet standing with postural sway (4 s)
``still``     the standing rest pose without any motion (the scan pose) (2 s)

Arm styles: ``folded`` (arms crossed over the chest, clear of the legs) or ``hanging`` (the
right arm hangs over the hip and swings in front of the thigh).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from legmocap.errors import SimulationError
from legmocap.simulate.body import BONES, Body
from legmocap.simulate.rig import PoseTrack, bone_poses

__all__ = ["Motion", "MOTIONS", "ARM_STYLES", "get_motion", "motion_times", "pose_track"]

ARM_STYLES = ("folded", "hanging")


def _ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Smooth 0 -> 1 between t0 and t1 (half cosine)."""
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _hold(t: np.ndarray, up0: float, up1: float, down0: float, down1: float) -> np.ndarray:
    return _ramp(t, up0, up1) * (1.0 - _ramp(t, down0, down1))


@dataclass(frozen=True)
class Motion:
    """A named motion: ``legs(t, rest_angles) -> (angles (T, 5), left (T, 4), pelvis offset
    (T, 3), pelvis rotvec (T, 3), right-arm swing (T,) in [-1, 1])``, radians and metres."""

    name: str
    description: str
    duration_s: float
    legs: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, ...]]
    foot_on_floor: bool = False


def _blend(rest: np.ndarray, target_deg: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(T, 5): rest + s (target - rest); NaN targets keep the rest value."""
    tgt = np.radians(np.asarray(target_deg, float))
    tgt = np.where(np.isnan(tgt), rest, tgt)
    return rest[None, :] + s[:, None] * (tgt - rest)[None, :]


def _zeros(t: np.ndarray, k: int) -> np.ndarray:
    return np.zeros((len(t), k))


def _flex90(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    s = _hold(t, 0.5, 1.75, 2.25, 3.5)
    ang = _blend(rest, [90.0, -3.0, 4.0, 90.0, -12.0], s)
    offset = np.column_stack([0.01 * s, -0.005 * s, -0.025 * s])
    rotvec = np.column_stack([np.radians(-3.0) * s, 0 * s, np.radians(6.0) * s])
    return ang, _zeros(t, 4), offset, rotvec, 0.8 * s


def _abduction(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    s = _hold(t, 0.5, 1.7, 2.3, 3.5)
    ang = _blend(rest, [np.nan, -35.0, np.nan, 5.0, -5.0], s)
    offset = np.column_stack([0 * s, 0.01 * s, -0.035 * s])
    rotvec = np.column_stack([np.radians(-6.0) * s, 0 * s, 0 * s])
    return ang, _zeros(t, 4), offset, rotvec, 0.3 * s


def _rotation(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    lift = _hold(t, 0.2, 0.8, 3.2, 3.8)
    rot = 30.0 * np.sin(2 * np.pi * (t - 0.8) / 2.4) * _hold(t, 0.8, 1.0, 3.0, 3.2)
    ang = _blend(rest, [25.0, np.nan, np.nan, 70.0, -10.0], lift)
    ang[:, 2] += np.radians(rot)
    offset = np.column_stack([0 * t, 0 * t, -0.025 * lift])
    return ang, _zeros(t, 4), offset, _zeros(t, 3), 0.5 * lift


def _kick(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    wind = _hold(t, 0.3, 0.7, 0.7, 0.95)
    kick = _hold(t, 0.7, 0.95, 1.1, 1.7)
    ang = _blend(rest, [-15.0, np.nan, np.nan, 90.0, -20.0], wind)
    ang = ang + _blend(rest, [65.0, -5.0, 3.0, 5.0, -25.0], kick) - rest[None, :]
    offset = np.column_stack([0.02 * kick - 0.01 * wind, 0 * t, -0.03 * (wind + kick)])
    rotvec = np.column_stack([0 * t, 0 * t, np.radians(8.0) * kick - np.radians(3) * wind])
    return ang, _zeros(t, 4), offset, rotvec, kick - 0.5 * wind


def _gait_curves(phase: np.ndarray) -> np.ndarray:
    """Sagittal hip, knee, ankle (deg) over the gait cycle (heel strike at 0), typical shapes
    after Winter (2009) normal walking."""
    p = np.mod(phase, 1.0)

    def bump(c: float, w: float) -> np.ndarray:
        d = np.minimum(np.abs(p - c), 1 - np.abs(p - c)) / w
        return np.where(d < 1, 0.5 + 0.5 * np.cos(np.pi * d), 0.0)

    hip = 10.0 + 20.0 * np.cos(2 * np.pi * (p - 0.02)) + 3.0 * np.cos(4 * np.pi * (p - 0.1))
    knee = 4.0 + 14.0 * bump(0.15, 0.14) + 56.0 * bump(0.72, 0.2)
    ankle = -5.0 * bump(0.07, 0.07) + 10.0 * bump(0.45, 0.16) - 17.0 * bump(0.62, 0.1)
    return np.column_stack([hip, knee, ankle])


def _gait(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    period = 1.1
    right = _gait_curves(t / period)
    left = _gait_curves(t / period + 0.5)
    ang = np.tile(rest, (len(t), 1))
    ang[:, 0] = np.radians(right[:, 0]) + rest[0] - np.radians(10.0) + np.radians(10.0)
    ang[:, 3] = np.radians(right[:, 1])
    ang[:, 4] = np.radians(right[:, 2])
    ang[:, 1] = rest[1] + np.radians(3.0) * np.sin(2 * np.pi * t / period)
    lf = np.column_stack(
        [np.radians(left[:, 0] - 10.0), 0 * t, np.radians(left[:, 1]), np.radians(left[:, 2])]
    )
    rotvec = np.column_stack(
        [
            np.radians(3.0) * np.sin(2 * np.pi * t / period),
            np.radians(4.0) * np.sin(2 * np.pi * t / period),
            0 * t,
        ]
    )
    offset = np.column_stack([0 * t, 0 * t, 0.015 * np.sin(2 * np.pi * t / period)])
    swing = -np.sin(2 * np.pi * (t / period - 0.02))  # opposite to the right hip
    return ang, lf, offset, rotvec, swing


def _stand(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    sway = np.sin(2 * np.pi * 0.25 * t)
    ang = np.tile(rest, (len(t), 1))
    ang[:, 0] += np.radians(1.0) * sway
    ang[:, 3] += np.radians(1.0) * (1 + sway)
    offset = np.column_stack([0.008 * sway, 0 * t, 0.004 * np.cos(2 * np.pi * 0.17 * t)])
    return ang, _zeros(t, 4), offset, _zeros(t, 3), 0.2 * sway


def _still(t: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, ...]:
    return np.tile(rest, (len(t), 1)), _zeros(t, 4), _zeros(t, 3), _zeros(t, 3), 0 * t


MOTIONS: dict[str, Motion] = {
    m.name: m
    for m in (
        Motion("flex90", "thesis movement: hip and knee to 90 deg and back", 4.0, _flex90),
        Motion("abduction", "hip abduction to 35 deg and back", 4.0, _abduction),
        Motion("rotation", "hip internal/external rotation +-30 deg", 4.0, _rotation),
        Motion("kick", "fast kick (knee extension ~1000 deg/s)", 2.0, _kick),
        Motion("gait", "two gait cycles, stance foot on the floor", 2.2, _gait, True),
        Motion("stand", "quiet standing with sway", 4.0, _stand),
        Motion("still", "the standing rest pose, motionless (the scan pose)", 2.0, _still),
    )
}


def get_motion(name: str) -> Motion:
    """The motion called ``name`` (SimulationError naming the choices otherwise)."""
    if name not in MOTIONS:
        raise SimulationError(f"unknown motion {name!r} (use one of: {', '.join(MOTIONS)})")
    return MOTIONS[name]


def motion_times(duration_s: float, fps: float) -> np.ndarray:
    """Frame times 0, 1/fps, ... < duration_s (T,)."""
    if fps <= 0 or duration_s <= 0:
        raise SimulationError(f"fps and duration must be positive (got {fps}, {duration_s})")
    return np.arange(int(round(duration_s * fps))) / float(fps)


def _arms(style: str, swing: np.ndarray, t: np.ndarray) -> np.ndarray:
    n = len(t)
    if style == "folded":  # crossed over the chest
        one = np.radians([30.0, 12.0, 75.0, 105.0])
        return np.tile(np.concatenate([one, one + np.radians([0, 0, 0, 5.0])]), (n, 1))
    if style != "hanging":
        raise SimulationError(f"unknown arm style {style!r} (use one of: {', '.join(ARM_STYLES)})")
    out = np.zeros((n, 8))
    out[:, 0] = np.radians(4.0 + 22.0 * swing)  # right shoulder flexion: hand over the thigh
    out[:, 1] = np.radians(5.0)
    out[:, 2] = np.radians(15.0)
    out[:, 3] = np.radians(12.0 + 10.0 * np.clip(swing, 0, 1))
    out[:, 4] = np.radians(4.0 - 15.0 * swing)
    out[:, 5] = np.radians(5.0)
    out[:, 7] = np.radians(12.0)
    return out


def _foot_hulls(body: Body) -> list[tuple[int, np.ndarray]]:
    """(bone index, (k, 4) homogeneous convex-hull vertices in the bone's rest frame) of both
    feet (rigid meshes): a foot's lowest point in any pose is one of these."""
    out = []
    for part, bone in (("right_foot", "foot"), ("left_foot", "lfoot")):
        v = body.vertices_m[body.part == body.part_names.index(part)]
        v = v[ConvexHull(v).vertices]
        b = BONES.index(bone)
        local = (v - body.T_body_bone[b, :3, 3]) @ body.T_body_bone[b, :3, :3]
        out.append((b, np.column_stack([local, np.ones(len(local))])))
    return out


def _lowest_foot_height(poses: np.ndarray, hulls: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """(T,) height (body Y, the floor is y = 0) of the lowest point of either foot; poses
    (T, B, 4, 4) bone poses."""
    return np.min([np.min(poses[:, b, 1, :] @ h.T, axis=1) for b, h in hulls], axis=0)


def pose_track(
    motion: Motion | str, times_s: np.ndarray, body: Body, arms: str = "folded"
) -> PoseTrack:
    """The motion's poses at ``times_s`` for ``body``; ``foot_on_floor`` motions shift the
    pelvis vertically so that the lowest point of the feet stays at its standing height
    (the foot in contact touches the floor, heel or toes; neither foot enters the floor)."""
    m = get_motion(motion) if isinstance(motion, str) else motion
    t = np.asarray(times_s, float)
    ang, left, offset, rotvec, swing = m.legs(t, body.rest_angles_rad)
    track = PoseTrack(offset, rotvec, ang, left, _arms(arms, swing, t))
    if m.foot_on_floor:
        hulls = _foot_hulls(body)
        rest_low = _lowest_foot_height(body.T_body_bone[None], hulls)[0]
        low = _lowest_foot_height(bone_poses(body, track), hulls)
        offset = offset.copy()
        offset[:, 1] += rest_low - low
        track = PoseTrack(offset, rotvec, ang, left, track.arms_rad)
    return track
