"""Frame processing speed on one CPU core, against the first implementation (v1).

Simulates a trial (``legmocap.simulate``: medium body, ``--level realistic`` by default),
renders the frames and the background once (not timed), then processes every frame with
:class:`legmocap.preprocess.processor.FrameProcessor` (the current code) and with the v1
reference kept below (E1's first exact fast outlier removal, numpy pixel pass and voxel
keys), alternating frame by frame in the same process so that load on the machine affects
both alike. Prints the CPU time per frame (``time.process_time``) of the whole processing
and of the outlier removal alone, the ratio v1 / current, and checks that both give the
identical cloud (points, foreground, depth, normals) on every frame.

The process is pinned to one core and numba / BLAS use one thread (set before numpy is
imported).

Usage::

    .venv/bin/python benchmarks/preprocess_speed.py [--level realistic] [--body medium]
        [--motion flex90] [--seconds 2] [--normals] [--cpu 0]
"""

from __future__ import annotations

import os

for _var in (
    "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
    "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS",
):  # fmt: skip
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

from legmocap.errors import FormatError  # noqa: E402
from legmocap.preprocess.artifacts import hole_dense_mask  # noqa: E402
from legmocap.preprocess.cloud import ProcessedCloud  # noqa: E402
from legmocap.preprocess.floor import floor_keep_mask  # noqa: E402
from legmocap.preprocess.normals import image_normals  # noqa: E402
from legmocap.preprocess.outliers import outlier_thresholds  # noqa: E402
from legmocap.preprocess.voxel import _average  # noqa: E402

# --- v1 reference (legmocap/preprocess at commit 7c951a3), kept to measure against ---------

_NBINS = 64
_REL = 1e-9  # bounds closer than this to the threshold are settled exactly


def _rectangles() -> np.ndarray:
    """Cell rectangles (x0, x1, y0, y1) relative to the point tried by the fast certificate:
    squares and rectangles for surfaces slanted along x or y (their k nearest spread along
    the other axis), centred, then shifted to each side (points at a silhouette edge)."""
    out = []
    for shift in range(5):
        for a, b in ((6, 6), (4, 9), (9, 4), (3, 12), (12, 3), (8, 8)):
            dx, dy = [(0, 0), (a, 0), (-a, 0), (0, b), (0, -b)][shift]
            if shift and (a, b) == (8, 8):
                continue
            out.append((dx - a, dx + a, dy - b, dy + b))
    for a in (7, 9):  # quadrants: points at a corner of the silhouette
        for sx in (-1, 1):
            for sy in (-1, 1):
                out.append((min(0, sx * 2 * a), max(0, sx * 2 * a), min(0, sy * 2 * a),
                            max(0, sy * 2 * a)))  # fmt: skip
    return np.array(out, dtype=np.int64)


_RECTS = _rectangles()


