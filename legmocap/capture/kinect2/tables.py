"""Decoder tables of the Kinect v2: 11-to-16-bit LUT, x/z tables, phase (trig) tables.

Formulas from libfreenect2 (``src/libfreenect2.cpp`` ``IrCameraTables``,
``src/cpu_depth_packet_processor.cpp`` ``fillTrigTable``; Apache-2.0 / GPL-2.0,
OpenKinect contributors), rewritten for NumPy. Tables are (424, 512) in the decoder's
output orientation (libfreenect2's: horizontally mirrored).

The row orientation of the x/z tables is an open question (libfreenect2's CPU and OpenGL
back ends index them in the vertically flipped processing frame, OpenCL and CUDA in the
output frame; ``../shared/research/kinect2-protocol.md`` section 10.3): ``rows="output"``
(default) or ``rows="processing"``. A flat-wall capture settles it
(``docs/kinect2-first-contact.md``).
"""

from __future__ import annotations

import numpy as np

from legmocap.capture.kinect2.protocol import DepthCameraParams

__all__ = [
    "HEIGHT",
    "WIDTH",
    "UNAMBIGUOUS_DIST_MM",
    "X_SCALE",
    "P0_SCALE",
    "PHASE_OFFSETS_RAD",
    "lut11to16",
    "undistort",
    "xz_tables",
    "trig_tables",
]

HEIGHT, WIDTH = 424, 512
UNAMBIGUOUS_DIST_MM = 6250.0 / 3.0
X_SCALE = 8192.0
#: P0 units -> radians: libfreenect2 uses 0.000031 * pi (KeckCAVES 2 pi / 65536, 1.6 % apart)
P0_SCALE = 0.000031 * np.pi
PHASE_OFFSETS_RAD = (0.0, 2.094395, 4.18879)


def lut11to16() -> np.ndarray:
    """(2048,) int16: the sensor's companding of 11-bit codes.

    Codes 0-1023 grow with a step that doubles every 128 codes (after the first 256);
    codes 1024-2047 are the negatives; code 1024 is the saturation value 32767.
    """
    lut = np.zeros(2048, np.int32)
    y = 0
    for x in range(1024):
        lut[x] = y
        lut[1024 + x] = -y
        y += 1 << max(x // 128 - 1, 0)
    lut[1024] = 32767
    return lut.astype(np.int16)


def _distort(p: DepthCameraParams, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    r2 = x * x + y * y
    kr = 1.0 + r2 * (p.k1 + r2 * (p.k2 + r2 * p.k3))
    xd = x * kr + 2 * p.p1 * x * y + p.p2 * (r2 + 2 * x * x)
    yd = y * kr + p.p1 * (r2 + 2 * y * y) + 2 * p.p2 * x * y
    return xd, yd


def undistort(
    p: DepthCameraParams, xd: np.ndarray, yd: np.ndarray, iterations: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """Distorted -> undistorted normalised coordinates (vectorised Newton, analytic Jacobian)."""
    x, y = np.array(xd, float), np.array(yd, float)
    for _ in range(iterations):
        x2, y2 = x * x, y * y
        r2 = x2 + y2
        r4 = r2 * r2
        r6 = r4 * r2
        common = p.k1 * r2 + p.k2 * r4 + p.k3 * r6 + 1.0
        dcommon = p.k1 + 2 * p.k2 * r2 + 3 * p.k3 * r4  # d(common)/d(r2)
        ja = common + 2 * x2 * dcommon + 6 * p.p2 * x + 2 * p.p1 * y
        jb = 2 * x * y * dcommon + 2 * p.p1 * x + 2 * p.p2 * y
        jd = common + 2 * y2 * dcommon + 2 * p.p2 * x + 6 * p.p1 * y
        fx, fy = _distort(p, x, y)
        ex, ey = fx - xd, fy - yd
        det = ja * jd - jb * jb
        dx = (jd * ex - jb * ey) / det
        dy = (-jb * ex + ja * ey) / det
        x -= dx
        y -= dy
        if max(np.abs(dx).max(), np.abs(dy).max()) < 1e-13:
            break
    return x, y


def xz_tables(p: DepthCameraParams, rows: str = "output") -> tuple[np.ndarray, np.ndarray]:
    """(x_table, z_table), each (424, 512) float32.

    ``x_table = 8192 * xu`` and ``z_table = (6250/3) / sqrt(1 + xu^2 + yu^2)`` with
    ``(xu, yu)`` the undistorted normalised ray of pixel centre ``(col + 0.5, row + 0.5)``.
    ``rows="processing"`` flips the tables vertically (libfreenect2's CPU convention).
    """
    if rows not in ("output", "processing"):
        raise ValueError(f"rows must be 'output' or 'processing', got {rows!r}")
    yi, xi = np.mgrid[0:HEIGHT, 0:WIDTH].astype(float)
    xu, yu = undistort(p, (xi + 0.5 - p.cx) / p.fx, (yi + 0.5 - p.cy) / p.fy)
    x_table = (X_SCALE * xu).astype(np.float32)
    z_table = (UNAMBIGUOUS_DIST_MM / np.sqrt(xu * xu + yu * yu + 1.0)).astype(np.float32)
    if rows == "processing":
        x_table, z_table = x_table[::-1].copy(), z_table[::-1].copy()
    return x_table, z_table


def trig_tables(p0: np.ndarray, scale: float = P0_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin), each (3, 3, 424, 512) float32 indexed [frequency, phase step]:
    ``cos(p0 + theta_j)`` and ``sin(-(p0 + theta_j))`` with ``p0 = -P0 * scale``
    (libfreenect2: 0.000031 pi; KeckCAVES: 2 pi / 65536)."""
    p0 = (-np.asarray(p0, np.float64) * scale).astype(np.float32)  # (3, H, W)
    theta = np.asarray(PHASE_OFFSETS_RAD, np.float32)[None, :, None, None]
    angle = p0[:, None] + theta
    return np.cos(angle), np.sin(-angle)
