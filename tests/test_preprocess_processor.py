"""Frame processing on a synthetic scene with known geometry: floor, wall, a floating box."""

from __future__ import annotations

import numpy as np
import pytest

from legmocap.config import PreprocessConfig
from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics
from legmocap.geometry.rotations import rot_x
from legmocap.preprocess.background import background_threshold
from legmocap.preprocess.cloud import ProcessedCloud
from legmocap.preprocess.floor import fit_floor_plane, plane_distance
from legmocap.preprocess.outliers import mean_neighbour_distance, outlier_thresholds
from legmocap.preprocess.processor import FrameProcessor

CAM = CameraIntrinsics(
    width=160, height=128, fx=115.0, fy=115.0, cx=80.5, cy=63.5,
    distortion=KINECT_V2_DEPTH.distortion,
)  # fmt: skip
TILT_DEG = 12.0  # camera pitched down: the floor normal is tilted in the camera frame
HEIGHT_M = 0.9
R = rot_x(np.radians(TILT_DEG))  # world (y down) -> camera
FLOOR = np.append(R @ np.array([0.0, -1.0, 0.0]), HEIGHT_M)  # n.x + d = 0, n up, d > 0
WALL = np.append(R @ np.array([0.0, 0.0, -1.0]), 3.0)
BOX_LO, BOX_HI = np.array([-0.15, 0.2, 1.6]), np.array([0.15, 0.75, 1.9])  # world frame


def _render(with_box: bool, noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    rays = CAM.pixel_rays()
    r = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=-1)  # (H, W, 3), z = 1
    z = np.full(rays.shape[:2], np.inf)
    for plane in (FLOOR, WALL):
        den = r @ plane[:3]
        with np.errstate(divide="ignore"):
            t = -plane[3] / den
        z = np.where((t > 0) & (t < z), t, z)
    if with_box:
        rw = r @ R  # ray directions in the world frame (R^T r)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = BOX_LO / rw, BOX_HI / rw
        tmin = np.minimum(t1, t2).max(axis=-1)
        tmax = np.maximum(t1, t2).min(axis=-1)
        hit = (tmax >= tmin) & (tmin > 0)
        z = np.where(hit & (tmin < z), tmin, z)  # t is the camera z (ray z component 1)
    z = z + np.random.default_rng(seed).normal(0, noise_m, z.shape)
    d = np.where(np.isfinite(z) & (z < 8), np.round(z * 1000), 0)
    return d.astype(np.uint16)


def _box_mask() -> np.ndarray:
    return _render(True) < _render(False) - 5


def _config(**kw) -> PreprocessConfig:
    base = dict(outlier_removal=False, estimate_normals=False, voxel_size_m=1e-4)
    base.update(kw)
    return PreprocessConfig(**base)


def test_background_subtraction_keeps_exactly_the_box() -> None:
    background = np.stack([_render(False, 0.0015, s) for s in range(5)])
    fp = FrameProcessor(CAM, background, _config())
    cloud = fp.process(_render(True), 1.5)
    assert isinstance(cloud, ProcessedCloud)
    assert np.array_equal(cloud.foreground, _box_mask())
    assert cloud.n_points == _box_mask().sum() and cloud.normals is None
    assert cloud.time_s == 1.5 and cloud.depth_m.dtype == np.float32
    # every point lies on the box (world frame), within the depth quantisation
    world = cloud.points_m @ R
    inside = np.all((world > BOX_LO - 0.002) & (world < BOX_HI + 0.002), axis=1)
    assert inside.all()


def test_floor_plane_recovered_and_removed() -> None:
    background = np.stack([_render(False, 0.0015, s) for s in range(5)])
    fp = FrameProcessor(CAM, background, _config())
    plane = fp.floor_plane
    angle = np.degrees(np.arccos(np.clip(plane[:3] @ FLOOR[:3], -1, 1)))
    assert angle < 0.5
    assert abs(plane[3] - HEIGHT_M) < 0.005
    # without a background, points near the floor go because of the floor margin only
    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    pts[0] -= FLOOR[:3] * (plane_distance(pts[:1], FLOOR)[0] - 0.005)  # 5 mm above the floor
    pts[1] -= FLOOR[:3] * (plane_distance(pts[1:], FLOOR)[0] - 0.05)  # 5 cm above
    d = plane_distance(pts, plane)
    assert d[0] < 0.01 < d[1]


def test_floor_removed_from_frames_with_no_background_box() -> None:
    # points of the box within floor_margin_m (here 20 cm) of the floor go
    background = np.stack([_render(False, 0.0, 0)])
    fp = FrameProcessor(CAM, background, _config(floor_margin_m=0.2))
    cloud = fp.process(_render(True), 0.0)
    world = cloud.points_m @ R
    height = HEIGHT_M - world[:, 1]
    assert height.min() > 0.2 - 0.002
    assert cloud.foreground.sum() < _box_mask().sum()


def test_floor_fit_rejects_walls_and_returns_none_without_floor() -> None:
    rng = np.random.default_rng(1)
    wall = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(-1, 1, 3000), np.full(3000, 3)])
    assert fit_floor_plane(wall) is None


def test_no_background_keeps_every_valid_pixel_in_range() -> None:
    fp = FrameProcessor(CAM, None, _config(max_depth_m=2.5))
    depth = _render(True)
    cloud = fp.process(depth, 0.0)
    z = depth / 1000.0
    assert np.array_equal(cloud.foreground, (depth > 0) & (z >= 0.5) & (z <= 2.5))
    assert np.isnan(fp.floor_plane).all()


