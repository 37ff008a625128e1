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
    idx = np.floor(p / voxel_size_m).astype(np.int64)
    idx -= idx.min(axis=0)
    dims = idx.max(axis=0) + 1
    keys = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    ids, m = _voxel_ids(keys)
    nrm = p if normals is None else np.ascontiguousarray(normals, dtype=np.float64)
    out, nout = _average(p, nrm, ids, m, normals is not None)
    return out, None if normals is None else nout
