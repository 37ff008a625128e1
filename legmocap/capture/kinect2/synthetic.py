"""Forward model of the Kinect v2 depth stream: a depth image -> raw 11-bit frames.

Written from the measurement model, independently of the decoder's code, so that the
decoder can be tested end to end without a sensor (and benchmarked):

* the pixel ray comes from :class:`~legmocap.geometry.camera.CameraIntrinsics`
  (its own undistortion), not from the decoder's x/z tables;
* the modulation phase of frequency k is ``2 pi frac(t / P_k)`` with ``P = (0.9, 4.5,
  0.6)`` in units of ``t = d / 2083.33 mm`` (80, 16 and 120 MHz), where ``t`` solves the
  sensor's depth equation ``z = Z t^2 / (t - kappa)`` (``Z = 2083.33 / |ray|``,
  ``kappa = Z xu 90 / 4166.67^2``: the emitter offset correction of libfreenect2 issue
  #144);
* phase step j records ``B + A cos(psi_k + p0_k + theta_j)`` with
  ``p0_k = -P0_k 0.000031 pi``, companded to the nearest 11-bit code and packed LSB-first
  in the sensor's row and column order.

This checks the implementation, not the physics of a real sensor.
"""

from __future__ import annotations

import functools

import numpy as np

from legmocap.capture.kinect2.protocol import DepthCameraParams
from legmocap.capture.kinect2.stream import FRAME_BYTES, SUBIMAGE_BYTES
from legmocap.geometry.camera import CameraIntrinsics

__all__ = [
    "EXAMPLE_DEPTH_PARAMS",
    "synthetic_p0_tables",
    "encode_raw_frame",
    "pack_codes",
    "plane_depth",
    "sphere_depth",
]

HEIGHT, WIDTH = 424, 512
PERIODS_T = (0.9, 4.5, 0.6)
_D = 6250.0 / 3.0
_STEPS = (0.0, 2.094395, 4.18879)

#: A real sensor's depth parameters as printed in code-iai/iai_kinect2 issue #4
#: (k1 0.0850694, k2 -0.27346 ...); k3 and the tangential terms are typical values.
EXAMPLE_DEPTH_PARAMS = DepthCameraParams(
    fx=367.573,
    fy=367.573,
    cx=256.171,
    cy=209.483,
    k1=0.0850694,
    k2=-0.27346,
    k3=0.0967,
    p1=0.0,
    p2=0.0,
)


def synthetic_p0_tables(seed: int = 0) -> np.ndarray:
    """(3, 424, 512) uint16 smooth phase-offset tables around the values libfreenect2
    notes for the row ends (0x2c9a, 0x08ec, 0x42e8)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH] / np.array([HEIGHT, WIDTH])[:, None, None]
    out = []
    for base in (0x2C9A, 0x08EC, 0x42E8):
        c = rng.normal(size=4) * 3000
        t = base + c[0] * (x - 0.5) ** 2 + c[1] * (y - 0.5) ** 2 + c[2] * x * y + c[3] * x
        out.append(np.clip(t, 0, 65535))
    return np.rint(np.stack(out)).astype(np.uint16)


def _inverse_lut() -> tuple[np.ndarray, np.ndarray]:
    """Companding levels of codes 0..1023 (increasing) for the nearest-code search."""
    levels = np.zeros(1024, np.int64)
    value = 0
    for code in range(1024):
        levels[code] = value
        value += 2 ** max(code // 128 - 1, 0)
    return levels, np.arange(1024)


def _compand(values: np.ndarray) -> np.ndarray:
    """Signed values -> nearest 11-bit code (positive: code, negative: 1024 + code)."""
    levels, _ = _inverse_lut()
    mag = np.minimum(np.abs(np.rint(values)).astype(np.int64), levels[-1])
    i = np.clip(np.searchsorted(levels, mag), 1, 1023)
    nearer_low = (mag - levels[i - 1]) <= (levels[i] - mag)
    code = np.where(nearer_low, i - 1, i)
    code = np.where(mag == 0, 0, code)
    negative = (values < 0) & (code > 0)
    return np.where(negative, 1024 + code, code).astype(np.uint16)


def pack_codes(codes: np.ndarray) -> bytes:
    """(n, 424, 512) 11-bit codes in output orientation -> n sub-images of 298,496 bytes.

    Output row r is stream row r (r < 212) or 635 - r; column c is value
    ``(c >> 2) + 128 (c & 3)`` of its 704-byte row, packed LSB-first.
    """
    codes = np.asarray(codes, np.uint16)
    n = codes.shape[0]
    r = np.arange(HEIGHT)
    stream_rows = np.where(r < 212, r, 635 - r)
    c = np.arange(WIDTH)
    k = (c >> 2) + 128 * (c & 3)
    ordered = np.zeros((n, HEIGHT, WIDTH), np.uint16)
    ordered[:, stream_rows[:, None], k[None, :]] = codes
    bits = (ordered[..., None] >> np.arange(11, dtype=np.uint16)) & 1  # (n, H, 512, 11)
    packed = np.packbits(
        bits.reshape(n, HEIGHT, WIDTH * 11).astype(np.uint8), axis=-1, bitorder="little"
    )
    assert packed.shape[-1] == 704
    return packed.tobytes()


@functools.lru_cache(maxsize=4)
def _device_rays(params: DepthCameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised rays of libfreenect2's image (pixel centres at +0.5)."""
    cam = CameraIntrinsics(
        WIDTH,
        HEIGHT,
        params.fx,
        params.fy,
        params.cx - 0.5,
        params.cy - 0.5,
        (params.k1, params.k2, params.p1, params.p2, params.k3),
    )
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(float)
    return cam.undistort_normalised(u, v, iterations=40)


