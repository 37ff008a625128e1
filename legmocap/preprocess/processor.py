"""Depth frame -> subject point cloud: the whole frame processing of legmocap.

Steps (every parameter from :class:`legmocap.config.PreprocessConfig`):

0. motion artifacts (:mod:`.artifacts`): pixels amid many without a reading become no
   reading (the mixed depths at the edges of fast movement);
1. depth -> metres; pixels with no reading or outside ``[min_depth_m, max_depth_m]`` drop;
   every reading is corrected by the sensor's systematic error ``depth_offset_m`` (the
   range and background tests use the readings as delivered);
2. background subtraction (:mod:`.background`): keep pixels nearer than the background
   threshold;
3. depth -> points with the intrinsics' precomputed undistorted rays (``z * [rx, ry, 1]``);
4. floor removal (:mod:`.floor`): points within ``floor_margin_m`` above the floor plane of
   the background (or below it) drop;
5. statistical outlier removal (:mod:`.outliers`), exact and fast;
6. normals per pixel (:mod:`.normals`), oriented toward the camera (optional, off by
   default: the tracker does not read them);
7. voxel grid (:mod:`.voxel`): points (and normals) averaged per ``voxel_size_m`` voxel.

Steps 1-3 are one compiled pass over the pixels. ``benchmarks/preprocess_speed.py`` times
the processing on one core against the first implementation and checks that the results
are identical.
"""

from __future__ import annotations

import logging

import numba
import numpy as np

from legmocap.config import PreprocessConfig
from legmocap.errors import FormatError
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.preprocess.artifacts import hole_dense_mask
from legmocap.preprocess.background import background_min_depth, background_threshold
from legmocap.preprocess.cloud import ProcessedCloud
from legmocap.preprocess.floor import fit_floor_plane, floor_keep_mask
from legmocap.preprocess.normals import image_normals
from legmocap.preprocess.outliers import outlier_thresholds, statistical_inlier_mask
from legmocap.preprocess.voxel import voxel_average

__all__ = ["FrameProcessor"]

_log = logging.getLogger(__name__)


@numba.njit(cache=True)
def _depth_to_points(depth, scale, zmin, zmax, threshold, rx, ry, offset):  # pragma: no cover
    # one pass over the pixels: depth in metres (float32, as numpy computes it), the pixels
    # in range and nearer than the background threshold (both tests on the readings as
    # delivered), and their points z * [rx, ry, 1] with z = reading - offset (the sensor's
    # systematic depth error); depth_m is corrected too where there is a reading
    n = depth.shape[0]
    depth_m = np.empty(n, np.float32)
    idx = np.empty(n, np.int64)
    m = 0
    for j in range(n):
        zf = np.float32(depth[j]) * scale
        depth_m[j] = zf - offset if zf > 0 else zf
        if zf >= zmin and zf <= zmax and zf > 0 and zf < threshold[j]:
            idx[m] = j
            m += 1
    points = np.empty((m, 3))
    for a in range(m):
        j = idx[a]
        z = np.float64(depth_m[j])
        points[a, 0] = rx[j] * z
        points[a, 1] = ry[j] * z
        points[a, 2] = z
    return depth_m, idx[:m].copy(), points


