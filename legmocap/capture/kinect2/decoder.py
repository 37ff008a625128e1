"""Kinect v2 depth decoder: raw 11-bit phase images -> depth (mm) and IR amplitude.

A NumPy rewrite of the pipeline of libfreenect2's CPU depth processor
(``src/cpu_depth_packet_processor.cpp``, thresholds in ``src/depth_packet_processor.cpp``;
Apache-2.0 / GPL-2.0, OpenKinect contributors), with a numba kernel of the same steps
(``backend="numba"``, the default when numba imports) that keeps up with 30 Hz:

1. unpack the 11-bit codes of sub-images 0-8 and expand them with the LUT;
2. per frequency, the phasor ``(a, b) = sum_j (cos, sin)(p0 + theta_j) m_j`` and its
   amplitude (patent US 8,587,771 B2, as cited by libfreenect2);
3. optional joint bilateral filter of the phasors (3 x 3), with the edge test;
4. three-frequency phase unwrapping (80, 16 and 120 MHz; ambiguity 18.75 m), confidence
   test, phase -> z with the x/z tables;
5. optional edge-aware filter, then the [min_depth, max_depth] range.

Output images are in the sensor's libfreenect2 orientation when ``mirror=True``; the
default flips them left-right so that the OpenCV pinhole of
:func:`sensor_intrinsics` gives an un-mirrored (right-handed) point cloud.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legmocap.capture.kinect2.protocol import DepthCameraParams
from legmocap.capture.kinect2.stream import FRAME_BYTES, SUBIMAGE_BYTES
from legmocap.capture.kinect2.tables import (
    HEIGHT,
    P0_SCALE,
    UNAMBIGUOUS_DIST_MM,
    WIDTH,
    lut11to16,
    trig_tables,
    xz_tables,
)
from legmocap.errors import CaptureError
from legmocap.geometry.camera import CameraIntrinsics

__all__ = ["DecoderParams", "DepthDecoder", "sensor_intrinsics", "unpack_codes"]

ROW_BYTES = WIDTH * 11 // 8  # 704


@dataclass(frozen=True)
class DecoderParams:
    """Decoder constants (libfreenect2 defaults) and switches."""

    ab_multiplier: float = 0.6666667
    ab_multiplier_per_frq: tuple[float, float, float] = (1.322581, 1.0, 1.612903)
    ab_output_multiplier: float = 16.0
    joint_bilateral_ab_threshold: float = 3.0
    joint_bilateral_max_edge: float = 2.5
    joint_bilateral_exp: float = 5.0
    individual_ab_threshold: float = 3.0
    ab_threshold: float = 10.0
    ab_confidence_slope: float = -0.5330578
    ab_confidence_offset: float = 0.7694894
    min_dealias_confidence: float = 0.3490659
    max_dealias_confidence: float = 0.6108653
    edge_ab_avg_min_value: float = 50.0
    edge_ab_std_dev_threshold: float = 0.05
    edge_close_delta_threshold: float = 50.0
    edge_far_delta_threshold: float = 30.0
    edge_max_delta_threshold: float = 100.0
    edge_avg_delta_threshold: float = 0.0
    min_depth_mm: float = 500.0
    max_depth_mm: float = 4500.0
    bilateral_filter: bool = True
    edge_aware_filter: bool = True
    table_rows: str = "output"
    mirror: bool = False
    #: P0 units -> radians (libfreenect2 0.000031 pi; KeckCAVES 2 pi / 65536: unverified)
    p0_scale: float = P0_SCALE


_GAUSS = np.array(
    [
        [0.1069973, 0.1131098, 0.1069973],
        [0.1131098, 0.1195716, 0.1131098],
        [0.1069973, 0.1131098, 0.1069973],
    ],
    np.float32,
)


def sensor_intrinsics(params: DepthCameraParams, mirror: bool = False) -> CameraIntrinsics:
    """Pinhole of the decoded images (integer pixel centres, OpenCV distortion order).

    The sensor's parameters refer to libfreenect2's mirrored image with pixel centres at
    +0.5; un-mirroring maps ``cx -> 511.5 - cx`` and flips the sign of ``p2``.
    """
    if mirror:
        cx, p2 = params.cx - 0.5, params.p2
    else:
        cx, p2 = (WIDTH - 0.5) - params.cx, (-params.p2 if params.p2 else 0.0)
    return CameraIntrinsics(
        width=WIDTH,
        height=HEIGHT,
        fx=float(params.fx),
        fy=float(params.fy),
        cx=float(cx),
        cy=float(params.cy - 0.5),
        distortion=(
            float(params.k1),
            float(params.k2),
            float(params.p1),
            float(p2),
            float(params.k3),
        ),
        depth_scale=1000.0,
    )


def _gather_indices() -> tuple[np.ndarray, np.ndarray]:
    """Byte offset (within a sub-image) and bit shift of every output pixel's code."""
    r = np.arange(HEIGHT)
    stream_row = np.where(r < HEIGHT // 2, r, HEIGHT + HEIGHT // 2 - 1 - r)  # 635 - r
    x = np.arange(WIDTH)
    k = (x >> 2) + (x & 3) * 128
    bit = 11 * k
    offset = stream_row[:, None] * ROW_BYTES + (bit >> 3)[None, :]
    shift = np.broadcast_to((bit & 7)[None, :], (HEIGHT, WIDTH))
    return offset.astype(np.int64), np.ascontiguousarray(shift).astype(np.uint32)


_OFFSET, _SHIFT = _gather_indices()


def unpack_codes(raw: bytes | np.ndarray, n_sub: int = 9) -> np.ndarray:
    """(n_sub, 424, 512) uint16 11-bit codes in output orientation (columns 0, 511 = 0)."""
    buf = np.frombuffer(raw, np.uint8) if not isinstance(raw, np.ndarray) else raw
    if buf.size < n_sub * SUBIMAGE_BYTES:
        raise CaptureError(f"raw depth frame of {buf.size} bytes is too short")
    out = np.empty((n_sub, HEIGHT, WIDTH), np.uint16)
    for s in range(n_sub):
        sub = np.zeros(SUBIMAGE_BYTES + 2, np.uint32)
        sub[:SUBIMAGE_BYTES] = buf[s * SUBIMAGE_BYTES : (s + 1) * SUBIMAGE_BYTES]
        word = sub[_OFFSET] | (sub[_OFFSET + 1] << 8) | (sub[_OFFSET + 2] << 16)
        out[s] = (word >> _SHIFT) & 2047
    out[:, :, 0] = 0
    out[:, :, WIDTH - 1] = 0
    return out


class DepthDecoder:
    """Decodes raw frames of one sensor (its depth parameters and P0 tables).

    >>> dec = DepthDecoder(depth_params, p0_tables, DecoderParams())   # doctest: +SKIP
    >>> depth_mm, ir = dec.decode(raw_frame_bytes)                      # (424, 512) float32
    """

    def __init__(
        self,
        depth_params: DepthCameraParams,
        p0_tables: np.ndarray,
        params: DecoderParams | None = None,
        *,
        backend: str = "auto",
    ) -> None:
        self.params = params or DecoderParams()
        self.depth_params = depth_params
        self.lut = lut11to16()
        self.x_table, self.z_table = xz_tables(depth_params, self.params.table_rows)
        self.cos, self.sin = trig_tables(p0_tables, self.params.p0_scale)
        if backend == "auto":
            try:
                from legmocap.capture.kinect2 import _numba_kernels  # noqa: F401

                backend = "numba"
            except ImportError:  # pragma: no cover - numba is a dependency
                backend = "numpy"
        if backend not in ("numpy", "numba"):
            raise ValueError(f"backend must be numpy, numba or auto, got {backend!r}")
        self.backend = backend

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return sensor_intrinsics(self.depth_params, self.params.mirror)

    def decode(self, raw: bytes | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw frame (2,984,960 bytes) -> (depth_mm, ir), each (424, 512) float32.

        Depth 0 = no reading (low amplitude, saturation, failed unwrapping, filtered,
        out of range).
        """
        buf = np.frombuffer(raw, np.uint8) if not isinstance(raw, np.ndarray) else raw
        if buf.size != FRAME_BYTES:
            raise CaptureError(f"raw depth frame of {buf.size} bytes, expected {FRAME_BYTES}")
        if self.backend == "numba":
            from legmocap.capture.kinect2._numba_kernels import decode_frame

            depth, ir = decode_frame(buf, self)
        else:
            depth, ir = self._decode_numpy(buf)
        if not self.params.mirror:
            depth, ir = depth[:, ::-1].copy(), ir[:, ::-1].copy()
        return depth, ir

    def decode_u16(self, raw: bytes | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`decode`, depth rounded to uint16 mm."""
        depth, ir = self.decode(raw)
        return np.rint(depth).astype(np.uint16), ir

    # ------------------------------------------------------------------ NumPy pipeline

    def _decode_numpy(self, buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        m = self.lut[unpack_codes(buf)].astype(np.float32)  # (9, H, W)
        valid_z = self.z_table > 0
        a = np.empty((3, HEIGHT, WIDTH), np.float32)
        b = np.empty_like(a)
        amp = np.empty_like(a)
        for f in range(3):
            mf = m[3 * f : 3 * f + 3]
            af = np.sum(self.cos[f] * mf, axis=0) * np.float32(p.ab_multiplier_per_frq[f])
            bf = np.sum(self.sin[f] * mf, axis=0) * np.float32(p.ab_multiplier_per_frq[f])
            saturated = np.any(mf == 32767, axis=0)
            ampf = np.sqrt(af * af + bf * bf) * np.float32(p.ab_multiplier)
            ok = valid_z & ~saturated
            a[f] = np.where(ok, af, 0)
            b[f] = np.where(ok, bf, 0)
            amp[f] = np.where(valid_z, np.where(saturated, 65535.0, ampf), 0)
        if p.bilateral_filter:
            a, b, edge_ok = self._bilateral(a, b)
        else:
            edge_ok = np.ones((HEIGHT, WIDTH), bool)
        depth, ir_sum = self._unwrap(a, b)
        ir = np.minimum(amp.mean(axis=0) * np.float32(p.ab_output_multiplier), 65535.0)
        if p.edge_aware_filter:
            depth = self._edge_filter(depth, ir_sum, edge_ok)
        in_range = (depth >= p.min_depth_mm) & (depth <= p.max_depth_mm)
        depth = np.where(in_range, depth, 0).astype(np.float32)
        return depth, ir.astype(np.float32)

    def _bilateral(self, a, b):
        p = self.params
        norm2 = a * a + b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(norm2 > 0, 1.0 / np.sqrt(norm2), 0.0).astype(np.float32)
        na, nb = a * inv, b * inv
        threshold = (p.joint_bilateral_ab_threshold / p.ab_multiplier) ** 2
        strong = norm2 >= threshold  # (3, H, W)
        wacc = np.zeros_like(a)
        aacc = np.zeros_like(a)
        bacc = np.zeros_like(a)
        dacc = np.zeros_like(a)
        inner = (slice(None), slice(1, HEIGHT - 1), slice(1, WIDTH - 1))
        c_na, c_nb, c_strong = na[inner], nb[inner], strong[inner]
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                g = _GAUSS[dy + 1, dx + 1]
                sl = (slice(None), slice(1 + dy, HEIGHT - 1 + dy), slice(1 + dx, WIDTH - 1 + dx))
                if dy == 0 and dx == 0:
                    wacc[inner] += g
                    aacc[inner] += g * a[inner]
                    bacc[inner] += g * b[inner]
                    continue
                dist = (1.0 - (na[sl] * c_na + nb[sl] * c_nb)) * 0.5
                # a weak centre pixel takes every neighbour with weight g (exponent 0)
                use = np.where(c_strong, strong[sl], True)
                w = np.where(
                    use,
                    g * np.exp(np.where(c_strong, -1.442695 * p.joint_bilateral_exp, 0.0) * dist),
                    0.0,
                ).astype(np.float32)
                dacc[inner] += np.where(use, dist, 0.0)
                wacc[inner] += w
                aacc[inner] += w * a[sl]
                bacc[inner] += w * b[sl]
        out_a, out_b = a.copy(), b.copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            fa = np.where(wacc > 0, aacc / wacc, 0.0)
            fb = np.where(wacc > 0, bacc / wacc, 0.0)
        out_a[inner] = fa[inner]
        out_b[inner] = fb[inner]
        edge_ok = np.ones((HEIGHT, WIDTH), bool)
        edge_ok[1:-1, 1:-1] = np.all(dacc[inner] < p.joint_bilateral_max_edge, axis=0)
        return out_a, out_b, edge_ok

    def _unwrap(self, a, b):
        p = self.params
        two_pi = np.float32(2 * np.pi)
        phase = np.arctan2(b, a)
        phase = np.where(phase < 0, phase + two_pi, phase)
        phase = np.nan_to_num(phase, nan=0.0)
        amp = np.sqrt(a * a + b * b) * np.float32(p.ab_multiplier)
        ir_sum = amp.sum(axis=0)
        ir_min, ir_max = amp.min(axis=0), amp.max(axis=0)
        t0 = phase[0] / two_pi * 3.0
        t1 = phase[1] / two_pi * 15.0
        t2 = phase[2] / two_pi * 2.0
        t5 = np.floor((t1 - t0) * 0.333333 + 0.5) * 3.0 + t0
        t3 = t5 - t2
        sign = np.where(t3 * 2.0 >= -t3 * 2.0, 1.0, -1.0)
        t3 = t3 * (0.5 * sign)
        t3 = (t3 - np.floor(t3)) * (2.0 * sign)
        c2 = (np.abs(t3) > 0.5) & (np.abs(t3) < 1.5)
        t6 = np.where(c2, t5 + 15.0, t5)
        t7 = np.where(c2, t1 + 15.0, t1)
        t8 = (np.floor((t6 - t2) * 0.5 + 0.5) * 2.0 + t2) * 0.5
        t6 = t6 * 0.333333
        t7 = t7 * 0.066667
        t9 = t8 + t6 + t7
        t10 = t9 * 0.333333
        u6, u7, u8 = t6 * two_pi, t7 * two_pi, t8 * two_pi
        n8 = u7 * 0.826977 - u8 * 0.110264
        n6 = u8 * 0.551318 - u6 * 0.826977
        n7 = u6 * 0.110264 - u7 * 0.551318
        norm = n8 * n8 + n6 * n6 + n7 * n7
        t10 = np.where(t9 >= 0, t10, 0.0)
        ir_x = ir_min if p.ab_confidence_slope > 0 else ir_max
        with np.errstate(divide="ignore"):
            conf = np.exp(
                (np.log(ir_x) * p.ab_confidence_slope * 0.301030 + p.ab_confidence_offset)
                * 3.321928
            )
        conf = np.clip(conf, p.min_dealias_confidence, p.max_dealias_confidence) ** 2
        t10 = np.where(conf >= norm, t10, 0.0)
        weak = (ir_min < p.individual_ab_threshold) | (ir_sum < p.ab_threshold)
        ph = np.where(weak, 0.0, t10)
        depth = self._phase_to_depth(ph)
        return depth.astype(np.float32), ir_sum.astype(np.float32)

    def _phase_to_depth(self, ph):
        z = self.z_table.astype(np.float64)
        depth_linear = z * ph
        max_depth = ph * UNAMBIGUOUS_DIST_MM * 2.0
        ok = (depth_linear > 0) & (max_depth > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            xm = np.where(ok, self.x_table * 90.0 / (max_depth * max_depth * 8192.0), 0.0)
            fit = depth_linear / (1.0 - depth_linear * xm)
        fit = np.where(fit < 0, 0.0, fit)
        return np.where(ok, fit, depth_linear)

    def _edge_filter(self, depth, ir_sum, edge_ok):
        p = self.params
        gated = np.where(edge_ok, depth, 0.0)
        inner = (slice(1, HEIGHT - 1), slice(1, WIDTH - 1))
        acc = np.zeros((HEIGHT - 2, WIDTH - 2), np.float64)
        sq = np.zeros_like(acc)
        dmin = depth[inner].astype(np.float64).copy()
        dmax = dmin.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                sl = (slice(1 + dy, HEIGHT - 1 + dy), slice(1 + dx, WIDTH - 1 + dx))
                s = ir_sum[sl]
                acc += s
                sq += s.astype(np.float64) * s
                if dy == 0 and dx == 0:
                    continue
                g = gated[sl]
                dmin = np.where(g > 0, np.minimum(dmin, g), dmin)
                dmax = np.where(g > 0, np.maximum(dmax, g), dmax)
        std = np.sqrt(np.maximum(sq * 9.0 - acc * acc, 0.0)) / 9.0
        std /= np.maximum(acc / 9.0, p.edge_ab_avg_min_value)
        raw = depth[inner]
        dmin_abs, dmax_abs = np.abs(raw - dmin), np.abs(raw - dmax)
        edge = (
            (raw > 0)
            & (std >= p.edge_ab_std_dev_threshold)
            & (dmin_abs > p.edge_close_delta_threshold)
            & (dmax_abs > p.edge_far_delta_threshold)
            & (np.maximum(dmin_abs, dmax_abs) > p.edge_max_delta_threshold)
            & ((dmin_abs + dmax_abs) * 0.5 > p.edge_avg_delta_threshold)
        )
        out = depth.copy()
        out[inner] = np.where(edge | ~edge_ok[inner], 0.0, raw)
        return out
