"""The angle code against hand-computed rotations."""

import numpy as np
import pytest

from legmocap.geometry.rotations import (
    axis_angle_matrix,
    euler_zxy,
    invert_transform,
    kabsch,
    make_transform,
    matrix_to_rotvec,
    rot_x,
    rot_y,
    rot_z,
    rot_zxy,
    rotvec_to_matrix,
    transform_points,
)
from legmocap.kinematics.angles import angles_from_frames, angles_from_landmarks
from legmocap.kinematics.landmarks import harrington_rhjc


def test_elementary_rotations_by_hand():
    a = np.radians(30)
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(rot_z(a), [[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(rot_x(a), [[1, 0, 0], [0, c, -s], [0, s, c]])
    np.testing.assert_allclose(rot_y(a), [[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_euler_zxy_inverts_rot_zxy(rng):
    abc = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(200, 3))
    r = rot_zxy(abc[:, 0], abc[:, 1], abc[:, 2])
    back = np.stack(euler_zxy(r), -1)
    np.testing.assert_allclose(back, abc, atol=1e-9)


def test_rotvec_and_axis_angle(rng):
    v = rng.normal(size=(50, 3))
    r = rotvec_to_matrix(v)
    np.testing.assert_allclose(
        r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(r)), r, atol=1e-9)
    np.testing.assert_allclose(axis_angle_matrix([0, 0, 1], 0.3), rot_z(0.3), atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 2e-3, 0.3, 2.0, 3.0, np.pi - 1e-7])
def test_single_rotation_fast_paths_match_scipy(rng, angle):
    """One (3,) rotation vector / one (3, 3) matrix take a scalar path (the tracker's hot
    loop): the same numbers as scipy's Rotation, and as the array path."""
    from scipy.spatial.transform import Rotation

    for _ in range(50):
        v = rng.normal(size=3)
        v *= angle / np.linalg.norm(v)
        r = Rotation.from_rotvec(v).as_matrix()
        np.testing.assert_allclose(rotvec_to_matrix(v), r, atol=1e-15)
        np.testing.assert_allclose(rotvec_to_matrix(v[None])[0], r, atol=1e-15)
        np.testing.assert_allclose(matrix_to_rotvec(r), Rotation.from_matrix(r).as_rotvec(),
                                   atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(matrix_to_rotvec(r), matrix_to_rotvec(r[None])[0], atol=1e-12)
        axis = rng.normal(size=3)
        np.testing.assert_allclose(axis_angle_matrix(axis, -angle),
                                   axis_angle_matrix(axis[None], np.array([-angle]))[0],
                                   atol=1e-15)  # fmt: skip


def test_transforms_and_kabsch(rng):
    t = make_transform(rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    p = rng.normal(size=(20, 3))
    q = transform_points(t, p)
    np.testing.assert_allclose(transform_points(invert_transform(t), q), p, atol=1e-12)
    np.testing.assert_allclose(kabsch(p, q), t, atol=1e-9)


def _neutral_landmarks():
    """A right leg standing in an ISB-aligned world (X anterior, Y up, Z right), every
    segment frame equal to the world frame."""
    m = {
        "RASI": np.array([0.0, 1.0, 0.12]), "LASI": np.array([0.0, 1.0, -0.12]),
        "RPSI": np.array([-0.16, 1.0, 0.05]), "LPSI": np.array([-0.16, 1.0, -0.05]),
    }  # fmt: skip
    hx, hz = (-0.24 * 160 - 9.9) / 1000, (0.33 * 240 + 7.3) / 1000
    m["RKNE"], m["RKNM"] = np.array([hx, 0.5, hz + 0.05]), np.array([hx, 0.5, hz - 0.05])
    m["RANK"], m["RANM"] = np.array([hx, 0.08, hz + 0.035]), np.array([hx, 0.08, hz - 0.035])
    m["RMT1"], m["RMT5"] = np.array([0.16, 0.02, hz - 0.03]), np.array([0.16, 0.02, hz + 0.03])
    m["RHEE"] = np.array([-0.05, 0.02, hz])
    return m


def test_harrington_by_hand():
    m = _neutral_landmarks()
    pw = 240.0
    pd = 160.0
    expected_local = np.array([-0.24 * pd - 9.9, -0.30 * pw - 10.9, 0.33 * pw + 7.3]) / 1000
    # pelvis frame: Z = +z, X = anterior part of (mid-ASIS - mid-PSIS) -> +x, Y = +y
    np.testing.assert_allclose(harrington_rhjc(m), np.array([0, 1.0, 0]) + expected_local)


@pytest.mark.parametrize("flex, add, rot", [(30, 0, 0), (0, 10, 0), (0, 0, 15), (60, -8, 12)])
def test_hip_angles_from_rotated_thigh(flex, add, rot):
    """Rotate the thigh landmarks about the hip centre by Rz Rx Ry: recover the angles."""
    m = _neutral_landmarks()
    hjc = harrington_rhjc(m)
    r = rot_zxy(*np.radians([flex, add, rot]))
    moved = dict(m)
    for k in ("RKNE", "RKNM", "RANK", "RANM", "RMT1", "RMT5", "RHEE"):
        moved[k] = hjc + r @ (m[k] - hjc)
    np.testing.assert_allclose(angles_from_landmarks(m), 0, atol=1e-12)
    a1 = np.degrees(angles_from_landmarks(moved))
    np.testing.assert_allclose(a1, [flex, add, rot, 0, 0], atol=1e-9)


def test_knee_flexion_sign_and_ankle_dorsiflexion_sign():
    eye = np.eye(3)
    frames = {
        "pelvis": eye,
        "thigh": eye,
        "shank": rot_z(np.radians(-40)),
        "foot": rot_z(np.radians(-40)) @ rot_z(np.radians(15)),
    }
    ang = np.degrees(angles_from_frames(frames))
    np.testing.assert_allclose(ang, [0, 0, 0, 40, 15], atol=1e-9)
