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

:func:`statistical_inlier_mask` gives exactly the result of the definition, about 30 times
faster than a k-d tree query (CPU time about 11 ms instead of 330 ms for the 16 000 points
of a simulated frame), by deciding most points with bounds:

1. points are binned in a grid over their normalised image coordinates ``(x/z, y/z)``
   (cells of about one pixel), with summed-area tables of the count, sum and sum of
   squares of the points. For any set S of at least k other points, the mean distance of
   the k nearest neighbours is <= the mean over S <= the RMS over S, and the RMS over a
   rectangle of cells costs O(1). Rectangles around the point (squares, rectangles along x
   or y, shifted to each side and to the corners for points at a silhouette edge) give
   such sets: an RMS <= threshold certifies an inlier. Points are visited in cell (raster)
   order, and a point's bounds ``[lo, up]`` on its mean distance are kept: the mean is
   1-Lipschitz (``m_p <= m_q + |p - q|``: q's k nearest, with q in place of p when p is one
   of them, are k other points of p, each at most ``|p - q|`` farther from p than from q),
   so the bounds of the decided neighbours in the cells to the left and above decide a
   point in O(1) when ``up_q + |p - q| <= threshold`` or ``lo_q - |p - q| > threshold``.
2. the other points gather every neighbour within a radius R: a 3-D ball of radius R around
   a point at depth z lies inside the normalised-coordinate box of half-width
   ``R sqrt(1 + x^2) / (z - R)``, so the cells of that box hold every such neighbour. With
   c >= k of them the k nearest are among them: a 64-bin histogram of their distances
   bounds the mean of the k smallest from both sides (exactly, by a partial sort, when the
   threshold falls between the bounds). With c < k the mean is at least
   ``(sum + (k - c) R) / k``; above the threshold: an outlier; otherwise R doubles. The
   bounds found are kept for the neighbours (step 1).
