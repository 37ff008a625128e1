"""Voxel grid: every occupied voxel is replaced by the mean of its points (PCL's VoxelGrid).

Voxels are aligned to the camera origin (voxel ``floor(p / size)``), so the grid does not
move with the cloud and a frame's result does not depend on the other points. The voxels
are found with an open-addressing hash table (O(n), no sort); they come out in the order of
their first point.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["voxel_average"]


@numba.njit(cache=True)
def _voxel_ids(points, voxel_size_m):  # pragma: no cover - jitted
    # voxel index floor(p / size) per axis (as numpy computes it), shifted to start at 0,
    # one integer key per voxel, then an open-addressing table (key and id side by side:
    # one cache line per probe) gives each voxel its id in the order of its first point
    n = points.shape[0]
    vox = np.empty((n, 3), np.int64)
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    for a in range(3):
        lo[a] = np.iinfo(np.int64).max
        hi[a] = np.iinfo(np.int64).min
    for i in range(n):
        for a in range(3):
            v = np.int64(np.floor(points[i, a] / voxel_size_m))
            vox[i, a] = v
            if v < lo[a]:
                lo[a] = v
            if v > hi[a]:
                hi[a] = v
    d1 = hi[1] - lo[1] + 1
    d2 = hi[2] - lo[2] + 1
    size = 1
    while size < 2 * n:
        size *= 2
    table = np.full(2 * size, -1, np.int64)
    ids = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        key = ((vox[i, 0] - lo[0]) * d1 + (vox[i, 1] - lo[1])) * d2 + (vox[i, 2] - lo[2])
        h = (key * np.int64(-7046029254386353131)) & (size - 1)  # Fibonacci hashing
        while True:
            if table[2 * h + 1] < 0:
                table[2 * h] = key
                table[2 * h + 1] = m
                ids[i] = m
                m += 1
                break
            if table[2 * h] == key:
                ids[i] = table[2 * h + 1]
                break
            h = (h + 1) & (size - 1)
    return ids, m


@numba.njit(cache=True)
def _average(points, normals, ids, m, with_normals):  # pragma: no cover - jitted
    out = np.zeros((m, 3))
    nout = np.zeros((m, 3))
    first = np.full(m, -1, np.int64)
    cnt = np.zeros(m)
    for i in range(points.shape[0]):
        v = ids[i]
        if first[v] < 0:
            first[v] = i
        cnt[v] += 1.0
        for a in range(3):
            out[v, a] += points[i, a]
            if with_normals:
                nout[v, a] += normals[i, a]
    for v in range(m):
        for a in range(3):
            out[v, a] /= cnt[v]
        if with_normals:
            length = np.sqrt(nout[v, 0] ** 2 + nout[v, 1] ** 2 + nout[v, 2] ** 2)
            if length < 1e-9:  # normals that cancel: keep the first point's
                for a in range(3):
                    nout[v, a] = normals[first[v], a]
                length = np.sqrt(nout[v, 0] ** 2 + nout[v, 1] ** 2 + nout[v, 2] ** 2)
            for a in range(3):
                nout[v, a] /= length
    return out, nout


def voxel_average(
    points_m: np.ndarray, voxel_size_m: float, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Average points (n, 3) per voxel of edge ``voxel_size_m``.

    Returns (points (m, 3), normals (m, 3) or None): the mean point of every occupied voxel,
    in the order of each voxel's first point; normals, when given, are averaged and
    renormalised (a voxel whose normals cancel keeps the normal of its first point).
    """
    p = np.ascontiguousarray(points_m, dtype=np.float64)
    if len(p) == 0:
        return p.reshape(0, 3), None if normals is None else np.zeros((0, 3))
    ids, m = _voxel_ids(p, float(voxel_size_m))
    nrm = p if normals is None else np.ascontiguousarray(normals, dtype=np.float64)
    out, nout = _average(p, nrm, ids, m, normals is not None)
    return out, None if normals is None else nout
