"""Floor plane from the background recording (RANSAC + least squares) and floor removal.

The plane is ``[nx, ny, nz, d]`` with ``n . x + d = 0`` in the camera frame, ``|n| = 1`` and
``n`` pointing up, toward the scene: the camera lies on the positive side (``d > 0``).

RANSAC (Fischler & Bolles 1981) over planes through three background points whose normal is
within ``max_tilt_deg`` of the camera's up direction (-y; walls are never candidates); the
plane with most inliers is then refined by total least squares (SVD) on its inliers, twice.
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["fit_floor_plane", "floor_keep_mask", "plane_distance"]

_log = logging.getLogger(__name__)
_CAMERA_UP = np.array([0.0, -1.0, 0.0])


def plane_distance(points_m: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Signed distances (n,) of points (n, 3) above the plane (4,)."""
    return np.asarray(points_m, float) @ plane[:3] + plane[3]


def _lstsq_plane(points: np.ndarray) -> np.ndarray:
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2]
    return np.append(n, -n @ c)


def _orient(plane: np.ndarray) -> np.ndarray:
    return -plane if plane[3] < 0 else plane


def fit_floor_plane(
    points_m: np.ndarray,
    *,
    threshold_m: float = 0.01,
    iterations: int = 300,
    max_tilt_deg: float = 45.0,
    min_points: int = 500,
    max_points: int = 20000,
    seed: int = 0,
) -> np.ndarray | None:
    """The floor plane (4,) among background points (n, 3), or None when none is found.

    threshold_m : RANSAC inlier distance; iterations : plane hypotheses; max_tilt_deg :
    largest angle between a candidate's normal and the camera's up; min_points : fewest
    inliers a floor must have; max_points : points used by RANSAC (an even subsample);
    seed : the fixed seed of the hypotheses (the result is deterministic).
    """
    pts = np.asarray(points_m, float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < max(3, min_points):
        return None
    sample = pts[:: max(1, len(pts) // max_points)]
    rng = np.random.default_rng(seed)
    tri = sample[rng.integers(0, len(sample), size=(iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n[ok] / norm[ok, None]
    n *= np.sign(n @ _CAMERA_UP)[:, None] + (n @ _CAMERA_UP == 0)[:, None]
    d = -np.einsum("ij,ij->i", n, tri[ok, 0])
    cos_tilt = n @ _CAMERA_UP
    ok = cos_tilt >= np.cos(np.radians(max_tilt_deg))
    if not ok.any():
        return None
    n, d = n[ok], d[ok]
    counts = np.zeros(len(n), int)
    for start in range(0, len(n), 64):
        dist = np.abs(sample @ n[start : start + 64].T + d[start : start + 64])
        counts[start : start + 64] = (dist < threshold_m).sum(axis=0)
    best = int(np.argmax(counts))
    plane = np.append(n[best], d[best])
    for _ in range(2):
        inl = pts[np.abs(plane_distance(pts, plane)) < threshold_m]
        if len(inl) < min_points:
            _log.warning("floor: only %d background points near the best plane", len(inl))
            return None
        plane = _lstsq_plane(inl)
    plane = _orient(plane)
    tilt = np.degrees(np.arccos(np.clip(plane[:3] @ _CAMERA_UP, -1, 1)))
    if tilt > max_tilt_deg:
        return None
    _log.debug("floor: %d inliers, tilt %.1f deg, camera height %.3f m", len(inl), tilt, plane[3])
    return plane


def floor_keep_mask(points_m: np.ndarray, plane: np.ndarray | None, margin_m: float) -> np.ndarray:
    """Points (n, 3) to keep: those more than ``margin_m`` above the floor (all if no plane)."""
    if plane is None or not np.all(np.isfinite(plane)):
        return np.ones(len(points_m), bool)
    return plane_distance(points_m, plane) > margin_m
