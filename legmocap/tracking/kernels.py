"""Compiled inner loops of the articulated solver (numba): closest points over all segments,
the accumulation of the normal equations (same arithmetic as the numpy reference in
``terms.py`` / ``chain.py``; tests compare them) and the silhouette term's nearest
foreground pixels (tested against brute force)."""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "PackedIndex",
    "pack_index",
    "correspond_all",
    "accumulate_rows",
    "nearest_from_cell",
    "nearest_set_pixels",
    "visible_samples",
]


class PackedIndex:
    """All segments' grids and points in flat arrays (global point indices)."""

    def __init__(self, points, normals, neighbours, grids, lbs, origins, dims, cells, cut_n,
                 cut_o):  # fmt: skip
        self.points = points
        self.normals = normals
        self.neighbours = neighbours
        self.grids = grids
        self.lbs = lbs
        self.origins = origins
        self.dims = dims
        self.cells = cells
        self.cut_n = cut_n
        self.cut_o = cut_o


def pack_index(segments) -> PackedIndex:
    """Pack the SegmentIndex list (grid method) into flat arrays."""
    offs = np.cumsum([0] + [len(s.points) for s in segments])
    pts = np.concatenate([s.points for s in segments])
    nrm = np.concatenate([s.normals for s in segments])
    nb = np.concatenate([s.neighbours + offs[k] for k, s in enumerate(segments)]).astype(np.int32)
    k = segments[0].grid.shape[3]
    grids, goffs = [], [0]
    for j, s in enumerate(segments):
        g = s.grid.reshape(-1, k).astype(np.int64)
        g = np.where(g >= 0, g + offs[j], -1)
        grids.append(g)
        goffs.append(goffs[-1] + len(g))
    dims = np.array([list(s.grid.shape[:3]) + [goffs[j]] for j, s in enumerate(segments)], np.int64)
    origins = np.array([s.grid_origin for s in segments])
    cells = np.array([s.grid_cell_m for s in segments])
    c = max(1, max(len(s.cut_offsets) for s in segments))
    cut_n = np.zeros((len(segments), c, 3))
    cut_o = np.full((len(segments), c), np.inf)
    for j, s in enumerate(segments):
        cut_n[j, : len(s.cut_offsets)] = s.cut_normals
        cut_o[j, : len(s.cut_offsets)] = s.cut_offsets
    lbs = np.concatenate([s.grid_lb.reshape(-1) for s in segments]).astype(np.uint8)
    return PackedIndex(pts, nrm, nb, np.concatenate(grids).astype(np.int32), lbs, origins,
                       dims, cells, cut_n, cut_o)  # fmt: skip


@numba.njit(cache=True, inline="always")
def nearest_from_cell(cands, pts, nb, x, y, z):  # pragma: no cover - jitted
    """The model point nearest (x, y, z) (segment frame) among a field cell's candidates
    ``cands`` (-1 terminated), refined by descending the model's neighbour graph ``nb``
    until no neighbour is nearer (at most 4 steps). Returns (index or -1, squared distance).
    """
    best = -1
    bd = np.inf
    for j in range(cands.shape[0]):
        c = cands[j]
        if c < 0:
            break
        d = (pts[c, 0] - x) ** 2 + (pts[c, 1] - y) ** 2 + (pts[c, 2] - z) ** 2
        if d < bd:
            bd = d
            best = c
    if best < 0:
        return best, bd
    for _ in range(4):
        moved = False
        for j in range(nb.shape[1]):
            c = nb[best, j]
            d = (pts[c, 0] - x) ** 2 + (pts[c, 1] - y) ** 2 + (pts[c, 2] - z) ** 2
            if d < bd:
                bd = d
                best = c
                moved = True
        if not moved:
            break
    return best, bd


