"""Rotation matrices, Cardan angles and rigid transforms.

Every function accepts stacked inputs: rotations ``(..., 3, 3)``, vectors ``(..., 3)``,
homogeneous transforms ``(..., 4, 4)``. ``T_a_b`` maps coordinates in frame b to frame a.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "unit",
    "perpendicular",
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


def perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector normal to v (3,): v x e, e the x axis (the y axis when v is within
    about 25 deg of x)."""
    v = np.asarray(v, float)
    return unit(np.cross(v, [1.0, 0.0, 0.0] if abs(v[0]) < 0.9 else [0.0, 1.0, 0.0]))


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
    if np.ndim(a) == 0 and np.ndim(b) == 0 and np.ndim(c) == 0:
        # the product written out (the solvers' case: one joint, many times a frame)
        ca, sa = math.cos(a), math.sin(a)
        cb, sb = math.cos(b), math.sin(b)
        cc, sc = math.cos(c), math.sin(c)
        return np.array(
            [
                [ca * cc - sa * sb * sc, -sa * cb, ca * sc + sa * sb * cc],
                [sa * cc + ca * sb * sc, ca * cb, sa * sc - ca * sb * cc],
                [-cb * sc, sb, cb * cc],
            ]
        )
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
    if axis.shape == (3,) and angle.ndim == 0:
        return _rotvec_to_matrix_one(axis * float(angle))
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
    if rotvec.shape == (3,):
        return _rotvec_to_matrix_one(rotvec)
    angle = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(angle[..., None] > 1e-12, rotvec, np.array([0.0, 0.0, 1.0]))
    return axis_angle_matrix(safe, np.where(angle > 1e-12, angle, 0.0))


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix to rotation vector (radians), shape (..., 3)."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(r, float)
    if r.shape == (3, 3):
        return _matrix_to_rotvec_one(r)
    flat = r.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(r.shape[:-2] + (3,))


def _rotvec_to_matrix_one(v: np.ndarray) -> np.ndarray:
    """rotvec_to_matrix of one (3,) vector in scalar arithmetic (the tracker calls it
    ~100 times per frame; the array path costs ~30 us a call)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle <= 1e-12:
        return np.eye(3)
    x, y, z = x / angle, y / angle, z / angle
    s, c1 = math.sin(angle), 1.0 - math.cos(angle)
    return np.array(
        [
            [1.0 - c1 * (y * y + z * z), -s * z + c1 * x * y, s * y + c1 * x * z],
            [s * z + c1 * x * y, 1.0 - c1 * (x * x + z * z), -s * x + c1 * y * z],
            [-s * y + c1 * x * z, s * x + c1 * y * z, 1.0 - c1 * (x * x + y * y)],
        ]
    )


def _matrix_to_rotvec_one(r: np.ndarray) -> np.ndarray:
    """matrix_to_rotvec of one (3, 3) matrix: unit quaternion by the largest of its four
    squared components (Shepperd 1978), then ``2 atan2(|v|, w) v / |v|`` with w >= 0, as
    scipy's ``Rotation`` does (which costs ~130 us a call)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = r.tolist()
    tr = m00 + m11 + m22
    k = max((tr, 0), (m00, 1), (m11, 2), (m22, 3))[1]
    if k == 0:
        w, x, y, z = 1.0 + tr, m21 - m12, m02 - m20, m10 - m01
    elif k == 1:
        w, x, y, z = m21 - m12, 1.0 + 2.0 * m00 - tr, m01 + m10, m02 + m20
    elif k == 2:
        w, x, y, z = m02 - m20, m01 + m10, 1.0 + 2.0 * m11 - tr, m12 + m21
    else:
        w, x, y, z = m10 - m01, m02 + m20, m12 + m21, 1.0 + 2.0 * m22 - tr
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    sv = math.sqrt(x * x + y * y + z * z)
    angle = 2.0 * math.atan2(sv, w)
    # small angles: angle / sin(angle / 2) -> 2 + angle^2 / 12 (no division by ~0)
    scale = 2.0 + angle * angle / 12.0 + 7.0 * angle**4 / 2880.0 if angle <= 1e-3 else angle / sv
    return np.array([scale * x, scale * y, scale * z])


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