def test_background_holes() -> None:
    b = np.full((1, 20, 20), 2000, np.uint16)
    b[0, 5, 5] = 0  # a thin hole: takes its neighbours' threshold
    b[0, 12:20, 12:20] = 0  # a large hole: far
    b[0, 4, 6] = 1500  # a nearer neighbour of the thin hole wins (conservative)
    thr = background_threshold(b, (20, 20), 1000.0, 0.01, fill_radius_px=2)
    assert thr[5, 5] == pytest.approx(1.49)
    assert thr[0, 0] == pytest.approx(1.99)
    assert np.isinf(thr[18, 18])
    assert np.isfinite(thr[12, 12])  # hole edge: neighbours within 2 px say otherwise
    assert np.isinf(background_threshold(None, (3, 4), 1000.0, 0.01)).all()
    # the smallest valid reading of several frames, zeros ignored
    b2 = np.stack([np.full((2, 2), 2000), np.full((2, 2), 1990), np.zeros((2, 2))]).astype(
        np.uint16
    )
    assert background_threshold(b2, (2, 2), 1000.0, 0.01) == pytest.approx(1.98)


def test_full_pipeline_normals_face_camera_and_voxels_reduce() -> None:
    background = np.stack([_render(False, 0.0015, s) for s in range(3)])
    cfg = PreprocessConfig(voxel_size_m=0.01, estimate_normals=True)
    fp = FrameProcessor(CAM, background, cfg)
    cloud = fp.process(_render(True, 0.0015, 7), 0.0)
    assert 0 < cloud.n_points < _box_mask().sum()
    n = cloud.normals
    assert n is not None and n.shape == cloud.points_m.shape
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", n, cloud.points_m) <= 1e-9)
    # the box's front face: normal = -world z, i.e. R @ [0, 0, -1]
    world = cloud.points_m @ R
    front = (np.abs(world[:, 2] - BOX_LO[2]) < 0.004) & (np.abs(world[:, 0]) < 0.1)
    front &= (world[:, 1] > 0.3) & (world[:, 1] < 0.65)
    ang = np.degrees(np.arccos(np.clip(n[front] @ (R @ [0, 0, -1.0]), -1, 1)))
    assert front.sum() > 20 and np.median(ang) < 3.0


def test_wrong_shapes_are_errors() -> None:
    from legmocap.errors import FormatError

    with pytest.raises(FormatError):
        FrameProcessor(CAM, np.zeros((2, 10, 10), np.uint16), _config())
    fp = FrameProcessor(CAM, None, _config())
    with pytest.raises(FormatError):
        fp.process(np.zeros((10, 10), np.uint16), 0.0)
    empty = fp.process(np.zeros((CAM.height, CAM.width), np.uint16), 0.0)
    assert empty.is_empty and empty.points_m.shape == (0, 3)


def test_normals_off_by_default_the_tracker_does_not_read_them() -> None:
    assert PreprocessConfig().estimate_normals is False
    cloud = FrameProcessor(CAM, None, PreprocessConfig()).process(_render(True), 0.0)
    assert cloud.normals is None and cloud.n_points > 0


def _reference_process(fp: FrameProcessor, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The processing written plainly with numpy and the k-d tree definition of the outlier
    removal: (points after the voxel grid, foreground)."""
    c = fp.config
    flat = depth.astype(np.float32).ravel() * np.float32(1.0 / CAM.depth_scale)
    keep = (flat >= c.min_depth_m) & (flat <= c.max_depth_m) & (flat > 0)
    idx = np.flatnonzero(keep & (flat < fp._threshold))
    z = flat[idx].astype(float)
    pts = np.column_stack([fp._rx[idx] * z, fp._ry[idx] * z, z])
    sel = plane_distance(pts, fp.floor_plane) > c.floor_margin_m
    idx, pts = idx[sel], pts[sel]
    tau = outlier_thresholds(pts, c.outlier_mean_distance_m, c.outlier_mean_distance_px, CAM.fx)
    sel = mean_neighbour_distance(pts, c.outlier_neighbours) <= tau
    idx, pts = idx[sel], pts[sel]
    vox = np.floor(pts / c.voxel_size_m).astype(np.int64)
    _, first, inverse = np.unique(vox, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))  # voxels in the order of first points
    ids = rank[inverse.ravel()]
    sums = np.zeros((len(first), 3))
    np.add.at(sums, ids, pts)  # in point order, as the voxel grid sums
    counts = np.bincount(ids, minlength=len(first)).astype(float)
    foreground = np.zeros(flat.shape, bool)
    foreground[idx] = True
    return sums / counts[:, None], foreground.reshape(depth.shape)


def test_processing_equals_the_plain_numpy_definition() -> None:
    background = np.stack([_render(False, 0.0015, s) for s in range(3)])
    cfg = PreprocessConfig(outlier_neighbours=40, outlier_mean_distance_px=3.0)
    fp = FrameProcessor(CAM, background, cfg)
    depth = _render(True, 0.002, 11)
    rng = np.random.default_rng(4)  # flying pixels: outliers in front of the box
    v, u = rng.integers(30, 100, 60), rng.integers(40, 120, 60)
    depth[v, u] = rng.integers(600, 1500, 60)
    cloud = fp.process(depth, 0.0)
    ref_points, ref_foreground = _reference_process(fp, depth)
    assert np.array_equal(cloud.foreground, ref_foreground)
    assert 0 < ref_foreground.sum() < _box_mask().sum() + 60  # some flying pixels removed
    assert np.array_equal(cloud.points_m, ref_points)
    assert np.array_equal(cloud.depth_m, depth.astype(np.float32) * np.float32(1.0 / 1000.0))