@numba.njit(cache=True)
def correspond_all(points, poses, pts, nrm, nb, grids, lbs, origins, dims, cells, cut_n, cut_o,
                   max_d):  # pragma: no cover  # fmt: skip
    """Per data point: segment (-1), global model index, distance, world model point/normal.

    ``lbs`` (one per field cell, uint8 mm): a lower bound on the distance from any point of
    the cell to the segment's surface; segments are searched nearest bound first and skipped once
    their bound exceeds the best match found (the result is the full search's).
    """
    n = points.shape[0]
    nseg = poses.shape[0]
    seg_out = np.full(n, -1, np.int64)
    idx_out = np.full(n, -1, np.int64)
    d_out = np.full(n, np.inf)
    xm = np.zeros((n, 3))
    nw = np.zeros((n, 3))
    loc = np.zeros((nseg, 3))
    rows = np.zeros(nseg, np.int64)
    lb = np.zeros(nseg)
    wx = np.zeros(3)
    wn = np.zeros(3)
    for p in range(n):
        for s in range(nseg):
            rows[s] = -1
            # local coordinates: R^T (x - t)
            for a in range(3):
                v = 0.0
                for b in range(3):
                    v += poses[s, b, a] * (points[p, b] - poses[s, b, 3])
                loc[s, a] = v
            beyond = False
            for c in range(cut_o.shape[1]):
                if (
                    loc[s, 0] * cut_n[s, c, 0]
                    + loc[s, 1] * cut_n[s, c, 1]
                    + loc[s, 2] * cut_n[s, c, 2]
                    > cut_o[s, c]
                ):
                    beyond = True
            if beyond:
                continue
            cx = int(np.floor((loc[s, 0] - origins[s, 0]) / cells[s] + 0.5))
            cy = int(np.floor((loc[s, 1] - origins[s, 1]) / cells[s] + 0.5))
            cz = int(np.floor((loc[s, 2] - origins[s, 2]) / cells[s] + 0.5))
            nx, ny, nz = dims[s, 0], dims[s, 1], dims[s, 2]
            if cx < 0 or cy < 0 or cz < 0 or cx >= nx or cy >= ny or cz >= nz:
                continue
            rows[s] = dims[s, 3] + (cx * ny + cy) * nz + cz
            lb[s] = 1e-3 * lbs[rows[s]]
        for _ in range(nseg):
            s = -1
            for k in range(nseg):  # the unsearched segment with the smallest bound
                if rows[k] >= 0 and (s < 0 or lb[k] < lb[s]):
                    s = k
            if s < 0 or lb[s] > max_d or lb[s] > d_out[p]:
                break
            row = rows[s]
            rows[s] = -1
            best, bd = nearest_from_cell(grids[row], pts, nb, loc[s, 0], loc[s, 1], loc[s, 2])
            if best < 0:
                continue
            bd = np.sqrt(bd)
            if bd > max_d or bd >= d_out[p]:
                continue
            # facing test in the camera frame (camera at the origin)
            dot = 0.0
            for a in range(3):
                vx = poses[s, a, 3]
                vn = 0.0
                for b in range(3):
                    vx += poses[s, a, b] * pts[best, b]
                    vn += poses[s, a, b] * nrm[best, b]
                wx[a] = vx
                wn[a] = vn
                dot += vx * vn
            if dot >= 0.0:
                continue
            seg_out[p] = s
            idx_out[p] = best
            d_out[p] = bd
            for a in range(3):
                xm[p, a] = wx[a]
                nw[p, a] = wn[a]
    return seg_out, idx_out, d_out, xm, nw


@numba.njit(cache=True)
def accumulate_rows(x, seg, D, r, w, axes, centres, moves, H, g):  # pragma: no cover
    """H += sum w (D^T J)^T (D^T J), g += sum w (D^T J)^T r for world points x on segments seg.

    D : (m, 3) direction of each scalar row (the row is D . (d x / d increment));
    axes, centres : (n, 3) of the chain's coordinates; moves : (S, >= n) bool, coordinate j
    moves segment s (``chain.MOVES``); H : (n, n) (upper triangle), g : (n,).
    """
    m = x.shape[0]
    n = axes.shape[0]
    row = np.zeros(n)
    for p in range(m):
        if w[p] == 0.0:
            continue
        dx, dy, dz = D[p, 0], D[p, 1], D[p, 2]
        row[0] = dx
        row[1] = dy
        row[2] = dz
        for j in range(3, n):
            if not moves[seg[p], j]:
                row[j] = 0.0
                continue
            ax, ay, az = axes[j, 0], axes[j, 1], axes[j, 2]
            vx = x[p, 0] - centres[j, 0]
            vy = x[p, 1] - centres[j, 1]
            vz = x[p, 2] - centres[j, 2]
            cx = ay * vz - az * vy
            cy = az * vx - ax * vz
            cz = ax * vy - ay * vx
            row[j] = dx * cx + dy * cy + dz * cz
        wp = w[p]
        rp = r[p]
        for i in range(n):
            ri = row[i] * wp
            g[i] += ri * rp
            for j in range(i, n):
                H[i, j] += ri * row[j]
    return H, g


