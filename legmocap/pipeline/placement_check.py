"""Whether the sensor stood where the protocol puts it (about 1.5 m to the subject's right,
seeing the leg from the side; ``kinematics.placement``): ``legmocap track`` and the report
say where it stood and warn where the simulated trials tracked worse.

Measured with ``legmocap simulate --camera`` (medium body, realistic, seed 0; RMS deg of
hip flexion, adduction, rotation, knee, ankle; docs/tracking.md "Sensor placement"):

- 1.54 m from the right hip, 5 deg in front of the side view (the default): gait 1.41
  2.07 3.55 2.00 2.44, every trial tracked, no frame wrong;
- 1.94 m: gait's knee 5.25 (SD 4.4), one frame tracked wrong; 2.24 m: gait's ankle 13.0,
  five frames wrong, the kick's hip flexion 3.25;
- 1.15 m: abduction's foot leaves the image (the ankle measured in 44 % of its frames, two
  frames wrong);
- 9 deg behind the side view: gait's knee 3.95 and adduction 3.34, abduction's adduction
  3.80; 16 deg behind: gait's ankle 7.5, two frames wrong;
- 14-21 deg in front: flex90, gait and abduction as good as the default or better, the
  kick up to 1.4 deg worse (its ankle); 1.0 m high, tilted 15 deg: up to 1.1 deg worse (the
  kick's hip adduction).
"""

from __future__ import annotations

from typing import Any

from legmocap.kinematics.placement import SensorPlacement, sensor_placement

__all__ = [
    "FAR_M",
    "NEAR_M",
    "BEHIND_DEG",
    "FRONT_DEG",
    "trial_placement",
    "placement_warnings",
    "placement_text",
]

#: warn beyond this distance from the camera to the right hip joint centre (m) ...
FAR_M = 1.8
#: ... or nearer than this
NEAR_M = 1.25
#: warn when the camera stood more than this behind the side view (deg) ...
BEHIND_DEG = 3.0
#: ... or more than this in front of it (not measured beyond 21 deg)
FRONT_DEG = 25.0


def trial_placement(trial: Any, n_frames: int = 10) -> SensorPlacement | None:
    """The placement of a tracked trial (``TrialResult``: its lab frame and right hip
    joint centre); None when it has no tracked frame or no RHJC marker."""
    if "RHJC" not in trial.marker_names:
        return None
    k = trial.marker_names.index("RHJC")
    return sensor_placement(trial.T_lab_camera, trial.markers_camera_m[:, k], trial.tracked,
                            n_frames)  # fmt: skip


def placement_text(p: SensorPlacement) -> str:
    """``"1.54 m from the right hip, 5 deg in front of the side view, 0.76 m high"``."""
    side = "in front of" if p.azimuth_deg >= 0 else "behind"
    return (
        f"{p.distance_m:.2f} m from the right hip, {abs(p.azimuth_deg):.0f} deg {side} the "
        f"side view, {p.height_m:.2f} m high"
    )


def placement_warnings(p: SensorPlacement | None) -> tuple[str, ...]:
    """What the placement costs, one clause per problem (empty when it is as the protocol's
    or no placement is known)."""
    if p is None:
        return ()
    out = []
    if p.distance_m > FAR_M:
        out.append(
            f"the sensor stood {p.distance_m:.2f} m from the right hip (protocol: about 1.5 m); "
            "from 1.9 m on, fast movements (gait's swing) tracked markedly worse in simulation: "
            "move it nearer"
        )
    elif p.distance_m < NEAR_M:
        out.append(
            f"the sensor stood {p.distance_m:.2f} m from the right hip (protocol: about 1.5 m); "
            "nearer, the foot leaves the image in wide movements (abduction): move it back"
        )
    if p.azimuth_deg < -BEHIND_DEG:
        out.append(
            f"the sensor stood {-p.azimuth_deg:.0f} deg behind the side view; from behind, the "
            "knee, hip adduction and ankle tracked worse in simulation: place it level with "
            "the hip or slightly in front"
        )
    elif p.azimuth_deg > FRONT_DEG:
        out.append(
            f"the sensor stood {p.azimuth_deg:.0f} deg in front of the side view; placements "
            "that far in front have not been validated (up to 21 deg were)"
        )
    return tuple(out)