class FrameProcessor:
    """Turns depth frames into :class:`ProcessedCloud` s.

    Parameters
    ----------
    intrinsics : the depth camera (distortion included; its pixel rays are computed once).
    background_depth : (B, H, W) uint16 frames of the empty scene, or None (then every
        valid pixel in range is foreground and there is no floor plane).
    config : the frame processing configuration.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        background_depth: np.ndarray | None,
        config: PreprocessConfig | None = None,
    ) -> None:
        self.intrinsics = intrinsics
        self.config = config or PreprocessConfig()
        c = self.config
        self.shape = (intrinsics.height, intrinsics.width)
        rays = intrinsics.pixel_rays()
        self._rx = np.ascontiguousarray(rays[..., 0]).ravel()
        self._ry = np.ascontiguousarray(rays[..., 1]).ravel()
        if background_depth is not None:
            background_depth = np.asarray(background_depth)
            if background_depth.ndim == 2:
                background_depth = background_depth[None]
            if background_depth.shape[1:] != self.shape or len(background_depth) == 0:
                raise FormatError(
                    f"background frames are {background_depth.shape[1:]}, "
                    f"the camera is {self.shape}"
                )
        self._threshold = background_threshold(
            background_depth,
            self.shape,
            intrinsics.depth_scale,
            c.background_margin_m,
            c.background_fill_radius_px,
        ).ravel()
        self._floor = np.full(4, np.nan)
        if background_depth is not None:
            zmin = background_min_depth(background_depth, intrinsics.depth_scale).ravel()
            ok = np.isfinite(zmin) & (zmin >= c.min_depth_m) & (zmin <= c.max_depth_m)
            z = zmin[ok].astype(float) - c.depth_offset_m
            pts = np.column_stack([self._rx[ok] * z, self._ry[ok] * z, z])
            plane = fit_floor_plane(
                pts,
                threshold_m=c.floor_ransac_threshold_m,
                iterations=c.floor_ransac_iterations,
                max_tilt_deg=c.floor_max_tilt_deg,
                min_points=c.floor_min_points,
            )
            if plane is None:
                _log.warning("no floor plane found in the background: floor not removed")
            else:
                self._floor = plane

    @property
    def floor_plane(self) -> np.ndarray:
        """The floor plane (4,) ``[nx, ny, nz, d]``, ``n . x + d = 0``, n up (NaN if none)."""
        return self._floor.copy()

    def process(self, depth: np.ndarray, time_s: float) -> ProcessedCloud:
        """Process one depth frame (H, W) uint16 taken at ``time_s``."""
        c = self.config
        depth = np.asarray(depth)
        if depth.shape != self.shape:
            raise FormatError(f"depth frame is {depth.shape}, the camera is {self.shape}")
        if c.motion_artifact_radius_px > 0:
            artifact = hole_dense_mask(
                depth, c.motion_artifact_radius_px, c.motion_artifact_hole_fraction
            )
            depth = np.where(artifact, 0, depth).astype(depth.dtype, copy=False)
        scale = np.float32(1.0 / self.intrinsics.depth_scale)
        # comparisons in float32 (numpy's rule for a float32 array and a Python float)
        flat_m, idx, points = _depth_to_points(
            np.ascontiguousarray(depth).ravel(),
            scale,
            np.float32(c.min_depth_m),
            np.float32(c.max_depth_m),
            self._threshold,
            self._rx,
            self._ry,
            np.float32(c.depth_offset_m),
        )
        depth_m = flat_m.reshape(self.shape)
        if np.isfinite(self._floor[0]) and len(points):
            sel = floor_keep_mask(points, self._floor, c.floor_margin_m)
            idx, points = idx[sel], points[sel]
        if c.outlier_removal and len(points):
            tau = outlier_thresholds(
                points, c.outlier_mean_distance_m, c.outlier_mean_distance_px, self.intrinsics.fx
            )
            sel = statistical_inlier_mask(
                points, c.outlier_neighbours, tau, cell_size=1.0 / self.intrinsics.fx
            )
            idx, points = idx[sel], points[sel]
        foreground = np.zeros(flat_m.shape, bool)
        foreground[idx] = True
        normals = None
        if c.estimate_normals:
            index = np.full(flat_m.shape, -1, np.int64)
            index[idx] = np.arange(len(idx))
            normals = image_normals(
                index.reshape(self.shape), points, c.normal_radius_px, c.normal_max_jump_m
            )
        points, normals = voxel_average(points, c.voxel_size_m, normals)
        return ProcessedCloud(
            points_m=points,
            normals=normals,
            depth_m=depth_m,
            foreground=foreground.reshape(self.shape),
            time_s=float(time_s),
        )
