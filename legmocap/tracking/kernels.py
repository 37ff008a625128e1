"""Compiled inner loops of the articulated solver (numba): closest points over all segments,
the chain's poses and joint axes, the model samples the camera sees, the data-to-model and
visibility rows' normal equations (through per-segment moments, see :func:`data_rows`), the
silhouette term's nearest foreground pixels, and the depth test of the search hypotheses'
image scores (:func:`depth_test`, checked through those scores' tests).
``tests/test_tracking_kernels.py`` checks the others against a numpy statement of each (the
chain against ``chain.chain_state_reference``, the rows against the chain's Jacobian); the
nearest pixels are tested against brute force."""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "PackedIndex",
    "pack_index",
    "correspond_all",
    "nearest_from_cell",
    "nearest_set_pixels",
    "visible_samples",
    "data_rows",
    "visibility_rows",
    "chain_poses_axes",
    "depth_test",
    "ROBUST_KERNELS",
    "CONFIRMED",
    "ON_FOREGROUND",
    "FREE_SPACE",
]

#: robust kernels of the compiled data term, by code (``terms.robust_weights``'s names)
ROBUST_KERNELS = ("none", "huber", "cauchy", "tukey")

#: what :func:`depth_test` finds at a point's pixel (0: background in front of the point)
CONFIRMED, ON_FOREGROUND, FREE_SPACE = 1, 2, 3


@numba.njit(cache=True, inline="always")
def depth_test(x0, x1, x2, depth, fg, fx, fy, cx, cy, confirm_m, near_m):  # pragma: no cover
    """A camera-frame point against the depth image (the hypothesis scores of the grid
    search and of the global registration): ``(state, observed - model depth)``, state
    CONFIRMED (a foreground pixel within ``confirm_m`` of the point's depth), ON_FOREGROUND
    (a foreground pixel farther off), FREE_SPACE (outside the image, nearer than ``near_m``,
    or background seen behind the point by more than ``confirm_m``) or 0. The depth is
    clamped to 1 mm for the projection (pixel: nearest, ties to even)."""
    z = max(x2, 1e-3)
    u = int(np.rint(fx * x0 / z + cx))
    v = int(np.rint(fy * x1 / z + cy))
    if u < 0 or u >= depth.shape[1] or v < 0 or v >= depth.shape[0] or not x2 > near_m:
        return FREE_SPACE, 0.0
    d = depth[v, u] - z
    if fg[v, u]:
        return (CONFIRMED if abs(d) < confirm_m else ON_FOREGROUND), d
    return (FREE_SPACE if d > confirm_m else 0), d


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
    computed in numpy, in the same order).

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
        # CameraIntrinsics.project: normalised coordinates, then the distortion model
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


@numba.njit(cache=True, inline="always")
def _robust_weight(r, kernel, scale):  # pragma: no cover - jitted
    # terms.robust_weights of one residual magnitude; kernel: index in ROBUST_KERNELS
    a = abs(r) / scale
    if kernel == 1:
        return 1.0 if a <= 1.0 else 1.0 / max(a, 1e-12)
    if kernel == 2:
        return 1.0 / (1.0 + a * a)
    if kernel == 3:
        return (1 - (a / 3.0) ** 2) ** 2 if a < 3.0 else 0.0
    return 1.0


