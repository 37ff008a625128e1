"""Normals of a depth image's points, oriented toward the camera.

Per pixel, a plane is fitted (PCA, the smallest-eigenvalue eigenvector of the covariance)
to the kept pixels of the ``(2 r + 1)^2`` image window whose points lie within
``max_jump_m`` of the pixel's point (neighbours across a depth edge are left out). Using the
image grid as the neighbourhood makes this O(n r^2) with no search structure. Clouds
without a pixel grid use :func:`knn_normals` (a k-d tree, k neighbours).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["image_normals", "knn_normals", "orient_toward_camera"]


def orient_toward_camera(points_m: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Flip normals (n, 3) so that they point toward the camera origin (n . p <= 0)."""
    flip = np.einsum("ij,ij->i", normals, points_m) > 0
    out = normals.copy()
    out[flip] *= -1
    return out


@numba.njit(cache=True, fastmath=True)
def _smallest_eigvec(c00, c01, c02, c11, c12, c22):  # pragma: no cover - jitted
    # symmetric positive semi-definite 3x3: the smallest eigenvalue by Newton's method on
    # the characteristic polynomial from 0 (monotone convergence from below the smallest
    # root), then the eigenvector as the largest cross product of two rows of (C - l I)
    c2 = c00 + c11 + c22
    c1 = c00 * c11 + c00 * c22 + c11 * c22 - c01 * c01 - c02 * c02 - c12 * c12
    c0 = (
        c00 * (c11 * c22 - c12 * c12)
        - c01 * (c01 * c22 - c12 * c02)
        + c02 * (c01 * c12 - c11 * c02)
    )
    lam = 0.0
    if c1 > 1e-30:
        for _ in range(4):
            pv = ((c2 - lam) * lam - c1) * lam + c0
            dp = (2.0 * c2 - 3.0 * lam) * lam - c1
            if dp >= 0.0:
                break
            lam -= pv / dp
    a00, a11, a22 = c00 - lam, c11 - lam, c22 - lam
    best = -1.0
    nx, ny, nz = 0.0, 0.0, 1.0
    # rows (a00, c01, c02), (c01, a11, c12), (c02, c12, a22)
    for pair in range(3):
        if pair == 0:
            ux, uy, uz, vx, vy, vz = a00, c01, c02, c01, a11, c12
        elif pair == 1:
            ux, uy, uz, vx, vy, vz = a00, c01, c02, c02, c12, a22
        else:
            ux, uy, uz, vx, vy, vz = c01, a11, c12, c02, c12, a22
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        n2 = cx * cx + cy * cy + cz * cz
        if n2 > best:
            best = n2
            nx, ny, nz = cx, cy, cz
    if best <= 0.0:
        return 0.0, 0.0, 1.0
    s = 1.0 / np.sqrt(best)
    return nx * s, ny * s, nz * s


@numba.njit(cache=True, fastmath=True)
def _image_normals(index, points, radius, max_jump):  # pragma: no cover - jitted
    h, w = index.shape
    n = points.shape[0]
    out = np.zeros((n, 3))
    jump2 = max_jump * max_jump
    for v in range(h):
        for u in range(w):
            i = index[v, u]
            if i < 0:
                continue
            px, py, pz = points[i, 0], points[i, 1], points[i, 2]
            cnt = 0
            sx = sy = sz = 0.0
            sxx = sxy = sxz = syy = syz = szz = 0.0
            for vv in range(max(0, v - radius), min(h, v + radius + 1)):
                for uu in range(max(0, u - radius), min(w, u + radius + 1)):
                    j = index[vv, uu]
                    if j < 0:
                        continue
                    dx = points[j, 0] - px
                    dy = points[j, 1] - py
                    dz = points[j, 2] - pz
                    if dx * dx + dy * dy + dz * dz > jump2:
                        continue
                    cnt += 1
                    sx += dx
                    sy += dy
                    sz += dz
                    sxx += dx * dx
                    sxy += dx * dy
                    sxz += dx * dz
                    syy += dy * dy
                    syz += dy * dz
                    szz += dz * dz
            if cnt < 3:
                nx, ny, nz = 0.0, 0.0, -1.0
            else:
                mx, my, mz = sx / cnt, sy / cnt, sz / cnt
                nx, ny, nz = _smallest_eigvec(
                    sxx / cnt - mx * mx,
                    sxy / cnt - mx * my,
                    sxz / cnt - mx * mz,
                    syy / cnt - my * my,
                    syz / cnt - my * mz,
                    szz / cnt - mz * mz,
                )
            if nx * px + ny * py + nz * pz > 0.0:
                nx, ny, nz = -nx, -ny, -nz
            out[i, 0] = nx
            out[i, 1] = ny
            out[i, 2] = nz
    return out


def image_normals(
    index: np.ndarray, points_m: np.ndarray, radius_px: int = 2, max_jump_m: float = 0.03
) -> np.ndarray:
    """Unit normals (n, 3) toward the camera for points (n, 3) laid out on an image.

    index : (H, W) int, the point index of each pixel (-1 = no point). A point with fewer
    than three usable neighbours gets the normal (0, 0, -1), facing the camera.
    """
    return _image_normals(
        np.ascontiguousarray(index, dtype=np.int64),
        np.ascontiguousarray(points_m, dtype=np.float64),
        int(radius_px),
        float(max_jump_m),
    )


def knn_normals(points_m: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals (n, 3) toward the camera by PCA of each point's k nearest neighbours."""
    p = np.asarray(points_m, float)
    if len(p) < 3:
        return np.tile([0.0, 0.0, -1.0], (len(p), 1))
    kk = min(k, len(p))
    _, idx = cKDTree(p).query(p, k=kk)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    return orient_toward_camera(p, vecs[:, :, 0])
