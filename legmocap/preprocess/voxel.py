"""Voxel grid: every occupied voxel is replaced by the mean of its points (PCL's VoxelGrid).

Voxels are aligned to the camera origin (voxel ``floor(p / size)``), so the grid does not
move with the cloud and a frame's result does not depend on the other points.
"""

from __future__ import annotations

import numpy as np

__all__ = ["voxel_average"]


def voxel_average(
    points_m: np.ndarray, voxel_size_m: float, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Average points (n, 3) per voxel of edge ``voxel_size_m``.

    Returns (points (m, 3), normals (m, 3) or None): the mean point of every occupied voxel,
    in the order of the voxels' keys; normals, when given, are averaged and renormalised
    (a voxel whose normals cancel keeps the normal of one of its points).
    """
    p = np.asarray(points_m, float)
    if len(p) == 0:
        return p.reshape(0, 3), None if normals is None else np.zeros((0, 3))
    idx = np.floor(p / voxel_size_m).astype(np.int64)
    idx -= idx.min(axis=0)
    dims = idx.max(axis=0) + 1
    keys = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    order = np.argsort(keys)
    sk = keys[order]
    starts = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1])))
    m = len(starts)
    if m == len(p):  # every point alone in its voxel: nothing to average
        out = p[order]
        if normals is None:
            return out, None
        nrm = np.asarray(normals, float)[order]
        return out, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    counts = np.diff(np.append(starts, len(p))).astype(float)
    out = np.add.reduceat(p[order], starts, axis=0) / counts[:, None]
    first = order[starts]
    if normals is None:
        return out, None
    nrm = np.asarray(normals, float)
    nout = np.add.reduceat(nrm[order], starts, axis=0)
    length = np.linalg.norm(nout, axis=1)
    bad = length < 1e-9
    nout[bad] = nrm[first[bad]]
    length[bad] = 1.0
    return out, nout / length[:, None]