@numba.njit(cache=True)
def data_rows(points, seg, idx, dist, xm, nw, pw, max_tan, by_count, left_w, kernels, scales,
              alpha, axes, centres, moves, n_seg):  # pragma: no cover  # fmt: skip
    """The data-to-model term's normal equations from the closest points (``terms.
    data_to_model``; ``tests/test_tracking_kernels.py`` checks it against numpy).

    points (m, 3); seg, idx, dist, xm, nw: each point's match (segment or -1, global model
    index, distance, world model point and normal); pw (model points,) the weight of data
    matched to each model point. Matches farther than ``max_tan`` along the surface drop
    (0: none do); each segment weighs (matched / active segments) / max(its count, 20) when
    ``by_count``, segments from 4 on also ``left_w``; robust IRLS weight of the match
    distance with each segment's kernel (``kernels`` (n_seg,), indices in ROBUST_KERNELS)
    and scale (``scales`` (n_seg,)); rows ``alpha`` x point-to-plane and (1 - alpha) x
    point-to-point. Returns (H upper triangle (n, n), g (n,), the weight sum, seg, dist)
    with dropped matches -1/inf.
    """
    m = points.shape[0]
    seg = seg.copy()
    dist = dist.copy()
    counts = np.zeros(n_seg)
    e = np.zeros((m, 3))
    for p in range(m):
        s = seg[p]
        if s < 0:
            continue
        ex = xm[p, 0] - points[p, 0]
        ey = xm[p, 1] - points[p, 1]
        ez = xm[p, 2] - points[p, 2]
        if max_tan > 0:
            # a match far along the surface lies past the model's edge (a cut, a hole,
            # another body part): it says nothing about the pose, it would drag sideways
            dn = ex * nw[p, 0] + ey * nw[p, 1] + ez * nw[p, 2]
            if ex * ex + ey * ey + ez * ez - dn * dn > max_tan * max_tan:
                seg[p] = -1
                dist[p] = np.inf
                continue
        e[p, 0] = ex
        e[p, 1] = ey
        e[p, 2] = ez
        counts[s] += 1.0
    total = 0.0
    active = 0
    for s in range(n_seg):
        total += counts[s]
        if counts[s] > 0:
            active += 1
    seg_w = np.ones(n_seg)
    if by_count and total > 0:
        for s in range(n_seg):
            seg_w[s] = total / max(active, 1) / max(counts[s], 20.0)
    for s in range(4, n_seg):
        seg_w[s] *= left_w
    # A row is D . (d x / d increment): D for the translation, a_j . ((x - c_j) x D) =
    # l_j . u with u = [D, x x D] and l_j = [-(a_j x c_j), a_j] for rotation j. So each
    # segment's rows need only the moments M = sum w u u^T (6 x 6) and b = sum w r u; then
    # H = sum_s L_s^T M_s L_s, g = sum_s L_s^T b_s (L_s: the l_j of the coordinates that
    # move segment s).
    M = np.zeros((n_seg, 6, 6))
    bm = np.zeros((n_seg, 6))
    u = np.zeros(6)
    wsum = 0.0
    for p in range(m):
        s = seg[p]
        if s < 0:
            continue
        ex, ey, ez = e[p, 0], e[p, 1], e[p, 2]
        base = seg_w[s] * _robust_weight(
            np.sqrt(ex * ex + ey * ey + ez * ez), kernels[s], scales[s]
        )
        base *= pw[idx[p]]
        wsum += base
        x0, x1, x2 = xm[p, 0], xm[p, 1], xm[p, 2]
        # alpha x point-to-plane (D = the normal), (1 - alpha) x point-to-point (D = x, y, z)
        for k in range(1 if alpha >= 1.0 else 4):
            if k == 0:
                dx, dy, dz = nw[p, 0], nw[p, 1], nw[p, 2]
                rp = dx * ex + dy * ey + dz * ez
                wp = alpha * base
            else:
                dx = 1.0 if k == 1 else 0.0
                dy = 1.0 if k == 2 else 0.0
                dz = 1.0 if k == 3 else 0.0
                rp = e[p, k - 1]
                wp = (1.0 - alpha) * base
            if wp != 0.0:
                _moment_add(M, bm, u, s, dx, dy, dz, x0, x1, x2, rp, wp)
    H, g = _moments_to_normal_equations(M, bm, axes, centres, moves)
    return H, g, wsum, seg, dist


@numba.njit(cache=True, inline="always")
def _moment_add(M, bm, u, s, dx, dy, dz, x0, x1, x2, r, w):  # pragma: no cover - jitted
    # one row D . (d x / d increment) with residual r, weight w, of a point x on segment s
    u[0], u[1], u[2] = dx, dy, dz
    u[3] = x1 * dz - x2 * dy
    u[4] = x2 * dx - x0 * dz
    u[5] = x0 * dy - x1 * dx
    for i in range(6):
        ui = u[i] * w
        bm[s, i] += ui * r
        for j in range(i, 6):
            M[s, i, j] += ui * u[j]


@numba.njit(cache=True)
def _moments_to_normal_equations(M, bm, axes, centres, moves):  # pragma: no cover - jitted
    # H (upper triangle) = sum_s L_s^T M_s L_s, g = sum_s L_s^T b_s (see data_rows)
    n = axes.shape[0]
    n_seg = M.shape[0]
    L = np.zeros((n, 6))
    for j in range(3):
        L[j, j] = 1.0
    for j in range(3, n):
        ax, ay, az = axes[j, 0], axes[j, 1], axes[j, 2]
        cx, cy, cz = centres[j, 0], centres[j, 1], centres[j, 2]
        L[j, 0] = -(ay * cz - az * cy)
        L[j, 1] = -(az * cx - ax * cz)
        L[j, 2] = -(ax * cy - ay * cx)
        L[j, 3], L[j, 4], L[j, 5] = ax, ay, az
    H = np.zeros((n, n))
    g = np.zeros(n)
    Ms = np.zeros((6, 6))
    LM = np.zeros((n, 6))
    for s in range(n_seg):
        for i in range(6):
            for j in range(6):
                Ms[i, j] = M[s, i, j] if j >= i else M[s, j, i]
        for a in range(n):
            on = a < 3 or moves[s, a]
            for j in range(6):
                v = 0.0
                if on:
                    for i in range(6):
                        v += L[a, i] * Ms[i, j]
                LM[a, j] = v
        for a in range(n):
            if not (a < 3 or moves[s, a]):
                continue
            for i in range(6):
                g[a] += L[a, i] * bm[s, i]
            for c in range(a, n):
                if not (c < 3 or moves[s, c]):
                    continue
                v = 0.0
                for j in range(6):
                    v += LM[a, j] * L[c, j]
                H[a, c] += v
    return H, g