def encode_raw_frame(
    depth_mm: np.ndarray,
    params: DepthCameraParams,
    p0_tables: np.ndarray,
    *,
    amplitude: float | np.ndarray = 300.0,
    ambient: float = 20.0,
    noise_counts: float = 0.0,
    rng: np.random.Generator | None = None,
    mirror: bool = False,
    table_rows: str = "output",
    saturated: np.ndarray | None = None,
) -> bytes:
    """Raw frame (2,984,960 bytes) whose decoding is ``depth_mm``.

    depth_mm : (424, 512) z in mm in the decoded image orientation (un-mirrored unless
        ``mirror``); 0 = no return (amplitude 0).
    amplitude : modulation amplitude in raw counts (scalar or (424, 512)).
    noise_counts : std of Gaussian noise added to every raw sample.
    table_rows : which image rows the sensor's x/z geometry follows ("output" or
        "processing"), to model either answer of the open orientation question.
    saturated : (424, 512) bool pixels recorded as saturated (code 1024).
    """
    z = np.asarray(depth_mm, float)
    amp = np.broadcast_to(np.asarray(amplitude, float), z.shape).copy()
    sat = np.zeros(z.shape, bool) if saturated is None else np.asarray(saturated, bool)
    if not mirror:  # to libfreenect2's mirrored orientation
        z, amp, sat = z[:, ::-1], amp[:, ::-1], sat[:, ::-1]
    xu, yu = _device_rays(params)
    if table_rows == "processing":
        xu, yu = xu[::-1], yu[::-1]
    zz = _D / np.sqrt(1.0 + xu * xu + yu * yu)
    kappa = zz * xu * 90.0 / (2 * _D) ** 2
    with np.errstate(invalid="ignore"):
        t = (z + np.sqrt(np.maximum(z * z - 4.0 * zz * z * kappa, 0.0))) / (2.0 * zz)
    amp = np.where(z > 0, amp, 0.0)
    p0 = -np.asarray(p0_tables, float) * 0.000031 * np.pi
    rng = rng or np.random.default_rng(0)
    codes = np.zeros((10, HEIGHT, WIDTH), np.uint16)
    for k, period in enumerate(PERIODS_T):
        psi = 2 * np.pi * np.mod(t / period, 1.0)
        for j, theta in enumerate(_STEPS):
            value = ambient + amp * np.cos(psi + p0[k] + theta)
            if noise_counts > 0:
                value = value + rng.normal(0.0, noise_counts, value.shape)
            code = _compand(value)
            codes[3 * k + j] = np.where(sat, 1024, code)
    codes[9] = _compand(np.full(z.shape, ambient))
    data = pack_codes(codes)
    assert len(data) == FRAME_BYTES == 10 * SUBIMAGE_BYTES
    return data


def plane_depth(cam: CameraIntrinsics, normal: np.ndarray, distance_mm: float) -> np.ndarray:
    """(H, W) z in mm of the plane ``n . p = distance`` seen through ``cam``."""
    rays = cam.pixel_rays()
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    denom = rays[..., 0] * n[0] + rays[..., 1] * n[1] + n[2]
    with np.errstate(divide="ignore"):
        z = distance_mm / denom
    return np.where(denom > 1e-6, z, 0.0)


def sphere_depth(
    cam: CameraIntrinsics, centre_mm: np.ndarray, radius_mm: float, background_mm: float = 0.0
) -> np.ndarray:
    """(H, W) z in mm of the front of a sphere (``background_mm`` where the ray misses)."""
    rays = cam.pixel_rays()
    d = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=-1)  # z = 1 rays
    c = np.asarray(centre_mm, float)
    a = np.sum(d * d, axis=-1)
    b = -2.0 * (d @ c)
    cc = c @ c - radius_mm**2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / (2 * a)
    return np.where(disc > 0, s, background_mm)
