"""Pinhole camera with Brown-Conrady distortion (OpenCV convention).

Camera frame: x right, y down, z forward, metres. Distortion ``[k1, k2, p1, p2, k3]``.
Depth images hold z (not the radial distance), as the Kinect v2 decoder outputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CameraIntrinsics", "KINECT_V2_DEPTH"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Depth camera intrinsics.

    fx, fy, cx, cy : pixels; distortion : (5,) ``[k1, k2, p1, p2, k3]``;
    depth_scale : depth units per metre (1000 = millimetres).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_scale: float = 1000.0
    _rays: list = field(default_factory=list, compare=False, repr=False)

    @property
    def matrix(self) -> np.ndarray:
        """The 3 x 3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def distort(self, xn: np.ndarray, yn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised undistorted coordinates -> normalised distorted coordinates."""
        k1, k2, p1, p2, k3 = self.distortion
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        return xd, yd

    def project(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 3) in the camera frame -> pixel coordinates (u, v), each (n,)."""
        p = np.asarray(points_m, float)
        xd, yd = self.distort(p[..., 0] / p[..., 2], p[..., 1] / p[..., 2])
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def undistort_normalised(
        self, u: np.ndarray, v: np.ndarray, iterations: int = 20
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates -> undistorted normalised coordinates (fixed-point + Newton)."""
        xd = (np.asarray(u, float) - self.cx) / self.fx
        yd = (np.asarray(v, float) - self.cy) / self.fy
        x, y = xd.copy(), yd.copy()
        eps = 1e-6
        for _ in range(iterations):
            fx_, fy_ = self.distort(x, y)
            ex, ey = fx_ - xd, fy_ - yd
            # numerical Jacobian of the distortion (2 x 2 per point)
            ax, ay = self.distort(x + eps, y)
            bx, by = self.distort(x, y + eps)
            j11, j21 = (ax - fx_) / eps, (ay - fy_) / eps
            j12, j22 = (bx - fx_) / eps, (by - fy_) / eps
            det = j11 * j22 - j12 * j21
            x = x - (j22 * ex - j12 * ey) / det
            y = y - (-j21 * ex + j11 * ey) / det
        return x, y

    def pixel_rays(self) -> np.ndarray:
        """Per-pixel ray (x/z, y/z) of the undistorted pinhole, shape (height, width, 2).

        Computed once and cached: depth -> points is then ``z * [rx, ry, 1]``.
        """
        if not self._rays:
            v, u = np.mgrid[0 : self.height, 0 : self.width].astype(float)
            x, y = self.undistort_normalised(u, v)
            self._rays.append(np.stack([x, y], axis=-1))
        return self._rays[0]

    def depth_to_points(self, depth: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Depth image (height, width) in depth units -> points (n, 3) in metres.

        Pixels with 0 (no reading) are dropped, as are pixels outside ``mask`` when given.
        """
        depth = np.asarray(depth)
        valid = depth > 0 if mask is None else (depth > 0) & mask
        z = depth[valid].astype(float) / self.depth_scale
        rays = self.pixel_rays()[valid]
        return np.column_stack([rays[:, 0] * z, rays[:, 1] * z, z])

    def to_dict(self) -> dict:
        """Plain dict (for files and provenance)."""
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": list(self.distortion),
            "depth_scale": self.depth_scale,
        }

    @classmethod
    def from_dict(cls, d: dict) -> CameraIntrinsics:
        """Inverse of :meth:`to_dict`."""
        return cls(
            width=int(d["width"]),
            height=int(d["height"]),
            fx=float(d["fx"]),
            fy=float(d["fy"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            distortion=tuple(float(x) for x in d["distortion"]),  # type: ignore[arg-type]
            depth_scale=float(d.get("depth_scale", 1000.0)),
        )


#: A typical Kinect v2 depth camera (unit A of docs/research: fx = fy = 365.456 px).
KINECT_V2_DEPTH = CameraIntrinsics(
    width=512,
    height=424,
    fx=365.456,
    fy=365.456,
    cx=254.878,
    cy=205.395,
    distortion=(0.0905474, -0.26819, 0.0, 0.0, 0.0950862),
    depth_scale=1000.0,
)
