"""The lab frame of every export (OpenSim's ground): Y up, X forward, Z to the right.

Built from the floor plane and the pelvis frames of the first tracked frames:

- Y = the floor normal (pointing up, away from the floor);
- X = the subject's facing direction: the mean pelvis X axis (anterior) of the first
  ``n_frames`` tracked frames, projected onto the floor plane;
- Z = X x Y, which points to the subject's right;
- origin = the mean pelvis origin of those frames, projected onto the floor.

``T_lab_camera`` maps camera coordinates to lab coordinates. Its rotation is always proper
(det = +1): a mirror would swap left and right. ISB global frame: Wu & Cavanagh (1995)
J Biomech 28:1257-1261; OpenSim's ground frame is the same (X forward, Y up, Z right).
"""

from __future__ import annotations

import logging

import numpy as np

from legmocap.errors import ExportError
from legmocap.geometry.rotations import make_transform, unit

__all__ = ["lab_frame_from_tracking", "lab_frame_from_axes"]

_log = logging.getLogger(__name__)


def lab_frame_from_axes(
    up_camera: np.ndarray, forward_camera: np.ndarray, origin_camera: np.ndarray
) -> np.ndarray:
    """``T_lab_camera`` (4, 4) from an up direction, a forward direction and an origin.

    up_camera, forward_camera, origin_camera : (3,) in the camera frame; forward is
    projected onto the plane normal to up. Raises ExportError when they are parallel.
    """
    y = unit(np.asarray(up_camera, float))
    f = np.asarray(forward_camera, float)
    x = f - (f @ y) * y
    if not np.all(np.isfinite(x)) or np.linalg.norm(x) < 1e-6:
        raise ExportError("lab frame: the facing direction is vertical (or undefined)")
    x = unit(x)
    z = np.cross(x, y)
    r_lab_camera = np.stack([x, y, z])  # rows: lab axes in camera coordinates
    o = np.asarray(origin_camera, float)
    return make_transform(r_lab_camera, -r_lab_camera @ o)


def lab_frame_from_tracking(
    floor_plane: np.ndarray,
    poses_camera: np.ndarray,
    tracked: np.ndarray,
    n_frames: int = 10,
) -> np.ndarray:
    """The export lab frame ``T_lab_camera`` (4, 4) of a trial.

    floor_plane : (4,) [nx, ny, nz, d] with n.x + d = 0 in the camera frame, n pointing up;
        trusted (a pelvis pointing the other way only logs a warning). When it is NaN (no
        floor found) the pelvis Y axis gives up and the origin stays at the pelvis height,
        with a warning.
    poses_camera : (T, 4, 4, 4) segment poses ``T_camera_segment`` (segment 0 = pelvis,
        columns = ISB axes X anterior, Y up, Z right).
    tracked : (T,) bool; n_frames : how many of the first tracked frames to average.
    """
    poses_camera = np.asarray(poses_camera, float)
    tracked = np.asarray(tracked, bool) & np.all(
        np.isfinite(poses_camera[:, 0].reshape(len(poses_camera), -1)), axis=1
    )
    idx = np.flatnonzero(tracked)[: max(int(n_frames), 1)]
    if len(idx) == 0:
        raise ExportError("lab frame: no tracked frame with a pelvis pose")
    pelvis = poses_camera[idx, 0]
    forward = pelvis[:, :3, 0].mean(axis=0)
    origin = pelvis[:, :3, 3].mean(axis=0)
    plane = np.asarray(floor_plane, float).reshape(4)
    if np.all(np.isfinite(plane)) and np.linalg.norm(plane[:3]) > 0:
        scale = np.linalg.norm(plane[:3])
        n, d = plane[:3] / scale, plane[3] / scale
        if n @ pelvis[:, :3, 1].mean(axis=0) < 0:
            # The floor normal points up by contract; a pelvis whose Y axis points down is
            # a tracking failure, which the exports then show instead of hiding it.
            _log.warning("lab frame: the pelvis Y axis points below the floor plane "
                         "(is the tracked pose upside down?)")  # fmt: skip
        origin = origin - (n @ origin + d) * n
    else:
        _log.warning("lab frame: no floor plane; using the pelvis Y axis as vertical")
        n = unit(pelvis[:, :3, 1].mean(axis=0))
    return lab_frame_from_axes(n, forward, origin)
