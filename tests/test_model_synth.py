"""A synthetic labelled leg scan (pelvis, thigh, shank, foot, a left-thigh stub) for the
model-build tests, with a check of its own geometry.

The body is a union of simple primitives (an elliptic cylinder for the pelvis, truncated
cones for the thigh, shank and left thigh, a box for the foot); each surface point carries
the id of the primitive it lies on (0-3 as ``SEGMENTS``, 4 the left leg) and an analytic
outward normal; points inside another primitive are removed. Landmarks are snapped onto
the surface. Built in a canonical frame (x anterior, y up, z right, floor y = 0) and moved
by ``T_scan_canonical``.
"""

from __future__ import annotations

import numpy as np

from legmocap.geometry.rotations import make_transform, rotvec_to_matrix, transform_points

LEFT_LEG = 4

_LANDMARKS = {
    "RASI": (0.0, 0.95, 0.12),
    "LASI": (0.0, 0.95, -0.12),
    "RPSI": (-0.16, 0.95, 0.045),
    "LPSI": (-0.16, 0.95, -0.045),
    "RKNE": (-0.03, 0.48, 0.14),
    "RKNM": (-0.03, 0.48, 0.04),
    "RANK": (-0.04, 0.10, 0.125),
    "RANM": (-0.04, 0.10, 0.055),
    "RMT1": (0.12, 0.02, 0.045),
    "RMT5": (0.10, 0.02, 0.135),
    "RHEE": (-0.11, 0.04, 0.09),
}
_PELVIS = {"centre_xz": (-0.075, 0.0), "axes_xz": (0.085, 0.16), "y": (0.83, 1.02)}
_HJC = np.array([-0.0483, 0.867, 0.0865])
_KJC = np.array([-0.03, 0.48, 0.09])
_AJC = np.array([-0.04, 0.10, 0.09])
_FOOT = {"lo": (-0.11, 0.0, 0.045), "hi": (0.16, 0.075, 0.135)}


