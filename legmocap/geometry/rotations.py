"""Rotation matrices, Cardan angles and rigid transforms.

Every function accepts stacked inputs: rotations ``(..., 3, 3)``, vectors ``(..., 3)``,
homogeneous transforms ``(..., 4, 4)``. ``T_a_b`` maps coordinates in frame b to frame a.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "unit",
    "rot_x",
    "rot_y",
    "rot_z",
    "rot_zxy",
    "euler_zxy",
    "axis_angle_matrix",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "make_transform",
    "invert_transform",
    "transform_points",
    "kabsch",
]


def unit(v: np.ndarray) -> np.ndarray:
    """v / |v| along the last axis."""
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rot(angle: np.ndarray, i: int, j: int) -> np.ndarray:
    angle = np.asarray(angle, float)
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros(angle.shape + (3, 3))
    k = 3 - i - j
    r[..., k, k] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


def rot_x(angle_rad: np.ndarray) -> np.ndarray:
    """Rotation about x, shape angle.shape + (3, 3)."""
    return _rot(angle_rad, 1, 2)


def rot_y(angle_rad: np.ndarray) -> np.ndarray:
    """Rotation about y."""
    return _rot(angle_rad, 2, 0)


def rot_z(angle_rad: np.ndarray) -> np.ndarray:
    """Rotation about z."""
    return _rot(angle_rad, 0, 1)


def rot_zxy(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Rz(a) @ Rx(b) @ Ry(c) (ISB / Grood & Suntay Cardan order), radians."""
    return rot_z(a) @ rot_x(b) @ rot_y(c)


def euler_zxy(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, c) in radians with ``r = Rz(a) Rx(b) Ry(c)``; b in [-pi/2, pi/2]."""
    r = np.asarray(r, float)
    a = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    b = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    c = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    return a, b, c


def axis_angle_matrix(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation by ``angle_rad`` about the unit ``axis`` (Rodrigues), shape (..., 3, 3)."""
    axis = unit(axis)
    angle = np.asarray(angle_rad, float)
    k = np.zeros(np.broadcast_shapes(axis.shape[:-1], angle.shape) + (3, 3))
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    k[..., 0, 1], k[..., 0, 2] = -z, y
    k[..., 1, 0], k[..., 1, 2] = z, -x
    k[..., 2, 0], k[..., 2, 1] = -y, x
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, radians) to matrix, shape (..., 3, 3)."""
    rotvec = np.asarray(rotvec, float)
    angle = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(angle[..., None] > 1e-12, rotvec, np.array([0.0, 0.0, 1.0]))
    return axis_angle_matrix(safe, np.where(angle > 1e-12, angle, 0.0))


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix to rotation vector (radians), shape (..., 3)."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(r, float)
    flat = r.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(r.shape[:-2] + (3,))


def make_transform(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous (..., 4, 4) from rotation (..., 3, 3) and translation (..., 3)."""
    r = np.asarray(r, float)
    t = np.asarray(t, float)
    shape = np.broadcast_shapes(r.shape[:-2], t.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def invert_transform(t: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    t = np.asarray(t, float)
    r = np.swapaxes(t[..., :3, :3], -1, -2)
    return make_transform(r, -np.einsum("...ij,...j->...i", r, t[..., :3, 3]))


def transform_points(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points (n, 3) (or stacked (..., 4, 4) to (..., n, 3))."""
    t = np.asarray(t, float)
    points = np.asarray(points, float)
    return points @ np.swapaxes(t[..., :3, :3], -1, -2) + t[..., None, :3, 3]


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Proper rigid transform T (4, 4) minimising sum w |T source - target|^2.

    source, target : (n, 3) corresponding points, n >= 3 not collinear.
    """
    source = np.asarray(source, float)
    target = np.asarray(target, float)
    w = np.ones(len(source)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    cs, ct = w @ source, w @ target
    h = (source - cs).T @ ((target - ct) * w[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return make_transform(r, ct - r @ cs)