@numba.njit(cache=True)
def nearest_set_pixels(mask, rows, cols, bounds):  # pragma: no cover (compiled)
    """For each query pixel (rows[i], cols[i]), the nearest set pixel of ``mask`` (H, W)
    bool by Euclidean distance, searched within ``bounds`` (r0, r1, c0, c1) (half-open):
    returns (row (n,), col (n,)) float64, the mean position of the set pixels at the
    smallest distance (so that ties pull symmetrically), NaN where none is set.

    Squares of growing Chebyshev radius around the query are scanned until the radius
    exceeds the best distance found: the distance is exact (as a Euclidean distance
    transform of the mask). A frame has tens of such queries per iteration, so this costs
    microseconds where a distance transform of the silhouette's crop cost ~3 ms per frame.
    """
    r0, r1, c0, c1 = bounds
    n = len(rows)
    out_r = np.full(n, np.nan)
    out_c = np.full(n, np.nan)
    max_rad = max(r1 - r0, c1 - c0)
    for i in range(n):
        qr, qc = rows[i], cols[i]
        best = np.int64(1) << 62
        sr, sc, cnt = 0, 0, 0
        for rad in range(max_rad + 1):
            if rad * rad > best:
                break
            for dr in range(-rad, rad + 1):
                r = qr + dr
                if r < r0 or r >= r1:
                    continue
                step = 1 if (dr == -rad or dr == rad) else 2 * rad
                dc = -rad
                while dc <= rad:
                    c = qc + dc
                    if c0 <= c < c1 and mask[r, c]:
                        d2 = dr * dr + dc * dc
                        if d2 < best:
                            best, sr, sc, cnt = d2, r, c, 1
                        elif d2 == best:
                            sr += r
                            sc += c
                            cnt += 1
                    dc += step
        if cnt:
            out_r[i] = sr / cnt
            out_c[i] = sc / cnt
    return out_r, out_c


@numba.njit(cache=True)
def visible_samples(poses, sp, sn, sseg, sw, fx, fy, cx, cy, dist, depth, fg):  # pragma: no cover
    """The model-to-data terms' model samples seen by the camera (what ``model_to_data``
    did in numpy: same arithmetic, same order).

    sp, sn (M, 3): samples and normals in segment frames; sseg (M,) their segment; sw (M,)
    their weight. A sample is checked when its normal faces the camera (n . x < -0.2 |x|);
    kept when also z > 0.1 m and its rounded pixel lies in the image. Returns n_checked and,
    per kept sample (m,): camera point (m, 3), segment, weight, pixel u, v, the depth and
    foreground at the rounded pixel.
    """
    m_all = sp.shape[0]
    H, W = depth.shape
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    x = np.empty((m_all, 3))
    seg = np.empty(m_all, np.int64)
    w = np.empty(m_all)
    u = np.empty(m_all)
    v = np.empty(m_all)
    d = np.empty(m_all)
    f = np.empty(m_all, np.bool_)
    wx = np.empty(3)
    n_checked = 0
    m = 0
    for j in range(m_all):
        k = sseg[j]
        dot = 0.0
        nx2 = 0.0
        for a in range(3):
            va = 0.0
            na = 0.0
            for b in range(3):
                va += poses[k, a, b] * sp[j, b]
                na += poses[k, a, b] * sn[j, b]
            va += poses[k, a, 3]
            wx[a] = va
            dot += na * va
            nx2 += va * va
        if not dot < -0.2 * np.sqrt(nx2):
            continue
        n_checked += 1
        if not wx[2] > 0.1:
            continue
        xn = wx[0] / wx[2]
        yn = wx[1] / wx[2]
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        uu = fx * xd + cx
        vv = fy * yd + cy
        ui = int(np.round(uu))
        vi = int(np.round(vv))
        if ui < 0 or ui >= W or vi < 0 or vi >= H:
            continue
        for a in range(3):
            x[m, a] = wx[a]
        seg[m] = k
        w[m] = sw[j]
        u[m] = uu
        v[m] = vv
        d[m] = depth[vi, ui]
        f[m] = fg[vi, ui]
        m += 1
    return n_checked, x[:m], seg[:m], w[:m], u[:m], v[:m], d[:m], f[:m]