@numba.njit(cache=True, inline="always")
def _rotvec(x, y, z):  # pragma: no cover - jitted
    # geometry.rotations._rotvec_to_matrix_one
    out = np.eye(3)
    angle = np.sqrt(x * x + y * y + z * z)
    if angle <= 1e-12:
        return out
    x, y, z = x / angle, y / angle, z / angle
    s, c1 = np.sin(angle), 1.0 - np.cos(angle)
    out[0, 0] = 1.0 - c1 * (y * y + z * z)
    out[0, 1] = -s * z + c1 * x * y
    out[0, 2] = s * y + c1 * x * z
    out[1, 0] = s * z + c1 * x * y
    out[1, 1] = 1.0 - c1 * (x * x + z * z)
    out[1, 2] = -s * x + c1 * y * z
    out[2, 0] = -s * y + c1 * x * z
    out[2, 1] = s * x + c1 * y * z
    out[2, 2] = 1.0 - c1 * (x * x + y * y)
    return out


@numba.njit(cache=True, inline="always")
def _zxy(a, b, c):  # pragma: no cover - jitted
    # geometry.rotations.rot_zxy of scalars
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    out = np.empty((3, 3))
    out[0, 0] = ca * cc - sa * sb * sc
    out[0, 1] = -sa * cb
    out[0, 2] = ca * sc + sa * sb * cc
    out[1, 0] = sa * cc + ca * sb * sc
    out[1, 1] = ca * cb
    out[1, 2] = sa * sc - ca * sb * cc
    out[2, 0] = -cb * sc
    out[2, 1] = sb
    out[2, 2] = cb * cc
    return out


@numba.njit(cache=True, inline="always")
def _child(T, r, joint_parent, joint_child):  # pragma: no cover - jitted
    # T @ [r, joint_parent - r @ joint_child]: the child frame sharing the joint centre
    out = np.eye(4)
    for a in range(3):
        t = joint_parent[a]
        for b in range(3):
            t -= r[a, b] * joint_child[b]
        out[a, 3] = t
        for b in range(3):
            out[a, b] = r[a, b]
    return T @ out


@numba.njit(cache=True)
def chain_poses_axes(q, hip_p, hip_t, knee_t, knee_s, knee_axis, knee_ref, R0_ts, ankle_s,
                     ankle_f, ankle_axis, ankle_ref, R0_sf,
                     T_left0):  # pragma: no cover  # fmt: skip
    """``chain.chain_state``'s poses (S, 4, 4), joint axes and centres (n, 3) of q (n = 11,
    or 14 with the left thigh: then S = 5 and ``T_left0`` its rest pose in the pelvis).
    The model's joint geometry as in ``ArticulatedModel`` (axes as stored; the hinge
    rotations about their unit directions)."""
    n = q.shape[0]
    S = 5 if n > 11 else 4
    poses = np.zeros((S, 4, 4))
    T0 = np.eye(4)
    T0[:3, :3] = _rotvec(q[3], q[4], q[5])
    T0[:3, 3] = q[0:3]
    poses[0] = T0
    poses[1] = _child(T0, _zxy(q[6], q[7], q[8]), hip_p, hip_t)
    ku = knee_axis / np.sqrt(np.sum(knee_axis**2))
    ang = -(q[9] - knee_ref)
    poses[2] = _child(poses[1], _rotvec(ku[0] * ang, ku[1] * ang, ku[2] * ang) @ R0_ts,
                      knee_t, knee_s)  # fmt: skip
    au = ankle_axis / np.sqrt(np.sum(ankle_axis**2))
    ang = q[10] - ankle_ref
    poses[3] = _child(poses[2], _rotvec(au[0] * ang, au[1] * ang, au[2] * ang) @ R0_sf,
                      ankle_s, ankle_f)  # fmt: skip
    axes = np.zeros((n, 3))
    centres = np.zeros((n, 3))
    Rp = np.ascontiguousarray(T0[:3, :3])
    tp = T0[:3, 3].copy()
    L0 = np.ascontiguousarray(T_left0[:3, :3])
    for j in range(3):
        axes[3 + j, j] = 1.0
        centres[3 + j] = tp
    for k in range(2 if n > 11 else 1):
        # the hip's Cardan axes: Z, Rz(a)'s X, Rz(a) Rx(b)'s Y in the proximal frame R
        i0 = 6 if k == 0 else 11
        R = Rp if k == 0 else Rp @ L0
        ca, sa, cb, sb = np.cos(q[i0]), np.sin(q[i0]), np.cos(q[i0 + 1]), np.sin(q[i0 + 1])
        x1 = np.array([ca, sa, 0.0])
        y2 = np.array([-sa * cb, ca * cb, sb])
        axes[i0] = R[:, 2]
        axes[i0 + 1] = R @ x1
        axes[i0 + 2] = R @ y2
    c = Rp @ hip_p + tp
    for j in range(6, 9):
        centres[j] = c
    Rt, tt = np.ascontiguousarray(poses[1, :3, :3]), poses[1, :3, 3].copy()
    axes[9] = -(Rt @ knee_axis)
    centres[9] = Rt @ knee_t + tt
    Rs, ts = np.ascontiguousarray(poses[2, :3, :3]), poses[2, :3, 3].copy()
    axes[10] = Rs @ ankle_axis
    centres[10] = Rs @ ankle_s + ts
    if n > 11:
        T = np.eye(4)
        T[:3, :3] = L0 @ _zxy(q[11], q[12], q[13])
        T[:3, 3] = T_left0[:3, 3]
        poses[4] = T0 @ T
        for j in range(11, 14):
            centres[j] = poses[4, :3, 3]
    return poses, axes, centres