def _frustum(a, b, ra, rb, spacing, rng):
    """Side surface of a truncated cone from a (radius ra) to b (radius rb)."""
    axis = b - a
    length = np.linalg.norm(axis)
    w = axis / length
    u = np.cross(w, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    area = np.pi * (ra + rb) * length
    n = int(area / spacing**2)
    t = rng.uniform(0, 1, n)
    # area-uniform along the cone: radius varies linearly, accept by radius
    r = ra + (rb - ra) * t
    keep = rng.uniform(0, max(ra, rb), n) < r
    t, r = t[keep], r[keep]
    phi = rng.uniform(0, 2 * np.pi, len(t))
    radial = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    points = a + t[:, None] * axis + r[:, None] * radial
    slope = (ra - rb) / length
    normals = radial + slope * w
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return points, normals


def _inside_frustum(p, a, b, ra, rb, shrink=1e-4):
    axis = b - a
    length2 = axis @ axis
    t = (p - a) @ axis / length2
    r = ra + (rb - ra) * np.clip(t, 0, 1)
    d = np.linalg.norm(p - (a + t[:, None] * axis), axis=1)
    return (t > 0) & (t < 1) & (d < r - shrink)


def _pelvis(spacing, rng):
    (cx, cz), (ax, az), (y0, y1) = _PELVIS["centre_xz"], _PELVIS["axes_xz"], _PELVIS["y"]
    perimeter = np.pi * (3 * (ax + az) - np.sqrt((3 * ax + az) * (ax + 3 * az)))
    n = int(perimeter * (y1 - y0) / spacing**2)
    phi = rng.uniform(0, 2 * np.pi, 4 * n)
    # accept by local arc length so that the density is uniform
    speed = np.hypot(ax * np.sin(phi), az * np.cos(phi))
    phi = phi[rng.uniform(0, max(ax, az), len(phi)) < speed][:n]
    y = rng.uniform(y0, y1, len(phi))
    points = np.column_stack([cx + ax * np.cos(phi), y, cz + az * np.sin(phi)])
    normals = np.column_stack([np.cos(phi) / ax, np.zeros_like(phi), np.sin(phi) / az])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return points, normals


def _inside_pelvis(p):
    (cx, cz), (ax, az), (y0, y1) = _PELVIS["centre_xz"], _PELVIS["axes_xz"], _PELVIS["y"]
    e = ((p[:, 0] - cx) / ax) ** 2 + ((p[:, 2] - cz) / az) ** 2
    return (e < 0.999) & (p[:, 1] > y0) & (p[:, 1] < y1)


def _box(lo, hi, spacing, rng):
    lo, hi = np.asarray(lo), np.asarray(hi)
    pts, nrm = [], []
    for axis in range(3):
        for side, value in ((-1, lo[axis]), (1, hi[axis])):
            if axis == 1 and side == -1:
                continue  # the sole stands on the floor: not scanned
            others = [k for k in range(3) if k != axis]
            area = np.prod(hi[others] - lo[others])
            n = int(area / spacing**2)
            p = rng.uniform(lo, hi, size=(n, 3))
            p[:, axis] = value
            normal = np.zeros((n, 3))
            normal[:, axis] = side
            pts.append(p)
            nrm.append(normal)
    return np.concatenate(pts), np.concatenate(nrm)


def _inside_box(p, lo, hi):
    return np.all((p > np.asarray(lo) + 1e-4) & (p < np.asarray(hi) - 1e-4), axis=1)


def synthetic_leg_scan(
    spacing_m: float = 0.003,
    seed: int = 0,
    T_scan_canonical: np.ndarray | None = None,
    with_left_leg: bool = True,
):
    """(points (n, 3), normals (n, 3), labels (n,), landmarks dict) in the scan frame."""
    rng = np.random.default_rng(seed)
    top = _HJC + np.array([0.0, 0.08, 0.0])
    lhjc = _HJC * np.array([1, 1, -1])
    parts = [
        (_pelvis(spacing_m, rng), 0),
        (_frustum(top, _KJC, 0.085, 0.052, spacing_m, rng), 1),
        (_frustum(_KJC, _AJC, 0.052, 0.036, spacing_m, rng), 2),
        (_box(_FOOT["lo"], _FOOT["hi"], spacing_m, rng), 3),
    ]
    if with_left_leg:
        parts.append((_frustum(lhjc + [0, 0.08, 0], lhjc - [0, 0.30, 0], 0.085, 0.07,
                               spacing_m, rng), LEFT_LEG))  # fmt: skip
    inside = [
        _inside_pelvis,
        lambda p: _inside_frustum(p, top, _KJC, 0.085, 0.052),
        lambda p: _inside_frustum(p, _KJC, _AJC, 0.052, 0.036),
        lambda p: _inside_box(p, _FOOT["lo"], _FOOT["hi"]),
    ]
    if with_left_leg:
        inside.append(
            lambda p: _inside_frustum(p, lhjc + [0, 0.08, 0], lhjc - [0, 0.30, 0], 0.085, 0.07)
        )
    points, normals, labels = [], [], []
    for k, ((p, n), label) in enumerate(parts):
        hidden = np.zeros(len(p), bool)
        for j, test in enumerate(inside):
            if j != k:
                hidden |= test(p)
        points.append(p[~hidden])
        normals.append(n[~hidden])
        labels.append(np.full(int((~hidden).sum()), label))
    points = np.concatenate(points)
    normals = np.concatenate(normals)
    labels = np.concatenate(labels)
    # landmarks snapped onto the nearest surface point
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    landmarks = {}
    for name, xyz in _LANDMARKS.items():
        _, i = tree.query(xyz)
        landmarks[name] = points[i].copy()
    if T_scan_canonical is not None:
        points = transform_points(T_scan_canonical, points)
        normals = normals @ T_scan_canonical[:3, :3].T
        landmarks = {
            k: transform_points(T_scan_canonical, v[None])[0] for k, v in landmarks.items()
        }
    return points, normals, labels, landmarks


def random_pose(rng: np.random.Generator) -> np.ndarray:
    """A random rigid transform (rotation vector up to pi, translation up to 2 m)."""
    return make_transform(rotvec_to_matrix(rng.uniform(-1.8, 1.8, 3)), rng.uniform(-2, 2, 3))


def test_synthetic_scan_is_sane():
    points, normals, labels, landmarks = synthetic_leg_scan()
    assert set(np.unique(labels)) == {0, 1, 2, 3, LEFT_LEG}
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(np.stack([np.array(v) for v in _LANDMARKS.values()]))
    assert d.max() < 0.02  # the nominal landmarks lie close to the surface
    assert 20_000 < len(points) < 120_000
