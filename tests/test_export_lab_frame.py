"""The export lab frame: proper rotation, axes from floor and pelvis, origin on the floor."""

from __future__ import annotations

import numpy as np
import pytest

from legmocap.errors import ExportError
from legmocap.geometry.rotations import make_transform, rot_x, rot_y, rot_z
from legmocap.kinematics.lab_frame import lab_frame_from_tracking


def _scene(rng, heading_rad=0.3, tilt_rad=0.4):
    """A camera looking at a subject on a floor: returns floor plane, poses, lab truth."""
    # Truth: lab frame (X forward, Y up, Z right) expressed in the camera.
    r_cam_lab = rot_x(-tilt_rad) @ rot_z(np.pi) @ rot_y(heading_rad)  # arbitrary proper
    o_cam_lab = np.array([0.2, 1.1, 2.5])
    T_cam_lab = make_transform(r_cam_lab, o_cam_lab)
    n = r_cam_lab[:, 1]
    plane = np.r_[n, -n @ o_cam_lab]
    poses = np.zeros((20, 4, 4, 4))
    for t in range(20):
        # pelvis 0.95 m above the lab origin, small sway, facing lab +X
        r = rot_y(0.02 * np.sin(t)) @ rot_z(0.05 * np.cos(t))
        T_lab_pelvis = make_transform(r, np.array([0.01 * t, 0.95, 0.0]))
        for k in range(4):
            poses[t, k] = T_cam_lab @ T_lab_pelvis
    return plane, poses, T_cam_lab


def test_recovers_lab_frame(rng):
    plane, poses, T_cam_lab = _scene(rng)
    tracked = np.ones(20, bool)
    T = lab_frame_from_tracking(plane, poses, tracked, n_frames=20)
    r = T[:3, :3]
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    # Y is exactly the floor normal; X close to the mean facing direction
    np.testing.assert_allclose(r[1], plane[:3], atol=1e-12)
    T_lab = T @ T_cam_lab
    np.testing.assert_allclose(T_lab[:3, 1], [0, 1, 0], atol=1e-12)
    assert T_lab[0, 0] > 0.99
    # origin on the floor under the pelvis: pelvis height 0.95 m, mean x/z 0
    p = (T @ poses[:, 0])[:, :3, 3]
    assert p[:, 1] == pytest.approx(np.full(20, 0.95), abs=1e-9)
    assert abs(p[:, 0].mean()) < 1e-9 and abs(p[:, 2].mean()) < 1e-3


def test_right_side_stays_right(rng):
    plane, poses, T_cam_lab = _scene(rng)
    T = lab_frame_from_tracking(plane, poses, np.ones(20, bool))
    # A point to the subject's right (pelvis +Z) has lab z > 0, not mirrored.
    right = poses[0, 0] @ np.array([0.0, 0.0, 0.1, 1.0])
    left = poses[0, 0] @ np.array([0.0, 0.0, -0.1, 1.0])
    assert (T @ right)[2] > (T @ left)[2]


def test_uses_first_tracked_frames_only(rng):
    plane, poses, _ = _scene(rng)
    tracked = np.zeros(20, bool)
    tracked[5:] = True
    poses[:5] = np.nan
    T = lab_frame_from_tracking(plane, poses, tracked, n_frames=3)
    p = (T @ poses[5:8, 0])[:, :3, 3]
    assert abs(p[:, 0].mean()) < 1e-9
    assert np.isfinite(T).all()


def test_floor_normal_is_trusted_and_no_floor(rng, caplog):
    plane, poses, _ = _scene(rng)
    T2 = lab_frame_from_tracking(-plane, poses, np.ones(20, bool))  # an upside-down pelvis
    np.testing.assert_allclose(T2[1, :3], -plane[:3], atol=1e-12)
    assert np.linalg.det(T2[:3, :3]) == pytest.approx(1.0)
    assert "upside down" in caplog.text
    T3 = lab_frame_from_tracking(np.full(4, np.nan), poses, np.ones(20, bool))
    assert np.linalg.det(T3[:3, :3]) == pytest.approx(1.0)


def test_no_tracked_frame_raises(rng):
    plane, poses, _ = _scene(rng)
    with pytest.raises(ExportError, match="no tracked frame"):
        lab_frame_from_tracking(plane, poses, np.zeros(20, bool))