@numba.njit(cache=True)
def visibility_rows(x, seg, pw, u, v, d, fg, mask, crop, fx, fy, tau, inlier_m, kernel, scale,
                    axes, centres, moves, n_seg):  # pragma: no cover  # fmt: skip
    """The model-to-data rows of the samples ``visible_samples`` kept (``terms.model_to_data``;
    ``tests/test_tracking_kernels.py`` checks it against numpy).

    A sample in front of the observed foreground by more than ``tau``: one row along the
    optical axis (z - (d - tau)); over background observed behind it by more than ``tau``
    and inside ``crop`` (r0, r1, c0, c1): two image-plane rows toward the nearest foreground
    pixel of ``mask`` (metres at the sample's depth). Rows weigh robust(r) x pw. Returns (H
    upper triangle (n, n), g (n,), the sum of squared residuals, and per leg segment (4,) the
    samples explained by the observed depth and those tested: not hidden behind nearer
    foreground).
    """
    m = x.shape[0]
    near = max(tau, inlier_m)
    explained = np.zeros(4, np.int64)
    tested = np.zeros(4, np.int64)
    M = np.zeros((n_seg, 6, 6))
    bm = np.zeros((n_seg, 6))
    ub = np.zeros(6)
    sq = 0.0
    r0, r1, c0, c1 = crop[0], crop[1], crop[2], crop[3]
    qr = np.empty(m, np.int64)
    qc = np.empty(m, np.int64)
    qi = np.empty(m, np.int64)
    nq = 0
    for p in range(m):
        z = x[p, 2]
        s = seg[p]
        if s < 4:  # the coverage is the leg's (the left thigh is often hidden behind it)
            if d[p] > 0 and not (fg[p] and d[p] < z - near):
                tested[s] += 1
            if fg[p] and abs(z - d[p]) <= near:
                explained[s] += 1
        if fg[p] and d[p] > 0 and z < d[p] - tau:
            r = z - (d[p] - tau)
            w = _robust_weight(r, kernel, scale) * pw[p]
            sq += r * r
            if w != 0.0:
                _moment_add(M, bm, ub, s, 0.0, 0.0, 1.0, x[p, 0], x[p, 1], z, r, w)
        elif not fg[p] and d[p] > 0 and d[p] > z + tau and r1 > r0:
            rr = int(np.round(v[p]))
            cc = int(np.round(u[p]))
            if r0 <= rr < r1 and c0 <= cc < c1:
                qr[nq] = rr
                qc[nq] = cc
                qi[nq] = p
                nq += 1
    tr, tc = nearest_set_pixels(mask, qr[:nq], qc[:nq], (r0, r1, c0, c1))
    for a in range(nq):
        if not np.isfinite(tr[a]):
            continue
        p = qi[a]
        s = seg[p]
        z = x[p, 2]
        for k in range(2):
            if k == 0:
                r = (u[p] - tc[a]) * z / fx
                dx, dy, dz = 1.0, 0.0, -x[p, 0] / z
            else:
                r = (v[p] - tr[a]) * z / fy
                dx, dy, dz = 0.0, 1.0, -x[p, 1] / z
            w = _robust_weight(r, kernel, scale) * pw[p]
            sq += r * r
            if w != 0.0:
                _moment_add(M, bm, ub, s, dx, dy, dz, x[p, 0], x[p, 1], z, r, w)
    H, g = _moments_to_normal_equations(M, bm, axes, centres, moves)
    return H, g, sq, explained, tested
