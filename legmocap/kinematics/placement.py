"""Where the sensor stood relative to the subject, from a tracked trial.

The protocol puts the Kinect v2 about 1.5 m to the subject's right, at hip height, looking
at the right leg from the side. A tracked trial tells where it actually stood: the lab
frame (``lab_frame``: X the subject's facing direction, Y up from the floor, Z to the
right, from the first tracked frames) holds the camera's origin, and the right hip joint
centre of those frames is the leg's reference point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legmocap.geometry.rotations import transform_points

__all__ = ["SensorPlacement", "sensor_placement"]


@dataclass(frozen=True)
class SensorPlacement:
    """The camera relative to the right hip joint centre, in the lab frame's axes (m):
    ``lateral_m`` to the subject's right, ``forward_m`` in front of the hip (negative:
    behind the frontal plane through it), ``height_m`` of the camera above the floor;
    ``distance_m`` camera to hip; ``azimuth_deg`` = atan2(forward, lateral): 0 straight
    from the side, positive in front."""

    distance_m: float
    lateral_m: float
    forward_m: float
    height_m: float
    azimuth_deg: float


def sensor_placement(
    T_lab_camera: np.ndarray,
    rhjc_camera_m: np.ndarray,
    tracked: np.ndarray,
    n_frames: int = 10,
) -> SensorPlacement | None:
    """The placement from ``T_lab_camera`` (4, 4) and the right hip joint centre (T, 3) in
    camera coordinates over the first ``n_frames`` tracked frames (their median); None
    without a tracked frame with a finite hip."""
    hip = np.asarray(rhjc_camera_m, float)
    ok = np.asarray(tracked, bool) & np.all(np.isfinite(hip), axis=1)
    if not ok.any():
        return None
    hip_lab = np.median(transform_points(np.asarray(T_lab_camera, float), hip[ok][:n_frames]), 0)
    camera_lab = np.asarray(T_lab_camera, float)[:3, 3]
    forward, _, lateral = camera_lab - hip_lab
    return SensorPlacement(
        distance_m=float(np.linalg.norm(camera_lab - hip_lab)),
        lateral_m=float(lateral),
        forward_m=float(forward),
        height_m=float(camera_lab[1]),
        azimuth_deg=float(np.degrees(np.arctan2(forward, lateral))),
    )
