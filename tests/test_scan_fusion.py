"""Scan fusion on depth frames rendered (Open3D ray casting) from a known mesh."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from legmocap.config import ModelConfig
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.preprocess.fusion import fuse_depth_frames, undistort_depth

# a smaller depth camera than the Kinect's 512 x 424 keeps the test fast (same field of view)
CAMERA = CameraIntrinsics(width=256, height=212, fx=182.7, fy=182.7, cx=127.4, cy=102.7)


def subject_mesh():
    """A standing 'subject' (legs, pelvis box, trunk, head; not rotationally symmetric)."""
    import open3d as o3d

    g = o3d.geometry.TriangleMesh
    parts = []
    for z, r in ((0.1, 0.07), (-0.1, 0.065)):
        leg = g.create_cylinder(r, 0.85, resolution=48, split=12)
        leg.rotate(leg.get_rotation_matrix_from_xyz((np.pi / 2, 0, 0)), center=(0, 0, 0))
        leg.translate((0.0, 0.425 + 0.04, z))
        parts.append(leg)
        foot = g.create_box(0.25, 0.07, 0.1)
        foot.translate((-0.06, 0.0, z - 0.05))
        parts.append(foot)
    pelvis = g.create_box(0.22, 0.25, 0.36)
    pelvis.translate((-0.11, 0.85, -0.18))
    trunk = g.create_box(0.2, 0.45, 0.32)
    trunk.translate((-0.12, 1.1, -0.16))
    head = g.create_sphere(0.1, resolution=24)
    head.translate((0.0, 1.68, 0.0))
    mesh = parts[0]
    for p in parts[1:] + [pelvis, trunk, head]:
        mesh += p
    return mesh


def render_orbit(mesh, n_frames=20, radius_m=1.6, noise_m=0.0015, seed=0, arc=1.9 * np.pi):
    """Depth frames (uint16 mm) of a camera circling the mesh, with the floor; true poses."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    floor = o3d.geometry.TriangleMesh.create_box(3.0, 0.02, 3.0)
    floor.translate((-1.5, -0.02, -1.5))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(floor))
    rng = np.random.default_rng(seed)
    # Open3D casts rays through pixel centres u + 0.5; legacy/OpenCV pixels are centred on u
    k_open3d = CAMERA.matrix.copy()
    k_open3d[:2, 2] += 0.5
    frames, poses = [], []
    for theta in np.linspace(0, arc, n_frames):
        c = np.array([radius_m * np.cos(theta), 1.1, radius_m * np.sin(theta)])
        z = np.array([0.0, 0.8, 0.0]) - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, y, z])
        T[:3, 3] = c
        rays = scene.create_rays_pinhole(
            o3d.core.Tensor(k_open3d), o3d.core.Tensor(np.linalg.inv(T)),
            CAMERA.width, CAMERA.height,
        )  # fmt: skip
        t_hit = scene.cast_rays(rays)["t_hit"].numpy()
        depth = t_hit * (rays.numpy()[..., 3:] @ T[:3, 2])
        valid = np.isfinite(depth)
        depth = np.where(valid, depth + rng.normal(0.0, noise_m, depth.shape), 0.0)
        frames.append(np.round(depth * 1000).astype(np.uint16))
        poses.append(T)
    return frames, np.stack(poses)


def surface_distance(mesh, points_m):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(points_m.astype(np.float32))).numpy()


@pytest.fixture(scope="module")
def fused():
    mesh = subject_mesh()
    frames, poses = render_orbit(mesh)
    cfg = dataclasses.replace(ModelConfig(), scan_voxel_size_m=0.005, scan_truncation_m=0.02)
    return mesh, poses, fuse_depth_frames(frames, CAMERA, cfg)


def test_fused_surface_is_within_3_mm_of_the_truth(fused):
    mesh, poses, scan = fused
    world = scan.points_m @ poses[0][:3, :3].T + poses[0][:3, 3]
    d = surface_distance(mesh, world)
    assert np.median(d) < 0.003, np.median(d)
    assert np.mean(d < 0.02) > 0.97  # floor and background cut
    assert len(scan.points_m) > 10_000


def test_camera_poses_are_recovered(fused):
    _, poses, scan = fused
    assert scan.n_frames_skipped == 0
    T_true = np.linalg.inv(poses[0]) @ poses
    # the subject's centre seen from each camera, and the camera orientations
    centre = np.linalg.inv(poses[0]) @ np.array([0.0, 0.8, 0.0, 1.0])
    seen_est = np.linalg.inv(scan.T_world_camera) @ centre
    seen_true = np.linalg.inv(T_true) @ centre
    assert np.linalg.norm(seen_est - seen_true, axis=1).max() < 0.005
    r = np.einsum("tji,tjk->tik", scan.T_world_camera[:, :3, :3], T_true[:, :3, :3])
    angle_deg = np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert angle_deg.max() < 1.0, angle_deg


def test_floor_is_found_and_normals_point_outward(fused):
    mesh, poses, scan = fused
    up_world = poses[0][:3, :3] @ scan.floor_plane[:3]
    np.testing.assert_allclose(up_world, [0, 1, 0], atol=0.02)
    # outward: moving along the normal leaves the subject (distance grows)
    world = scan.points_m @ poses[0][:3, :3].T + poses[0][:3, 3]
    n_world = scan.normals @ poses[0][:3, :3].T
    sample = slice(None, None, 20)
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    probe = (world[sample] + 0.01 * n_world[sample]).astype(np.float32)
    occ = scene.compute_occupancy(o3d.core.Tensor(probe)).numpy()
    assert np.mean(occ == 0) > 0.95