3. witness sets: a point decided in step 2 with c >= k keeps k of its nearest neighbours
   (those of the histogram's bins up to the k-th). The mean distance of any point to k
   other points bounds its mean from above, so before step 2 a point tries the set of the
   nearest decided neighbour that has one (the set's owner standing in for the point when
   it is a member); a bound <= threshold certifies an inlier, which passes the set on.
   Inliers near the threshold (silhouette edges at grazing angles) come in bands where
   the sets of adjacent points are nearly the same: this decides about half of the points
   step 2 would otherwise gather for (150 distances instead of some 500). A point next to
   one the rectangles could not decide skips all but the first rectangle (they rarely
   decide such a point: 5-10 % faster).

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
    # summed-area tables over the cells, the five channels of a cell side by side (one
    # cache line per corner): count, sum of x, y, z, sum of |p|^2
    w1 = ncx + 1
    sat = np.zeros((ncy + 1) * w1 * 5, np.float64)
    for oi in range(n):
        i = order[oi]
        b = ((gy[i] + 1) * w1 + gx[i] + 1) * 5
        sat[b] += 1.0
        sat[b + 1] += psx[oi]
        sat[b + 2] += psy[oi]
        sat[b + 3] += psz[oi]
        sat[b + 4] += psx[oi] ** 2 + psy[oi] ** 2 + psz[oi] ** 2
    for cy in range(1, ncy + 1):
        r0 = r1 = r2 = r3 = r4 = 0.0  # running sums along the row
        for cx in range(1, ncx + 1):
            b = (cy * w1 + cx) * 5
            bu = b - w1 * 5
            r0 += sat[b]
            r1 += sat[b + 1]
            r2 += sat[b + 2]
            r3 += sat[b + 3]
            r4 += sat[b + 4]
            sat[b] = sat[bu] + r0
            sat[b + 1] = sat[bu + 1] + r1
            sat[b + 2] = sat[bu + 2] + r2
            sat[b + 3] = sat[bu + 3] + r3
            sat[b + 4] = sat[bu + 4] + r4
    rects = _RECTS
    keep = np.zeros(n, np.bool_)
    stage = np.zeros(n, np.int8)
    # bounds [lo_b, up_b] on the mean distance of each point decided so far (cell order)
    lo_b = np.zeros(n)
    up_b = np.full(n, np.inf)
    buf = np.empty(n, np.float64)
    bidx = np.empty(n, np.int64)
    # witness sets: k other points found near an exactly evaluated point (its owner); the
    # mean distance to them bounds the mean of any point from above (the owner standing in
    # for the point itself when it is one of them)
    pool = np.empty((n, k), np.int32)
    wpos = np.empty(n, np.int64)
    wown = np.full(n, -1, np.int64)
    nslot = 0
    # points the rectangles did not decide (a neighbour's tells: skip them)
    hard = np.zeros(n, np.bool_)
    hc = np.zeros(_NBINS, np.int64)
    sqb = np.sqrt(np.arange(_NBINS + 1) / _NBINS)
    for oi in range(n):
        i = order[oi]
        gxi = gx[i]
        gyi = gy[i]
        px, py, pz = psx[oi], psy[oi], psz[oi]
        pp = px * px + py * py + pz * pz
        t = tau[i]
        tu = t * (1.0 - _REL)
        tl = t * (1.0 + _REL)
        lo = 0.0
        up = np.inf
        decided = False
        nr = rects.shape[0]
        wbest = -1
        wd = np.inf
        hard_nb = False
        # 1. the first rectangle (a square: most points), then the bounds of the decided
        # neighbours (the mean is 1-Lipschitz: |m_p - m_q| <= |p - q|), then the others
        for pas in range(2):
            if pas == 1:
                for nb in range(5):
                    if nb == 0:
                        cxn, cyn = gxi, gyi
                    elif nb == 1:
                        cxn, cyn = gxi - 1, gyi
                    else:
                        cxn, cyn = gxi + nb - 3, gyi - 1
                    if cxn < 0 or cyn < 0 or cxn >= ncx:
                        continue
                    c = cyn * ncx + cxn
                    e = start[c + 1]
                    if e > oi:
                        e = oi
                    for oj in range(start[c], e):
                        ex = psx[oj] - px
                        ey = psy[oj] - py
                        ez = psz[oj] - pz
                        d = np.sqrt(ex * ex + ey * ey + ez * ez)
                        if up_b[oj] + d < up:
                            up = up_b[oj] + d
                        if lo_b[oj] - d > lo:
                            lo = lo_b[oj] - d
                        if wown[oj] >= 0 and d < wd:
                            wd = d
                            wbest = wown[oj]
                        hard_nb |= hard[oj]
                if up <= tu:
                    keep[i] = True
                    stage[i] = 6
                    decided = True
                    break
                if lo > tl:
                    stage[i] = 7
                    decided = True
                    break
            r_a = 0 if pas == 0 else 1
            r_b = 1 if pas == 0 or hard_nb else nr
            for ri in range(r_a, r_b):
                x0r = max(0, gxi + rects[ri, 0])
                x1r = min(ncx - 1, gxi + rects[ri, 1]) + 1
                y0r = max(0, gyi + rects[ri, 2])
                y1r = min(ncy - 1, gyi + rects[ri, 3]) + 1
                if x1r <= x0r or y1r <= y0r:
                    continue
                ia = (y1r * w1 + x1r) * 5
                ib = (y0r * w1 + x1r) * 5
                ic = (y1r * w1 + x0r) * 5
                id_ = (y0r * w1 + x0r) * 5
                cnt = sat[ia] - sat[ib] - sat[ic] + sat[id_]
                if cnt - 1.0 < k:
                    continue
                sx = sat[ia + 1] - sat[ib + 1] - sat[ic + 1] + sat[id_ + 1]
                sy = sat[ia + 2] - sat[ib + 2] - sat[ic + 2] + sat[id_ + 2]
                sz = sat[ia + 3] - sat[ib + 3] - sat[ic + 3] + sat[id_ + 3]
                sq = sat[ia + 4] - sat[ib + 4] - sat[ic + 4] + sat[id_ + 4]
                val = sq - 2.0 * (px * sx + py * sy + pz * sz) + cnt * pp
                if val < 0.0:
                    val = 0.0
                rms = np.sqrt(val / (cnt - 1.0))
                if rms < up:
                    up = rms
                if rms <= tu:
                    keep[i] = True
                    stage[i] = 1
                    decided = True
                    break
            if decided:
                break
        hard[oi] = not decided
        if not decided and wbest >= 0:
            # the nearest decided neighbour's witness set
            s = 0.0
            ow = wpos[wbest]
            for j in range(k):
                x = np.int64(pool[wbest, j])
                if x == oi:
                    x = ow
                ex = psx[x] - px
                ey = psy[x] - py
                ez = psz[x] - pz
                s += np.sqrt(ex * ex + ey * ey + ez * ez)
            if s / k < up:
                up = s / k
            if up <= tu:
                keep[i] = True
                stage[i] = 8
                decided = True
                wown[oi] = wbest
        if decided:
            lo_b[oi] = lo
            up_b[oi] = up
            continue
        # 2. exact: every neighbour within R
        rad = 1.6 * t
        for _ in range(64):
            full = z[i] - rad <= 1e-9
            if full:
                cx0, cx1, cy0, cy1 = 0, ncx - 1, 0, ncy - 1
            else:
                # the box widened by 1e-9 + 1e-12 (far more than the rounding of dx and the
                # box ends): the cells are computed as the points' cells were, by monotone
                # roundings, so a point inside the box lies in the cells found
                dx = rad * np.sqrt(1.0 + xn[i] * xn[i]) / (z[i] - rad) * (1.0 + _REL) + 1e-12
                dy = rad * np.sqrt(1.0 + yn[i] * yn[i]) / (z[i] - rad) * (1.0 + _REL) + 1e-12
                cx0 = max(0, int(np.floor((xn[i] - dx - x0) / cs)))
                cx1 = min(ncx - 1, int(np.floor((xn[i] + dx - x0) / cs)))
                cy0 = max(0, int(np.floor((yn[i] - dy - y0) / cs)))
                cy1 = min(ncy - 1, int(np.floor((yn[i] + dy - y0) / cs)))
            r2 = rad * rad
            inv = _NBINS / r2
            c = 0
            for b in range(_NBINS):
                hc[b] = 0
            rr = np.inf if full else r2  # every point in the full search
            for cy in range(cy0, cy1 + 1):
                lo_ = start[cy * ncx + cx0]
                hi = start[cy * ncx + cx1 + 1]
                for oj in range(lo_, hi):
                    ex = psx[oj] - px
                    ey = psy[oj] - py
                    ez = psz[oj] - pz
                    d2 = ex * ex + ey * ey + ez * ez
                    if d2 <= rr and oj != oi:
                        buf[c] = d2
                        bidx[c] = oj
                        c += 1
                        bb = min(int(d2 * inv), _NBINS - 1)
                        hc[bb] += 1
            if full:
                kk = min(k, c)
                if kk == 0:
                    break
                part = np.sqrt(np.sort(buf[:c]))
                m = part[:kk].sum() / kk
                keep[i] = m <= t
                lo = m
                up = m
                stage[i] = 5
                break
            if c >= k:
                cum = 0
                slb = 0.0
                sub = 0.0
                lb = 0.0
                ub = 0.0
                for b in range(_NBINS):
                    if cum + hc[b] >= k:
                        mm = k - cum
                        lb = (slb + mm * sqb[b] * rad) / k
                        ub = (sub + mm * sqb[b + 1] * rad) / k
                        break
                    cum += hc[b]
                    slb += hc[b] * sqb[b] * rad
                    sub += hc[b] * sqb[b + 1] * rad
                if lb > lo:
                    lo = lb
                if ub < up:
                    up = ub
                # this point's witness set: its neighbours in the bins below bin b, then
                # the first of bin b
                need = k - cum
                taken = 0
                for jj in range(c):
                    bb = min(int(buf[jj] * inv), _NBINS - 1)
                    if bb < b or (bb == b and need > 0):
                        pool[nslot, taken] = bidx[jj]
                        taken += 1
                        if bb == b:
                            need -= 1
                wpos[nslot] = oi
                wown[oi] = nslot
                nslot += 1
                stage[i] = 2
                if up <= tu:
                    keep[i] = True
                elif lo > tl:
                    keep[i] = False
                else:
                    stage[i] = 3
                    part = np.sqrt(np.partition(buf[:c], k - 1)[:k])
                    m = part.sum() / k
                    keep[i] = m <= t
                    lo = m
                    up = m
                break
            slb = 0.0
            for b in range(_NBINS):
                slb += hc[b] * sqb[b] * rad
            lb = (slb + (k - c) * rad) / k
            if lb > lo:
                lo = lb
            if lo > tl:
                stage[i] = 4
                break
            s = 0.0
            for jj in range(c):
                s += np.sqrt(buf[jj])
            lb = (s + (k - c) * rad) / k
            if lb > lo:
                lo = lb
            if lo > tl:
                stage[i] = 4
                break
            rad *= 2.0
        lo_b[oi] = lo
        up_b[oi] = up
    return keep, stage


@numba.njit(cache=True)
def _grid(p, mean, cs):  # pragma: no cover - jitted
    # normalised image coordinates, their cells of size cs from the smallest, the centred
    # points and the depths (what numpy's x / z, floor((x - min) / cs) and p - mean give)
    n = p.shape[0]
    xn = np.empty(n)
    yn = np.empty(n)
    z = np.empty(n)
    pc = np.empty((n, 3))
    x0 = np.inf
    y0 = np.inf
    for i in range(n):
        xn[i] = p[i, 0] / p[i, 2]
        yn[i] = p[i, 1] / p[i, 2]
        z[i] = p[i, 2]
        x0 = min(x0, xn[i])
        y0 = min(y0, yn[i])
        for a in range(3):
            pc[i, a] = p[i, a] - mean[a]
    gx = np.empty(n, np.int64)
    gy = np.empty(n, np.int64)
    for i in range(n):
        gx[i] = np.int64(np.floor((xn[i] - x0) / cs))
        gy[i] = np.int64(np.floor((yn[i] - y0) / cs))
    return pc, z, xn, yn, gx, gy, x0, y0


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
    # distances from centred coordinates (smaller cancellation in the block sums); the
    # ball-to-box bound from the true depths and normalised coordinates
    pc, z, xn, yn, gx, gy, x0, y0 = _grid(p, p.mean(axis=0), float(cell_size))
    ncx, ncy = int(gx.max()) + 1, int(gy.max()) + 1
    keep, _ = _kernel(pc, z, xn, yn, gx, gy, ncx, ncy, x0, y0, cell_size, tau, kk)
    return keep
