"""Depth frame -> subject point cloud: the whole frame processing of legmocap.

Steps (every parameter from :class:`legmocap.config.PreprocessConfig`):

1. depth -> metres; pixels with no reading or outside ``[min_depth_m, max_depth_m]`` drop;
2. background subtraction (:mod:`.background`): keep pixels nearer than the background
   threshold;
3. depth -> points with the intrinsics' precomputed undistorted rays (``z * [rx, ry, 1]``);
4. floor removal (:mod:`.floor`): points within ``floor_margin_m`` above the floor plane of
   the background (or below it) drop;
5. statistical outlier removal (:mod:`.outliers`), exact and fast;
6. normals per pixel (:mod:`.normals`), oriented toward the camera (optional);
7. voxel grid (:mod:`.voxel`): points (and normals) averaged per ``voxel_size_m`` voxel.
"""

from __future__ import annotations

import logging

import numpy as np

from legmocap.config import PreprocessConfig
from legmocap.errors import FormatError
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.preprocess.background import background_min_depth, background_threshold
from legmocap.preprocess.cloud import ProcessedCloud
from legmocap.preprocess.floor import fit_floor_plane, floor_keep_mask
from legmocap.preprocess.normals import image_normals
from legmocap.preprocess.outliers import outlier_thresholds, statistical_inlier_mask
from legmocap.preprocess.voxel import voxel_average

__all__ = ["FrameProcessor"]

_log = logging.getLogger(__name__)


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
            z = zmin[ok].astype(float)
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
        scale = np.float32(1.0 / self.intrinsics.depth_scale)
        depth_m = depth.astype(np.float32) * scale
        flat = depth_m.ravel()
        keep = (flat >= c.min_depth_m) & (flat <= c.max_depth_m) & (flat > 0)
        keep &= flat < self._threshold
        idx = np.flatnonzero(keep)
        z = flat[idx].astype(np.float64)
        points = np.column_stack([self._rx[idx] * z, self._ry[idx] * z, z])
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
        foreground = np.zeros(flat.shape, bool)
        foreground[idx] = True
        normals = None
        if c.estimate_normals:
            index = np.full(flat.shape, -1, np.int64)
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