@numba.njit(cache=False)
def _kernel(p, z, xn, yn, gx, gy, ncx, ncy, x0, y0, cs, tau, k):  # pragma: no cover - jitted
    n = p.shape[0]
    ncell = ncx * ncy
    start = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        start[gy[i] * ncx + gx[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = gy[i] * ncx + gx[i]
        order[fill[c]] = i
        fill[c] += 1
    # the points in cell order, one array per coordinate: contiguous windows
    psx = np.empty(n, np.float64)
    psy = np.empty(n, np.float64)
    psz = np.empty(n, np.float64)
    for oi in range(n):
        psx[oi] = p[order[oi], 0]
        psy[oi] = p[order[oi], 1]
        psz[oi] = p[order[oi], 2]
    d2b = np.empty(n, np.float64)
    # summed-area tables over the cells: count, sum of x, y, z, sum of |p|^2
    sat = np.zeros((5, ncy + 1, ncx + 1), np.float64)
    for i in range(n):
        cy = gy[i] + 1
        cx = gx[i] + 1
        sat[0, cy, cx] += 1.0
        sat[1, cy, cx] += p[i, 0]
        sat[2, cy, cx] += p[i, 1]
        sat[3, cy, cx] += p[i, 2]
        sat[4, cy, cx] += p[i, 0] ** 2 + p[i, 1] ** 2 + p[i, 2] ** 2
    for ch in range(5):
        for cy in range(1, ncy + 1):
            for cx in range(1, ncx + 1):
                sat[ch, cy, cx] += (
                    sat[ch, cy - 1, cx] + sat[ch, cy, cx - 1] - sat[ch, cy - 1, cx - 1]
                )
    rects = _RECTS
    keep = np.zeros(n, np.bool_)
    stage = np.zeros(n, np.int8)
    buf = np.empty(n, np.float64)
    hc = np.zeros(_NBINS, np.int64)
    sqb = np.sqrt(np.arange(_NBINS + 1) / _NBINS)
    for oi in range(n):
        i = order[oi]
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        pp = px * px + py * py + pz * pz
        t = tau[i]
        # 1. fast certificate: RMS distance over rectangles of cells around the point
        decided = False
        for ri in range(rects.shape[0]):
            x0r = max(0, gx[i] + rects[ri, 0])
            x1r = min(ncx - 1, gx[i] + rects[ri, 1]) + 1
            y0r = max(0, gy[i] + rects[ri, 2])
            y1r = min(ncy - 1, gy[i] + rects[ri, 3]) + 1
            if x1r <= x0r or y1r <= y0r:
                continue
            cnt = sat[0, y1r, x1r] - sat[0, y0r, x1r] - sat[0, y1r, x0r] + sat[0, y0r, x0r]
            if cnt - 1.0 < k:
                continue
            sx = sat[1, y1r, x1r] - sat[1, y0r, x1r] - sat[1, y1r, x0r] + sat[1, y0r, x0r]
            sy = sat[2, y1r, x1r] - sat[2, y0r, x1r] - sat[2, y1r, x0r] + sat[2, y0r, x0r]
            sz = sat[3, y1r, x1r] - sat[3, y0r, x1r] - sat[3, y1r, x0r] + sat[3, y0r, x0r]
            sq = sat[4, y1r, x1r] - sat[4, y0r, x1r] - sat[4, y1r, x0r] + sat[4, y0r, x0r]
            val = sq - 2.0 * (px * sx + py * sy + pz * sz) + cnt * pp
            if val < 0.0:
                val = 0.0
            if np.sqrt(val / (cnt - 1.0)) <= t * (1.0 - _REL):
                keep[i] = True
                stage[i] = 1
                decided = True
                break
        if decided:
            continue
        # 2. exact: every neighbour within R
        rad = 1.6 * t
        for _ in range(64):
            full = z[i] - rad <= 1e-9
            if full:
                cx0, cx1, cy0, cy1 = 0, ncx - 1, 0, ncy - 1
            else:
                dx = rad * np.sqrt(1.0 + xn[i] * xn[i]) / (z[i] - rad)
                dy = rad * np.sqrt(1.0 + yn[i] * yn[i]) / (z[i] - rad)
                cx0 = max(0, int(np.floor((xn[i] - dx - x0) / cs)) - 1)
                cx1 = min(ncx - 1, int(np.floor((xn[i] + dx - x0) / cs)) + 1)
                cy0 = max(0, int(np.floor((yn[i] - dy - y0) / cs)) - 1)
                cy1 = min(ncy - 1, int(np.floor((yn[i] + dy - y0) / cs)) + 1)
            r2 = rad * rad
            inv = _NBINS / r2
            c = 0
            for b in range(_NBINS):
                hc[b] = 0
            for cy in range(cy0, cy1 + 1):
                # the cells cx0..cx1 of a row hold a contiguous run of the sorted points:
                # squared distances first (a branch-free loop the compiler vectorises)
                lo = start[cy * ncx + cx0]
                hi = start[cy * ncx + cx1 + 1]
                for oj in range(lo, hi):
                    ex = psx[oj] - px
                    ey = psy[oj] - py
                    ez = psz[oj] - pz
                    d2b[oj - lo] = ex * ex + ey * ey + ez * ez
                for jj in range(hi - lo):
                    d2 = d2b[jj]
                    if (full or d2 <= r2) and lo + jj != oi:
                        buf[c] = d2
                        c += 1
                        if not full:
                            bb = int(d2 * inv)
                            if bb >= _NBINS:
                                bb = _NBINS - 1
                            hc[bb] += 1
            if full:
                kk = min(k, c)
                if kk == 0:
                    break
                part = np.sqrt(np.sort(buf[:c]))
                keep[i] = part[:kk].sum() / kk <= t
                stage[i] = 5
                break
            if c >= k:
                # bins of squared distance: bin b holds distances in [sqb[b], sqb[b+1]] R
                cum = 0
                slb = 0.0
                sub = 0.0
                lb = 0.0
                ub = 0.0
                for b in range(_NBINS):
                    if cum + hc[b] >= k:
                        m = k - cum
                        lb = (slb + m * sqb[b] * rad) / k
                        ub = (sub + m * sqb[b + 1] * rad) / k
                        break
                    cum += hc[b]
                    slb += hc[b] * sqb[b] * rad
                    sub += hc[b] * sqb[b + 1] * rad
                stage[i] = 2
                if ub <= t * (1.0 - _REL):
                    keep[i] = True
                elif lb > t * (1.0 + _REL):
                    keep[i] = False
                else:
                    stage[i] = 3
                    part = np.sqrt(np.partition(buf[:c], k - 1)[:k])
                    keep[i] = part.sum() / k <= t
                break
            slb = 0.0
            for b in range(_NBINS):
                slb += hc[b] * sqb[b] * rad
            if (slb + (k - c) * rad) / k > t * (1.0 + _REL):
                stage[i] = 4
                break  # outlier (by a lower bound of the distance sum)
            s = 0.0
            for jj in range(c):
                s += np.sqrt(buf[jj])
            if (s + (k - c) * rad) / k > t * (1.0 + _REL):
                stage[i] = 4
                break  # outlier (by the exact distance sum)
            rad *= 2.0
    return keep, stage


def _v1_inlier_mask(points_m, k, thresholds_m, *, cell_size=1.0 / 365.0):
    """v1 ``statistical_inlier_mask``."""
    p = np.ascontiguousarray(points_m, dtype=np.float64)
    n = len(p)
    tau = np.broadcast_to(np.asarray(thresholds_m, float), (n,)).astype(np.float64)
    if n < 2:
        return np.zeros(n, bool)
    if np.any(p[:, 2] <= 0):
        raise ValueError("statistical_inlier_mask: points must have z > 0")
    kk = min(int(k), n - 1)
    xn = p[:, 0] / p[:, 2]
    yn = p[:, 1] / p[:, 2]
    x0, y0 = xn.min(), yn.min()
    gx = np.floor((xn - x0) / cell_size).astype(np.int64)
    gy = np.floor((yn - y0) / cell_size).astype(np.int64)
    ncx, ncy = int(gx.max()) + 1, int(gy.max()) + 1
    # distances from centred coordinates (smaller cancellation in the block sums); the
    # ball-to-box bound from the true depths and normalised coordinates
    pc = np.ascontiguousarray(p - p.mean(axis=0))
    z = np.ascontiguousarray(p[:, 2])
    keep, _ = _kernel(pc, z, xn, yn, gx, gy, ncx, ncy, x0, y0, cell_size, tau, kk)
    return keep


@numba.njit(cache=False)
def _voxel_ids(keys):  # pragma: no cover - jitted
    n = keys.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    table_key = np.empty(size, np.int64)
    table_id = np.full(size, -1, np.int64)
    ids = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        key = keys[i]
        h = (key * np.int64(-7046029254386353131)) & (size - 1)  # Fibonacci hashing
        while True:
            if table_id[h] < 0:
                table_id[h] = m
                table_key[h] = key
                ids[i] = m
                m += 1
                break
            if table_key[h] == key:
                ids[i] = table_id[h]
                break
            h = (h + 1) & (size - 1)
    return ids, m


def _v1_voxel_average(points_m, voxel_size_m, normals=None):
    """v1 ``voxel_average``."""
    p = np.ascontiguousarray(points_m, dtype=np.float64)
    if len(p) == 0:
        return p.reshape(0, 3), None if normals is None else np.zeros((0, 3))
    idx = np.floor(p / voxel_size_m).astype(np.int64)
    idx -= idx.min(axis=0)
    dims = idx.max(axis=0) + 1
    keys = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    ids, m = _voxel_ids(keys)
    nrm = p if normals is None else np.ascontiguousarray(normals, dtype=np.float64)
    out, nout = _average(p, nrm, ids, m, normals is not None)
    return out, None if normals is None else nout


def _v1_process(fp, depth, time_s):
    """v1 ``FrameProcessor.process`` (the same FrameProcessor's tables)."""
    c = fp.config
    depth = np.asarray(depth)
    if depth.shape != fp.shape:
        raise FormatError(f"depth frame is {depth.shape}, the camera is {fp.shape}")
    # the motion-artifact mask came later (session 7): v1 gets the same masked depth
    artifact = hole_dense_mask(depth, c.motion_artifact_radius_px, c.motion_artifact_hole_fraction)
    depth = np.where(artifact, 0, depth).astype(depth.dtype, copy=False)
    scale = np.float32(1.0 / fp.intrinsics.depth_scale)
    depth_m = depth.astype(np.float32) * scale
    flat = depth_m.ravel()
    keep = (flat >= c.min_depth_m) & (flat <= c.max_depth_m) & (flat > 0)
    keep &= flat < fp._threshold
    idx = np.flatnonzero(keep)
    z = flat[idx].astype(np.float64)
    points = np.column_stack([fp._rx[idx] * z, fp._ry[idx] * z, z])
    if np.isfinite(fp._floor[0]) and len(points):
        sel = floor_keep_mask(points, fp._floor, c.floor_margin_m)
        idx, points = idx[sel], points[sel]
    if c.outlier_removal and len(points):
        tau = outlier_thresholds(
            points, c.outlier_mean_distance_m, c.outlier_mean_distance_px, fp.intrinsics.fx
        )
        sel = _v1_inlier_mask(points, c.outlier_neighbours, tau, cell_size=1.0 / fp.intrinsics.fx)
        idx, points = idx[sel], points[sel]
    foreground = np.zeros(flat.shape, bool)
    foreground[idx] = True
    normals = None
    if c.estimate_normals:
        index = np.full(flat.shape, -1, np.int64)
        index[idx] = np.arange(len(idx))
        normals = image_normals(
            index.reshape(fp.shape), points, c.normal_radius_px, c.normal_max_jump_m
        )
    points, normals = _v1_voxel_average(points, c.voxel_size_m, normals)
    return ProcessedCloud(
        points_m=points,
        normals=normals,
        depth_m=depth_m,
        foreground=foreground.reshape(fp.shape),
        time_s=float(time_s),
    )


# --- the benchmark -------------------------------------------------------------------------


def _simulate(motion: str, body_name: str, level: str, seconds: float, fps: float, seed: int):
    from legmocap.simulate.body import build_body
    from legmocap.simulate.effects import effects_preset
    from legmocap.simulate.simulator import TrialSimulator

    effects = effects_preset(level)
    body = build_body(body_name)
    sim = TrialSimulator(body, motion, fps=fps, duration_s=seconds, effects=effects, seed=seed)
    bg = TrialSimulator(body, None, fps=fps, effects=effects, seed=seed + 1)
    background = np.stack([bg.render(i) for i in range(len(bg))])
    dropped = {int(i) for i in sim.dropped}
    frames = [(sim.render(i), float(sim.times_s[i])) for i in range(len(sim)) if i not in dropped]
    return sim.intrinsics, background, frames


def _outlier_input(fp, depth) -> tuple[np.ndarray, np.ndarray]:
    """The points (after background and floor removal) and thresholds the outlier removal
    gets for a frame."""
    from legmocap.preprocess.processor import _depth_to_points

    c = fp.config
    _, _, points = _depth_to_points(
        np.ascontiguousarray(depth).ravel(), np.float32(1.0 / fp.intrinsics.depth_scale),
        np.float32(c.min_depth_m), np.float32(c.max_depth_m), fp._threshold, fp._rx, fp._ry,
        np.float32(c.depth_offset_m),
    )  # fmt: skip
    points = points[floor_keep_mask(points, fp._floor, c.floor_margin_m)]
    tau = outlier_thresholds(
        points, c.outlier_mean_distance_m, c.outlier_mean_distance_px, fp.intrinsics.fx
    )
    return points, tau


def _same(a: ProcessedCloud, b: ProcessedCloud) -> bool:
    normals = (a.normals is None and b.normals is None) or (
        a.normals is not None and b.normals is not None and np.array_equal(a.normals, b.normals)
    )
    return (
        normals
        and np.array_equal(a.points_m, b.points_m)
        and np.array_equal(a.foreground, b.foreground)
        and a.depth_m.dtype == b.depth_m.dtype
        and np.array_equal(a.depth_m, b.depth_m)
    )


def main(argv: list[str] | None = None) -> int:
    from legmocap.config import PreprocessConfig
    from legmocap.preprocess.outliers import statistical_inlier_mask
    from legmocap.preprocess.processor import FrameProcessor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", default="flex90")
    ap.add_argument("--body", default="medium")
    ap.add_argument("--level", default="realistic", choices=("clean", "realistic"))
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--normals", action="store_true", help="estimate normals (default: off)")
    ap.add_argument("--cpu", type=int, default=0)
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})
    print(f"preprocess speed: {args.motion}/{args.body}/{args.level}, {args.seconds:g} s at "
          f"{args.fps:g} Hz, normals {'on' if args.normals else 'off'}; CPU {args.cpu}, "
          f"numba threads {numba.get_num_threads()}")  # fmt: skip
    intr, background, frames = _simulate(
        args.motion, args.body, args.level, args.seconds, args.fps, args.seed
    )
    config = dataclasses.replace(PreprocessConfig(), estimate_normals=args.normals)
    fp = FrameProcessor(intr, background, config)
    k, cell = config.outlier_neighbours, 1.0 / intr.fx
    # warm-up (JIT compilation) on the first frame, not timed
    _v1_process(fp, *frames[0]), fp.process(*frames[0])
    t = {"v1": 0.0, "now": 0.0, "sor_v1": 0.0, "sor_now": 0.0}
    identical, n_in, n_out = True, 0, 0
    for depth, time_s in frames:
        t0 = time.process_time()
        a = _v1_process(fp, depth, time_s)
        t1 = time.process_time()
        b = fp.process(depth, time_s)
        t2 = time.process_time()
        t["v1"] += t1 - t0
        t["now"] += t2 - t1
        identical &= _same(a, b)
        points, tau = _outlier_input(fp, depth)
        t0 = time.process_time()
        ka = _v1_inlier_mask(points, k, tau, cell_size=cell)
        t1 = time.process_time()
        kb = statistical_inlier_mask(points, k, tau, cell_size=cell)
        t2 = time.process_time()
        t["sor_v1"] += t1 - t0
        t["sor_now"] += t2 - t1
        identical &= bool(np.array_equal(ka, kb))
        n_in += len(points)
        n_out += b.n_points
    n = len(frames)
    print(f"{n} frames, {n_in / n:.0f} points into the outlier removal, {n_out / n:.0f} out "
          f"(after the voxel grid)\n")  # fmt: skip
    print(f"{'CPU ms per frame':<28}{'v1':>8}{'now':>8}{'v1 / now':>10}")
    for name, key in (("frame processing", ""), ("  outlier removal alone", "sor_")):
        old, new = 1e3 * t[key + "v1"] / n, 1e3 * t[key + "now"] / n
        print(f"{name:<28}{old:>8.2f}{new:>8.2f}{old / new:>10.2f}")
    print(f"\nidentical results on every frame: {'yes' if identical else 'NO'}")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
