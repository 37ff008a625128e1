"""numba kernels of :mod:`legmocap.capture.kinect2.decoder` (same steps, per pixel).

Kept numerically equal to the NumPy pipeline (tests compare them); rows run in parallel.
Unless ``NUMBA_THREADING_LAYER`` is set, the fork-safe ``workqueue`` layer is chosen: with
GNU OpenMP a later ``fork()`` (multiprocessing, dask) would abort the process.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

H, W = 424, 512
SUB = 298496
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}  # no nnan/ninf: NaN checks stay


@numba.njit(parallel=True, cache=True)
def _stage1(buf, offset, shift, lut, cos, sin, z_table, mult, ab_multiplier, a, b, amp):
    for r in numba.prange(H):
        m = np.empty(9, np.float32)
        for c in range(W):  # noqa: B007
            sat = False
            for s in range(9):
                if c == 0 or c == W - 1:
                    v = lut[0]
                else:
                    o = s * SUB + offset[r, c]
                    word = (
                        np.uint32(buf[o])
                        | (np.uint32(buf[o + 1]) << 8)
                        | (np.uint32(buf[o + 2]) << 16)
                    )
                    v = lut[(word >> shift[r, c]) & 2047]
                m[s] = v
            for f in range(3):
                if z_table[r, c] <= 0:
                    a[f, r, c] = 0.0
                    b[f, r, c] = 0.0
                    amp[f, r, c] = 0.0
                    continue
                sat = m[3 * f] == 32767 or m[3 * f + 1] == 32767 or m[3 * f + 2] == 32767
                if sat:
                    a[f, r, c] = 0.0
                    b[f, r, c] = 0.0
                    amp[f, r, c] = 65535.0
                    continue
                av = np.float32(0.0)
                bv = np.float32(0.0)
                for j in range(3):
                    av += cos[f, j, r, c] * m[3 * f + j]
                    bv += sin[f, j, r, c] * m[3 * f + j]
                av *= mult[f]
                bv *= mult[f]
                a[f, r, c] = av
                b[f, r, c] = bv
                amp[f, r, c] = math.sqrt(av * av + bv * bv) * ab_multiplier


@numba.njit(parallel=True, cache=True)
def _normalise(a, b, na, nb, n2):
    for r in numba.prange(H):
        for f in range(3):
            for c in range(W):
                av = a[f, r, c]
                bv = b[f, r, c]
                q = av * av + bv * bv
                inv = np.float32(1.0) / math.sqrt(q) if q > 0 else np.float32(0.0)
                na[f, r, c] = av * inv
                nb[f, r, c] = bv * inv
                n2[f, r, c] = q


def exp_coefficients(exp_coef: float) -> np.ndarray:
    """Polynomial (degree 6, increasing powers) of exp(-exp_coef x / 8) on [0, 1]; the
    kernel raises it to the 8th power (error < 1e-6), which vectorises unlike exp."""
    xs = np.linspace(0.0, 1.0, 200)
    fit = np.polynomial.chebyshev.Chebyshev.fit(xs, np.exp(-exp_coef / 8.0 * xs), 6)
    return fit.convert(kind=np.polynomial.Polynomial).coef.astype(np.float32)


@numba.njit(parallel=True, cache=True, fastmath=FAST)
def _bilateral(a, b, gauss, threshold, ec, max_edge, fa, fb, edge_ok):
    na = np.empty_like(a)
    nb = np.empty_like(a)
    n2 = np.empty_like(a)
    _normalise(a, b, na, nb, n2)
    g0 = gauss[1, 1]
    one = np.float32(1.0)
    for r in numba.prange(H):
        if r < 1 or r > H - 2:
            for f in range(3):
                for c in range(W):
                    fa[f, r, c] = a[f, r, c]
                    fb[f, r, c] = b[f, r, c]
            for c in range(W):
                edge_ok[r, c] = True
            continue
        wacc = np.empty(W, np.float32)
        aacc = np.empty(W, np.float32)
        bacc = np.empty(W, np.float32)
        dacc = np.empty(W, np.float32)
        sc = np.empty(W, np.float32)
        ok = np.ones(W, np.bool_)
        for f in range(3):
            nar = na[f, r]
            nbr = nb[f, r]
            n2r = n2[f, r]
            ar = a[f, r]
            br = b[f, r]
            for c in range(W):
                wacc[c] = g0
                aacc[c] = g0 * ar[c]
                bacc[c] = g0 * br[c]
                dacc[c] = 0.0
                sc[c] = one if n2r[c] >= threshold else np.float32(0.0)
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if dy == 0 and dx == 0:
                        continue
                    g = gauss[dy + 1, dx + 1]
                    nao = na[f, r + dy]
                    nbo = nb[f, r + dy]
                    n2o = n2[f, r + dy]
                    ao = a[f, r + dy]
                    bo = b[f, r + dy]
                    for c in range(1, W - 1):
                        cc = c + dx
                        dist = (one - (nao[cc] * nar[c] + nbo[cc] * nbr[c])) * np.float32(0.5)
                        q = ec[6] * dist + ec[5]
                        q = q * dist + ec[4]
                        q = q * dist + ec[3]
                        q = q * dist + ec[2]
                        q = q * dist + ec[1]
                        q = q * dist + ec[0]
                        q = q * q
                        q = q * q
                        e = q * q  # exp(-exp_coef * dist)
                        so = one if n2o[cc] >= threshold else np.float32(0.0)
                        # a strong centre takes strong neighbours with the range weight;
                        # a weak centre takes every neighbour with the spatial weight only
                        use = sc[c] * so + (one - sc[c])
                        w = g * use * (sc[c] * e + (one - sc[c]))
                        dacc[c] += use * dist
                        wacc[c] += w
                        aacc[c] += w * ao[cc]
                        bacc[c] += w * bo[cc]
            for c in range(1, W - 1):
                ok[c] = ok[c] and dacc[c] < max_edge
                fa[f, r, c] = aacc[c] / wacc[c]
                fb[f, r, c] = bacc[c] / wacc[c]
            fa[f, r, 0] = ar[0]
            fb[f, r, 0] = br[0]
            fa[f, r, W - 1] = ar[W - 1]
            fb[f, r, W - 1] = br[W - 1]
        for c in range(W):
            edge_ok[r, c] = True if (c == 0 or c == W - 1) else ok[c]


def _atan_coefficients() -> tuple[float, ...]:
    """atan(t) = t * P(t^2) on [0, 1], P of degree 11 (error < 1e-9 rad)."""
    t = np.linspace(0.0, 1.0, 2001)
    s = t * t
    y = np.where(t > 0, np.arctan(t) / np.where(t > 0, t, 1.0), 1.0)
    fit = np.polynomial.chebyshev.Chebyshev.fit(s, y, 11)
    return tuple(float(c) for c in fit.convert(kind=np.polynomial.Polynomial).coef)


_ATAN = _atan_coefficients()
A0, A1, A2, A3, A4, A5, A6, A7, A8, A9, A10, A11 = _ATAN


@numba.njit(cache=True, inline="always")
def _phase(av, bv):
    """atan2(b, a) wrapped to [0, 2 pi), 0 for a = b = 0 (polynomial, no libm call)."""
    x = float(av)
    y = float(bv)
    ax = abs(x)
    ay = abs(y)
    mx = max(ax, ay)
    if not mx > 0:  # also NaN
        return 0.0
    t = min(ax, ay) / mx
    s = t * t
    p = A11
    p = p * s + A10
    p = p * s + A9
    p = p * s + A8
    p = p * s + A7
    p = p * s + A6
    p = p * s + A5
    p = p * s + A4
    p = p * s + A3
    p = p * s + A2
    p = p * s + A1
    p = p * s + A0
    r = t * p
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0:
        r = math.pi - r
    if y < 0:
        r = -r
    if r < 0:
        r += 2.0 * math.pi
    return r


@numba.njit(parallel=True, cache=True, fastmath=FAST)
def _stage2(a, b, amp_raw, z_table, x_table, k, depth, ir_sum_out, ir_out):
    # k: ab_multiplier, individual_thr, ab_thr, slope, offset, min_conf, max_conf,
    #    ab_output_multiplier
    two_pi = 2.0 * math.pi
    for r in numba.prange(H):
        for c in range(W):
            ph0 = _phase(a[0, r, c], b[0, r, c])
            ph1 = _phase(a[1, r, c], b[1, r, c])
            ph2 = _phase(a[2, r, c], b[2, r, c])
            am0 = math.sqrt(a[0, r, c] ** 2 + b[0, r, c] ** 2) * k[0]
            am1 = math.sqrt(a[1, r, c] ** 2 + b[1, r, c] ** 2) * k[0]
            am2 = math.sqrt(a[2, r, c] ** 2 + b[2, r, c] ** 2) * k[0]
            ir_sum = am0 + am1 + am2
            ir_min = min(am0, min(am1, am2))
            ir_max = max(am0, max(am1, am2))
            ir_sum_out[r, c] = ir_sum
            ir_out[r, c] = min(
                (amp_raw[0, r, c] + amp_raw[1, r, c] + amp_raw[2, r, c]) / 3.0 * k[7], 65535.0
            )
            t10 = 0.0
            if not (ir_min < k[1] or ir_sum < k[2]):
                t0 = ph0 / two_pi * 3.0
                t1 = ph1 / two_pi * 15.0
                t2 = ph2 / two_pi * 2.0
                t5 = math.floor((t1 - t0) * 0.333333 + 0.5) * 3.0 + t0
                t3 = t5 - t2
                sign = 1.0 if t3 * 2.0 >= -t3 * 2.0 else -1.0
                t3 = t3 * 0.5 * sign
                t3 = (t3 - math.floor(t3)) * 2.0 * sign
                c2 = abs(t3) > 0.5 and abs(t3) < 1.5
                t6 = t5 + 15.0 if c2 else t5
                t7 = t1 + 15.0 if c2 else t1
                t8 = (math.floor((t6 - t2) * 0.5 + 0.5) * 2.0 + t2) * 0.5
                t6 *= 0.333333
                t7 *= 0.066667
                t9 = t8 + t6 + t7
                t10 = t9 * 0.333333
                u6 = t6 * two_pi
                u7 = t7 * two_pi
                u8 = t8 * two_pi
                n8 = u7 * 0.826977 - u8 * 0.110264
                n6 = u8 * 0.551318 - u6 * 0.826977
                n7 = u6 * 0.110264 - u7 * 0.551318
                norm = n8 * n8 + n6 * n6 + n7 * n7
                if t9 < 0:
                    t10 = 0.0
                # the confidence bound lies in [min_conf^2, max_conf^2]: log/exp only
                # when norm falls in between
                if norm > k[6] * k[6]:
                    t10 = 0.0
                elif norm > k[5] * k[5]:
                    ir_x = ir_min if k[3] > 0 else ir_max
                    conf = math.exp((math.log(ir_x) * k[3] * 0.301030 + k[4]) * 3.321928)
                    conf = min(k[6], max(k[5], conf))
                    if conf * conf < norm:
                        t10 = 0.0
            zt = z_table[r, c]
            dl = zt * t10
            md = t10 * (6250.0 / 3.0) * 2.0
            if dl > 0 and md > 0:
                xm = x_table[r, c] * 90.0 / (md * md * 8192.0)
                fit = dl / (1.0 - dl * xm)
                depth[r, c] = fit if fit > 0 else 0.0
            else:
                depth[r, c] = dl


@numba.njit(parallel=True, cache=True)
def _edge(depth, ir_sum, edge_ok, k, use_edge, out):
    # k: avg_min, std_thr, close, far, max_delta, avg_delta, min_depth, max_depth
    for r in numba.prange(H):
        for c in range(W):
            raw = depth[r, c]
            v = raw
            if use_edge and r >= 1 and c >= 1 and r <= H - 2 and c <= W - 2:
                acc = 0.0
                sq = 0.0
                dmin = raw
                dmax = raw
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        s = ir_sum[r + dy, c + dx]
                        acc += s
                        sq += s * s
                        if dy == 0 and dx == 0:
                            continue
                        if edge_ok[r + dy, c + dx]:
                            g = depth[r + dy, c + dx]
                            if g > 0:
                                dmin = min(dmin, g)
                                dmax = max(dmax, g)
                std = math.sqrt(max(sq * 9.0 - acc * acc, 0.0)) / 9.0
                std /= max(acc / 9.0, k[0])
                d1 = abs(raw - dmin)
                d2 = abs(raw - dmax)
                edge = (
                    raw > 0
                    and std >= k[1]
                    and d1 > k[2]
                    and d2 > k[3]
                    and max(d1, d2) > k[4]
                    and (d1 + d2) * 0.5 > k[5]
                )
                if edge or not edge_ok[r, c]:
                    v = 0.0
            if not (v >= k[6] and v <= k[7]):
                v = 0.0
            out[r, c] = v


def decode_frame(buf: np.ndarray, dec) -> tuple[np.ndarray, np.ndarray]:
    """Decode one raw frame with the tables of ``dec`` (a DepthDecoder)."""
    from legmocap.capture.kinect2.decoder import _GAUSS, _OFFSET, _SHIFT

    p = dec.params
    buf = np.ascontiguousarray(buf)
    padded = np.zeros(buf.size + 4, np.uint8)
    padded[: buf.size] = buf
    a = np.empty((3, H, W), np.float32)
    b = np.empty_like(a)
    amp = np.empty_like(a)
    mult = np.asarray(p.ab_multiplier_per_frq, np.float32)
    _stage1(
        padded,
        _OFFSET,
        _SHIFT,
        dec.lut.astype(np.float32),
        dec.cos,
        dec.sin,
        dec.z_table,
        mult,
        np.float32(p.ab_multiplier),
        a,
        b,
        amp,
    )
    edge_ok = np.ones((H, W), np.bool_)
    if p.bilateral_filter:
        fa = np.empty_like(a)
        fb = np.empty_like(b)
        threshold = (p.joint_bilateral_ab_threshold / p.ab_multiplier) ** 2
        exp_table = exp_coefficients(1.442695 * p.joint_bilateral_exp)
        _bilateral(
            a,
            b,
            _GAUSS,
            np.float32(threshold),
            exp_table,
            np.float32(p.joint_bilateral_max_edge),
            fa,
            fb,
            edge_ok,
        )
        a, b = fa, fb
    depth = np.empty((H, W), np.float32)
    ir_sum = np.empty((H, W), np.float32)
    ir = np.empty((H, W), np.float32)
    k2 = np.array(
        [
            p.ab_multiplier,
            p.individual_ab_threshold,
            p.ab_threshold,
            p.ab_confidence_slope,
            p.ab_confidence_offset,
            p.min_dealias_confidence,
            p.max_dealias_confidence,
            p.ab_output_multiplier,
        ]
    )
    _stage2(a, b, amp, dec.z_table, dec.x_table, k2, depth, ir_sum, ir)
    k3 = np.array(
        [
            p.edge_ab_avg_min_value,
            p.edge_ab_std_dev_threshold,
            p.edge_close_delta_threshold,
            p.edge_far_delta_threshold,
            p.edge_max_delta_threshold,
            p.edge_avg_delta_threshold,
            p.min_depth_mm,
            p.max_depth_mm,
        ]
    )
    out = np.empty((H, W), np.float32)
    _edge(depth, ir_sum, edge_ok, k3, bool(p.edge_aware_filter), out)
    return out, ir
