"""The processed point cloud of one depth frame, as the tracker consumes it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ProcessedCloud"]


@dataclass(frozen=True)
class ProcessedCloud:
    """One processed frame.

    points_m : (n, 3) float64 subject points in the camera frame (after background
        subtraction, range clip, floor and outlier removal and the voxel grid);
    normals : (n, 3) float64 unit normals pointing toward the camera, or None;
    depth_m : (H, W) float32 the whole observed depth in metres, 0 = no reading (for
        visibility tests: nothing but the subject's pixels is subtracted here);
    foreground : (H, W) bool the pixels kept as subject;
    time_s : time of the frame in seconds.
    """

    points_m: np.ndarray
    normals: np.ndarray | None
    depth_m: np.ndarray
    foreground: np.ndarray
    time_s: float

    @property
    def n_points(self) -> int:
        """Number of points."""
        return int(self.points_m.shape[0])

    @property
    def is_empty(self) -> bool:
        """True when no subject point is left."""
        return self.n_points == 0
