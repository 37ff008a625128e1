"""Statistical outlier removal (the thesis): a point is an outlier when the mean distance to
its ``k`` nearest neighbours (k = 150) exceeds a threshold (1 cm).

Definition (the reference, :func:`mean_neighbour_distance`): for each point the mean
Euclidean distance to its ``k`` nearest *other* points (``min(k, n - 1)`` when the cloud is
smaller; a lone point is an outlier). A point is kept when that mean is ``<= threshold``.

The thesis's fixed 1 cm presumes a dense cloud: a Kinect v2 samples a surface every
``z / fx`` metres (3.8 mm at 1.4 m), where the mean distance of 150 neighbours of a flat
surface is about 4.6 pixel pitches (18 mm), so a fixed 1 cm would remove every point beyond
about 0.8 m. :func:`outlier_thresholds` therefore lets the threshold grow with depth to
``mean_distance_px`` pitches (default 8); with ``mean_distance_px = 0`` it is the thesis's
rule exactly.

:func:`statistical_inlier_mask` gives exactly the result of the definition, about 20 times
faster than a k-d tree query (CPU time 15 ms instead of 330 ms for the 18 000 points of a
frame of ``../shared/data/sample``), by
deciding most points with bounds:

1. points are binned in a grid over their normalised image coordinates ``(x/z, y/z)``
   (cells of about one pixel), with summed-area tables of the count, sum and sum of
   squares of the points. For any set S of at least k other points, the mean distance of
   the k nearest neighbours is <= the mean over S <= the RMS over S, and the RMS over a
   rectangle of cells costs O(1). Rectangles around the point (squares, rectangles along x
   or y, shifted to each side and to the corners for points at a silhouette edge) give
   such sets: an RMS <= threshold certifies an inlier.
2. the other points gather every neighbour within a radius R: a 3-D ball of radius R around
   a point at depth z lies inside the normalised-coordinate box of half-width
   ``R sqrt(1 + x^2) / (z - R)``, so the cells of that box hold every such neighbour. With
   c >= k of them the k nearest are among them: a 32-bin histogram of their distances
   bounds the mean of the k smallest from both sides (exactly, by a partial sort, when the
   threshold falls between the bounds). With c < k the mean is at least
   ``(sum + (k - c) R) / k``; above the threshold: an outlier; otherwise R doubles.

``tests/test_preprocess_outliers.py`` checks the equality against the k-d tree definition.
Reference: Rusu et al. (2008) Robotics and Autonomous Systems 56:927-941 (the PCL filter).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["mean_neighbour_distance", "outlier_thresholds", "statistical_inlier_mask"]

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


def mean_neighbour_distance(points_m: np.ndarray, k: int) -> np.ndarray:
    """Mean distance (n,) of each point to its ``min(k, n - 1)`` nearest other points
    (the definition, by a k-d tree; inf for a lone point)."""
    p = np.asarray(points_m, float)
    n = len(p)
    if n < 2:
        return np.full(n, np.inf)
    kk = min(k, n - 1)
    d, _ = cKDTree(p).query(p, k=kk + 1)
    d = np.asarray(d).reshape(n, kk + 1)
    return d[:, 1:].mean(axis=1)


def outlier_thresholds(
    points_m: np.ndarray, mean_distance_m: float, mean_distance_px: float = 0.0, fx: float = 1.0
) -> np.ndarray:
    """Per-point threshold (n,): ``max(mean_distance_m, mean_distance_px * z / fx)``."""
    z = np.asarray(points_m, float)[:, 2]
    return np.maximum(mean_distance_m, mean_distance_px * z / fx)


@numba.njit(cache=True)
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


def statistical_inlier_mask(
    points_m: np.ndarray,
    k: int,
    thresholds_m: np.ndarray | float,
    *,
    cell_size: float = 1.0 / 365.0,
) -> np.ndarray:
    """Points (n, 3) kept by the statistical outlier removal, (n,) bool.

    A point is kept when the mean distance to its ``min(k, n - 1)`` nearest other points is
    ``<= thresholds_m`` (scalar or (n,)); exactly :func:`mean_neighbour_distance`'s verdict.
    Points must lie in front of the camera (z > 0). ``cell_size`` is the grid cell in
    normalised image coordinates (about one pixel, 1 / fx, is fastest; any value is exact).
    """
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
