"""The sensor's systematic depth offset from a flat wall at a measured distance.

A Kinect v2 reads depth 1-3 cm too far (libfreenect2 issue #144: ~24 mm against a chessboard;
Wasenmüller & Stricker 2016: "a couple of cm"; ``../shared/research/kinect-noise.md`` §6).
That offset moves every tracked point along the optical axis, i.e. every landmark and joint
centre, while leaving the angles almost untouched. It is measured once per sensor (after
warm-up) from the background recording: the empty scene's wall straight ahead of the sensor,
whose perpendicular distance from the sensor was measured (laser distance meter), is fitted
by a plane in a window around the image centre, and

    depth_offset_m = (fitted distance - measured distance) / |n_z|

(a z offset d moves a plane with unit normal n by d |n_z| along n). The result goes into
``[preprocess] depth_offset_m``. What it cannot remove: the distance-dependent "wiggling"
error (Corti et al. 2016; a few mm, harmonic in distance) differs between the wall and the
subject, and the distance measured (from the sensor's front face) differs from the depth
origin inside the sensor by an unknown few mm [unverified]; both stay in the result.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from legmocap.errors import FormatError
from legmocap.geometry.camera import CameraIntrinsics

__all__ = ["DepthCalibration", "depth_offset_from_wall"]

#: a wall fitted worse than this (RMS, m) is not flat: the window sees something else
MAX_PLANE_RMS_M = 0.01
#: the wall's normal may deviate this much from the optical axis (deg)
MAX_WALL_TILT_DEG = 30.0
#: an offset beyond this (m) means a wrong distance or a wrong wall, not the sensor
MAX_OFFSET_M = 0.1


@dataclass(frozen=True)
class DepthCalibration:
    """offset_m : the depth offset (reading - truth, m); fitted_distance_m : the plane's
    distance from the sensor; plane_rms_m : RMS of the plane fit; wall_tilt_deg : angle
    between the wall's normal and the optical axis; n_pixels : pixels fitted."""

    offset_m: float
    fitted_distance_m: float
    plane_rms_m: float
    wall_tilt_deg: float
    n_pixels: int


def depth_offset_from_wall(
    background_depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    wall_distance_m: float,
    window_px: int = 61,
) -> DepthCalibration:
    """Depth offset from background frames (B, H, W) uint16 (or one (H, W) frame) of a flat
    wall whose perpendicular distance from the sensor is ``wall_distance_m``; the wall is
    fitted in a ``window_px`` square around the principal point, from the per-pixel median
    over the frames. FormatError when the window holds no flat wall."""
    if not np.isfinite(wall_distance_m) or wall_distance_m <= 0:
        raise FormatError(
            f"wall distance must be a positive number of metres, got {wall_distance_m}"
        )
    b = np.asarray(background_depth)
    if b.ndim == 2:
        b = b[None]
    if b.shape[1:] != (intrinsics.height, intrinsics.width) or len(b) == 0:
        raise FormatError(f"background frames are {b.shape[1:]}, the camera is "
                          f"{(intrinsics.height, intrinsics.width)}")  # fmt: skip
    z = b.astype(float) / intrinsics.depth_scale
    z[z <= 0] = np.nan
    with warnings.catch_warnings():  # pixels without any reading: NaN, handled below
        warnings.simplefilter("ignore", RuntimeWarning)
        zmed = np.nanmedian(z, axis=0) if len(z) > 1 else z[0]
    h = window_px // 2
    r0, c0 = int(round(intrinsics.cy)), int(round(intrinsics.cx))
    rows = slice(max(r0 - h, 0), min(r0 + h + 1, intrinsics.height))
    cols = slice(max(c0 - h, 0), min(c0 + h + 1, intrinsics.width))
    win = np.zeros((intrinsics.height, intrinsics.width), bool)
    win[rows, cols] = True
    ok = win & np.isfinite(zmed)
    if ok.sum() < 0.5 * win.sum():
        raise FormatError(
            f"the background has readings at only {int(ok.sum())} of the {int(win.sum())} "
            "central pixels: aim the sensor at a wall for the calibration"
        )
    rays = intrinsics.pixel_rays()[ok]  # (m, 2): x/z, y/z of the undistorted rays
    zw = zmed[ok]
    p = np.column_stack([rays[:, 0] * zw, rays[:, 1] * zw, zw])
    n, d, rms = _robust_plane(p)
    tilt = float(np.degrees(np.arccos(min(abs(n[2]), 1.0))))
    if rms > MAX_PLANE_RMS_M or tilt > MAX_WALL_TILT_DEG:
        raise FormatError(
            f"the centre of the background is not a flat wall facing the sensor (plane RMS "
            f"{rms * 1e3:.1f} mm, tilt {tilt:.0f} deg): aim the sensor at a wall"
        )
    fitted = abs(d)
    offset = (fitted - wall_distance_m) / abs(n[2])
    if abs(offset) > MAX_OFFSET_M:
        raise FormatError(
            f"the wall reads {fitted:.3f} m away, {offset * 1e3:+.0f} mm from the "
            f"{wall_distance_m:.3f} m measured: check the distance (the sensor's offset is a "
            "few cm at most)"
        )
    return DepthCalibration(
        offset_m=float(offset),
        fitted_distance_m=float(fitted),
        plane_rms_m=float(rms),
        wall_tilt_deg=tilt,
        n_pixels=int(ok.sum()),
    )


def _robust_plane(p: np.ndarray, iterations: int = 5) -> tuple[np.ndarray, float, float]:
    """Plane n.x + d = 0 (unit n) through points (m, 3) by least squares, refitted on the
    points within 3 x the robust residual scale (a picture frame, a socket on the wall);
    returns (n, d, RMS of the kept points)."""
    keep = np.ones(len(p), bool)
    n, d = np.array([0.0, 0.0, 1.0]), 0.0
    for _ in range(iterations):
        c = p[keep].mean(0)
        _, _, vt = np.linalg.svd(p[keep] - c, full_matrices=False)
        n = vt[-1]
        d = -float(n @ c)
        r = p @ n + d
        scale = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-4
        keep = np.abs(r) <= 3 * scale
    r = p[keep] @ n + d
    return n, d, float(np.sqrt(np.mean(r**2)))