def test_undistort_depth_keeps_points(rng):
    cam = dataclasses.replace(CAMERA, distortion=(0.09, -0.27, 0.0, 0.0, 0.095))
    depth = np.full((cam.height, cam.width), 1500, np.uint16)
    out = undistort_depth(depth, cam)
    assert out.dtype == np.float32
    centre = out[
        cam.height // 2 - 20 : cam.height // 2 + 20, cam.width // 2 - 20 : cam.width // 2 + 20
    ]
    np.testing.assert_allclose(centre, 1.5, atol=1e-6)
    plain = undistort_depth(depth, CAMERA)
    np.testing.assert_allclose(plain, 1.5)


@pytest.fixture(scope="module")
def scan_session(tmp_path_factory):
    from legmocap.formats.session import create_session
    from legmocap.sensor import DepthFrame, SensorInfo

    frames, _ = render_orbit(subject_mesh(), n_frames=4, arc=np.radians(12))
    path = tmp_path_factory.mktemp("session") / "session.h5"
    sensor = SensorInfo(model="test", serial="0", intrinsics=CAMERA)
    with create_session(path, sensor, subject_id="S1") as s:
        with s.add_recording("turn", kind="scan", fps=30.0) as rec:
            for i, depth in enumerate(frames):
                rec.append(DepthFrame(depth=depth, timestamp_s=i / 30.0, sequence=i))
        with s.add_recording("walk", kind="trial", fps=30.0) as rec:
            rec.append(DepthFrame(depth=frames[0], timestamp_s=0.0, sequence=0))
    return path


def test_scan_command_writes_a_ply(scan_session, tmp_path):
    from click.testing import CliRunner

    from legmocap.cli.main import cli
    from legmocap.formats.ply import read_scan

    out = tmp_path / "scan.ply"
    result = CliRunner().invoke(cli, ["scan", str(scan_session), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output
    scan = read_scan(out)
    assert len(scan.points_m) > 5000 and scan.normals is not None


def test_scan_command_errors_are_one_line(scan_session, tmp_path):
    from click.testing import CliRunner

    from legmocap.cli.main import cli

    out = tmp_path / "scan.ply"
    result = CliRunner().invoke(cli, ["scan", str(scan_session), "--trial", "nope", "-o", str(out)])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("legmocap: error:")
    assert "no recording 'nope'" in lines[0] and "turn" in lines[0]
    assert not out.exists()


def test_scan_command_on_a_file_that_is_not_a_session(tmp_path):
    from click.testing import CliRunner

    from legmocap.cli.main import cli

    bad = tmp_path / "x.h5"
    bad.write_text("no")
    result = CliRunner().invoke(cli, ["scan", str(bad), "-o", str(tmp_path / "s.ply")])
    assert result.exit_code == 1 and result.output.startswith("legmocap: error:")
    assert not (tmp_path / "s.ply").exists()


def test_fusing_a_simulated_scan_recording_matches_the_true_surface():
    """The simulator's scan recording (legmocap.simulate: a depth camera moved around the
    standing subject, Kinect noise) fused: median distance to the true surface < 3 mm."""
    scan_module = pytest.importorskip("legmocap.simulate.scan")
    from scipy.spatial import cKDTree

    from legmocap.simulate.body import build_body
    from legmocap.simulate.effects import effects_preset
    from legmocap.simulate.simulator import TrialSimulator, simulated_sensor

    body = build_body("medium")
    effects = dataclasses.replace(effects_preset("clean"), dropped_frames=False)
    poses = scan_module.scan_camera_path(body, n_frames=12, sweep_deg=55.0)
    frames = [
        TrialSimulator(body, "still", fps=30.0, duration_s=1.0, effects=effects, seed=500 + i,
                       T_body_camera=T).render(0)
        for i, T in enumerate(poses)
    ]  # fmt: skip
    fused = fuse_depth_frames(frames, simulated_sensor().intrinsics, ModelConfig())
    assert fused.n_frames_skipped == 0
    truth = scan_module.simulate_scan(body, effects_preset("ideal"), seed=0)
    in_body = fused.points_m @ poses[0][:3, :3].T + poses[0][:3, 3]
    d, _ = cKDTree(truth.points_m).query(in_body)
    assert np.median(d) < 0.003, np.median(d)
    assert np.mean(d < 0.02) > 0.97  # floor, walls and background are cut
    T_true = np.linalg.inv(poses[0]) @ poses
    err = np.linalg.norm(fused.T_world_camera[:, :3, 3] - T_true[:, :3, 3], axis=1)
    assert err.max() < 0.02, err


def test_the_sensor_depth_offset_is_corrected_before_fusion():
    """Readings 15 mm too far (a Kinect v2's offset) fuse 15 mm off the surface unless
    ``depth_offset_m`` (``legmocap calibrate-depth``) takes the offset out first."""
    mesh = subject_mesh()
    frames, poses = render_orbit(mesh)
    biased = [np.where(f > 0, f + 15, 0).astype(np.uint16) for f in frames]
    cfg = dataclasses.replace(ModelConfig(), scan_voxel_size_m=0.005, scan_truncation_m=0.02)
    for offset_m, lo, hi in ((0.015, 0.0, 0.003), (0.0, 0.006, 1.0)):
        scan = fuse_depth_frames(biased, CAMERA, cfg, depth_offset_m=offset_m)
        world = scan.points_m @ poses[0][:3, :3].T + poses[0][:3, 3]
        assert lo <= np.median(surface_distance(mesh, world)) < hi, offset_m
