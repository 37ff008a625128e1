"""Scan fusion: a depth recording around a standing subject -> one surface with normals.

The KinectFusion stage of the method (Newcombe et al. 2011), on Open3D:

1. each depth image is undistorted onto the ideal pinhole of its intrinsics and cut at
   ``ModelConfig.scan_max_depth_m``;
2. the first frame fixes the world frame, the floor (the dominant plane whose normal is
   within 45 degrees of the image's up direction: the camera is held upright; walls are
   skipped) and the subject (the sizeable cluster above the floor nearest the optical axis)
   with its vertical axis;
3. every later frame is registered to the model fused so far (frame-to-model): point-to-plane
   ICP with a Tukey kernel, coarse to fine, of the frame's points near the subject against
   the surface extracted from the TSDF volume plus a floor patch around the subject, from a
   constant-velocity prediction of its pose (a wide first stage when there is none);
4. the frame's points of the subject (above the floor by ``scan_floor_margin_m``, within
   ``scan_subject_radius_m`` of its axis) are integrated into a TSDF volume (Curless & Levoy
   1996; Open3D ``VoxelBlockGrid``, voxel ``scan_voxel_size_m``, truncation
   ``scan_truncation_m``);
5. the surface is extracted with outward normals (the TSDF gradient), and what is not the
   subject's connected surface is cut.

The fused surface is in the camera frame of the first frame (the world frame of
``FusedScan.T_world_camera``). No I/O: ``legmocap.pipeline`` reads sessions and writes PLY.

References: Newcombe, R.A., et al. (2011) KinectFusion: real-time dense surface mapping and
tracking. ISMAR, 127-136. Curless, B., Levoy, M. (1996) A volumetric method for building
complex models from range images. SIGGRAPH, 303-312.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from legmocap.config import ModelConfig
from legmocap.errors import ModelBuildError
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import perpendicular

__all__ = ["FusedScan", "undistort_depth", "fuse_depth_frames", "cut_floor_and_background"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FusedScan:
    """The fused surface and what fusion estimated.

    points_m : (n, 3) and normals : (n, 3) outward unit normals, in the first camera frame;
    T_world_camera : (k, 4, 4) estimated pose of every integrated frame (world = first
    camera); fitness : (k,) ICP inlier share of each frame (1 for the first);
    floor_plane : (4,) ``[nx, ny, nz, d]`` with ``n . x + d = 0`` and n pointing up (toward
    the subject), or NaN when no floor was found; n_frames_skipped : frames that failed.
    """

    points_m: np.ndarray
    normals: np.ndarray
    T_world_camera: np.ndarray
    fitness: np.ndarray
    floor_plane: np.ndarray
    n_frames_skipped: int = 0


def undistort_depth(depth: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Depth (H, W) in depth units -> float32 metres on the ideal (undistorted) pinhole.

    Each valid pixel's 3-D point is projected with fx, fy, cx, cy and no distortion; where
    several land on one pixel the nearest wins. Without distortion this only rescales.
    """
    depth = np.asarray(depth)
    if not any(intrinsics.distortion):
        return (depth.astype(np.float32) / np.float32(intrinsics.depth_scale)).astype(np.float32)
    p = intrinsics.depth_to_points(depth)
    u = np.round(intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx).astype(np.int64)
    v = np.round(intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy).astype(np.int64)
    ok = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    out = np.full(intrinsics.height * intrinsics.width, np.inf)
    np.minimum.at(out, v[ok] * intrinsics.width + u[ok], p[ok, 2])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(intrinsics.height, intrinsics.width).astype(np.float32)


def _o3d():
    import open3d as o3d

    return o3d


def _segment_plane(cloud) -> tuple[np.ndarray, list[int]]:
    """RANSAC plane (1 cm threshold), seeded so that fusion is reproducible."""
    o3d = _o3d()
    if hasattr(o3d.utility, "random"):
        o3d.utility.random.seed(0)
    plane, inliers = cloud.segment_plane(0.01, 3, 300)
    return np.asarray(plane, float), list(inliers)


def _find_floor(coarse, min_share: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The floor among the dominant planes of a first-frame cloud (camera frame).

    The camera is held upright, so the floor's normal is within 45 degrees of the image's
    up direction (-y); walls are skipped. Returns (plane (4,) or NaN, inlier mask).
    """
    pts = np.asarray(coarse.points)
    remaining = np.arange(len(pts))
    cloud = coarse
    for _ in range(4):
        if len(remaining) < 100:
            break
        plane, inliers = _segment_plane(cloud)
        if len(inliers) < min_share * len(pts):
            break
        n = plane[:3] / np.linalg.norm(plane[:3])
        plane = plane / np.linalg.norm(plane[:3])
        if abs(n[1]) > np.cos(np.radians(45.0)):
            if plane[1] > 0:  # normal toward the camera's up (-y)
                plane = -plane
            mask = np.zeros(len(pts), bool)
            mask[remaining[inliers]] = True
            return plane, mask
        keep = np.ones(len(remaining), bool)
        keep[inliers] = False
        remaining = remaining[keep]
        cloud = coarse.select_by_index(remaining)
    return np.full(4, np.nan), np.zeros(len(pts), bool)


def _cloud(points_m: np.ndarray, voxel_m: float, normals: np.ndarray | None = None):
    o3d = _o3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, float)))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
        return cloud.voxel_down_sample(voxel_m)
    cloud = cloud.voxel_down_sample(voxel_m)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(3 * voxel_m, 20))
    return cloud


def _register(
    source, target, init: np.ndarray, voxel_m: float, wide: bool = False
) -> tuple[np.ndarray, float]:
    """Point-to-plane ICP, coarse to fine; ``wide`` adds a first stage that captures
    motions of up to about 20 cm (when there is no motion prediction yet)."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    T = init
    fitness = 0.0
    stages = [(6 * voxel_m, 20), (1.5 * voxel_m, 15)]
    if wide:
        stages = [(0.25, 30), (0.08, 20), *stages]
    for distance, iterations in stages:
        result = reg.registration_icp(
            source,
            target,
            distance,
            T,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=distance / 2)),
            reg.ICPConvergenceCriteria(max_iteration=iterations),
        )
        T, fitness = np.asarray(result.transformation).copy(), float(result.fitness)
    return T, fitness


@dataclass(frozen=True)
class _Stage:
    """What the first frame tells: the floor plane and the subject's vertical axis."""

    floor: np.ndarray  # (4,) or NaN
    centre: np.ndarray  # (3,) a point on the subject's axis
    floor_points: np.ndarray  # (k, 3) a floor patch around the subject (registration target)


def _find_stage(points_m: np.ndarray, config: ModelConfig, patch_m: float) -> _Stage:
    o3d = _o3d()
    coarse = _cloud(points_m, 0.01)
    floor = np.full(4, np.nan)
    above = np.ones(len(coarse.points), bool)
    pts = np.asarray(coarse.points)
    if len(pts) > 100:
        floor, _ = _find_floor(coarse)
        if np.all(np.isfinite(floor)):
            above = pts @ floor[:3] + floor[3] > max(config.scan_floor_margin_m, 0.02)
    sub = coarse.select_by_index(np.flatnonzero(above))
    labels = np.asarray(sub.cluster_dbscan(0.03, 3))
    body = np.asarray(sub.points)
    if len(labels) and labels.max() >= 0:
        # the subject is the sizeable cluster nearest the optical axis (the camera looks at it)
        counts = np.bincount(labels[labels >= 0])
        best, best_angle = int(np.argmax(counts)), np.inf
        for k in np.flatnonzero(counts >= 0.05 * counts.sum()):
            c = body[labels == k].mean(axis=0)
            angle = np.arccos(np.clip(c[2] / np.linalg.norm(c), -1.0, 1.0))
            if angle < best_angle:
                best, best_angle = int(k), angle
        body = body[labels == best]
    centre = body.mean(axis=0) if len(body) else pts.mean(axis=0)
    floor_points = np.zeros((0, 3))
    if np.all(np.isfinite(floor)):
        n = floor[:3]
        foot = centre - (centre @ n + floor[3]) * n
        a = perpendicular(n)
        b = np.cross(n, a)
        g = np.arange(-patch_m, patch_m + 1e-9, 0.04)
        u, v = np.meshgrid(g, g)
        keep = np.hypot(u, v) <= patch_m
        floor_points = foot + u[keep][:, None] * a + v[keep][:, None] * b
    del o3d
    return _Stage(floor=floor, centre=centre, floor_points=floor_points)


def _subject_mask(points_world: np.ndarray, stage: _Stage, config: ModelConfig) -> np.ndarray:
    keep = np.ones(len(points_world), bool)
    offset = points_world - stage.centre
    if np.all(np.isfinite(stage.floor)):
        n = stage.floor[:3]
        keep &= points_world @ n + stage.floor[3] > config.scan_floor_margin_m
        offset = offset - np.outer(offset @ n, n)
    keep &= np.linalg.norm(offset, axis=1) < config.scan_subject_radius_m
    return keep


def fuse_depth_frames(
    depth_frames: Iterable[np.ndarray],
    intrinsics: CameraIntrinsics,
    config: ModelConfig,
    *,
    refresh_every: int = 1,
    min_fitness: float = 0.15,
    progress: Callable[[int], None] | None = None,
    depth_offset_m: float = 0.0,
) -> FusedScan:
    """Fuse depth images (each (H, W) in depth units) into one surface (module docstring).

    The first frame fixes the world frame, the floor plane and the subject's vertical axis;
    only the subject (above the floor, within ``scan_subject_radius_m`` of the axis) is
    integrated, while registration also uses a floor patch around the subject.

    refresh_every : frames between re-extractions of the model surface from the volume;
    min_fitness : a frame whose final ICP inlier share is below this is not integrated
    (counted in ``n_frames_skipped``); progress : called with each frame's index;
    depth_offset_m : the sensor's systematic depth error, subtracted from every reading
    (``[preprocess] depth_offset_m``, from ``legmocap calibrate-depth``).
    """
    o3d = _o3d()
    o3c = o3d.core
    vox = config.scan_voxel_size_m
    trunc_voxels = config.scan_truncation_m / vox
    reg_voxel = max(2.5 * vox, 0.008)
    device = o3c.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        ("tsdf", "weight"), (o3c.float32, o3c.float32), (1, 1), vox, 16, 20000, device
    )
    # Open3D projects a voxel to pixel (int(u), int(v)): pixel centres sit at +0.5, while
    # legmocap (OpenCV) centres pixel u on u; shifting the principal point aligns the two
    k_open3d = intrinsics.matrix.copy()
    k_open3d[:2, 2] += 0.5
    K = o3c.Tensor(k_open3d)
    H, W = intrinsics.height, intrinsics.width
    v_idx, u_idx = np.mgrid[0:H, 0:W]
    rays = np.stack(
        [(u_idx - intrinsics.cx) / intrinsics.fx, (v_idx - intrinsics.cy) / intrinsics.fy], -1
    )
    poses, fitness = [], []
    skipped = 0
    T = np.eye(4)
    stage: _Stage | None = None
    model = None
    since_refresh = 0
    lost = False
    for i, depth in enumerate(depth_frames):
        if progress is not None:
            progress(i)
        depth_m = undistort_depth(depth, intrinsics)
        if depth_offset_m:
            depth_m = np.where(depth_m > 0, depth_m - np.float32(depth_offset_m), 0.0)
            depth_m = np.maximum(depth_m, 0.0).astype(np.float32)
        depth_m[depth_m > config.scan_max_depth_m] = 0.0
        valid = depth_m > 0
        if np.count_nonzero(valid) < 500:
            skipped += 1
            continue
        z = depth_m[valid].astype(float)
        cam = np.column_stack([rays[valid] * z[:, None], z])
        if stage is None:
            stage = _find_stage(cam, config, patch_m=1.0)
            source = _cloud(cam, reg_voxel)
            fit = 1.0
        else:
            # register only what can be the subject or the floor around it (walls and
            # furniture are not in the model), as placed by the last pose
            near = _subject_mask(
                cam @ T[:3, :3].T + T[:3, 3],
                stage,
                dataclasses.replace(
                    config,
                    scan_floor_margin_m=-0.05,
                    scan_subject_radius_m=config.scan_subject_radius_m + 0.4,
                ),
            )
            source = _cloud(cam[near] if np.count_nonzero(near) > 500 else cam, reg_voxel)
            # constant-velocity prediction from the last two registered poses
            predicted = len(poses) >= 2 and not lost
            guess = T @ np.linalg.inv(poses[-2]) @ T if predicted else T
            T_new, fit = _register(source, model, guess, reg_voxel, wide=not predicted)
            if fit < min_fitness:
                log.info("frame %d: ICP fitness %.2f, not integrated", i, fit)
                skipped += 1
                lost = True
                continue
            T = T_new
            lost = False
        world = cam @ T[:3, :3].T + T[:3, 3]
        mask = np.zeros_like(valid)
        mask[valid] = _subject_mask(world, stage, config)
        subject_depth = np.where(mask, depth_m, 0.0).astype(np.float32)
        image = o3d.t.geometry.Image(o3c.Tensor(subject_depth))
        extrinsic = o3c.Tensor(np.linalg.inv(T))
        blocks = grid.compute_unique_block_coordinates(
            image, K, extrinsic, 1.0, config.scan_max_depth_m, trunc_voxels
        )
        grid.integrate(blocks, image, K, extrinsic, 1.0, config.scan_max_depth_m, trunc_voxels)
        poses.append(T.copy())
        fitness.append(fit)
        since_refresh += 1
        if model is None or since_refresh >= refresh_every:
            surface = grid.extract_point_cloud(0.5)
            pts = surface.point.positions.numpy().astype(float)
            nrm = (
                surface.point.normals.numpy().astype(float) if "normals" in surface.point else None
            )
            model = _cloud(pts, reg_voxel, nrm)
            if len(stage.floor_points):
                up = np.tile(stage.floor[:3], (len(stage.floor_points), 1))
                model = model + _cloud(stage.floor_points, 0.04, up)
            since_refresh = 0
        else:
            moved = o3d.geometry.PointCloud(source).transform(T)
            model = (model + moved).voxel_down_sample(reg_voxel)
    if not poses:
        raise ModelBuildError("no depth frame could be fused (all empty or unregistrable)")
    surface = grid.extract_point_cloud(1.5 if len(poses) > 3 else 0.5)
    points = surface.point.positions.numpy().astype(float)
    normals = surface.point.normals.numpy().astype(float) if "normals" in surface.point else None
    if len(points) == 0:
        raise ModelBuildError("the fused volume holds no surface")
    points, normals, _ = cut_floor_and_background(points, normals, config, floor=stage.floor)
    return FusedScan(
        points_m=points,
        normals=normals,
        T_world_camera=np.stack(poses),
        fitness=np.array(fitness),
        floor_plane=stage.floor,
        n_frames_skipped=skipped,
    )


def cut_floor_and_background(
    points_m: np.ndarray,
    normals: np.ndarray | None,
    config: ModelConfig,
    floor: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut the floor and everything but the subject; estimate normals when missing.

    floor : a known floor plane (4,), or None to find it (RANSAC, the dominant plane).
    Returns (points (m, 3), outward normals (m, 3), floor plane (4,) or NaN).
    """
    o3d = _o3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_m))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(normals)
    else:
        cloud.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(4 * config.scan_voxel_size_m, 20)
        )
    coarse = cloud.voxel_down_sample(0.01)
    keep = np.ones(len(points_m), bool)
    p = np.asarray(points_m)
    if floor is not None and np.all(np.isfinite(floor)):
        keep &= p @ floor[:3] + floor[3] > config.scan_floor_margin_m
    elif len(coarse.points) > 100:
        floor = np.full(4, np.nan)
        plane, inliers = _segment_plane(coarse)
        plane = np.asarray(plane, float)
        share = len(inliers) / len(coarse.points)
        if share > 0.1:
            # the subject stands on the floor: orient its normal toward most points
            side = np.asarray(coarse.points) @ plane[:3] + plane[3]
            if np.median(side) < 0:
                plane = -plane
            floor = plane
            keep &= p @ plane[:3] + plane[3] > config.scan_floor_margin_m
    floor = np.full(4, np.nan) if floor is None else np.asarray(floor, float)
    # the subject: largest cluster of what remains (coarse grid), then a radius around it
    sub = cloud.select_by_index(np.flatnonzero(keep))
    coarse = sub.voxel_down_sample(0.01)
    labels = np.asarray(coarse.cluster_dbscan(0.03, 3))
    if len(labels) and labels.max() >= 0:
        big = np.argmax(np.bincount(labels[labels >= 0]))
        body = np.asarray(coarse.points)[labels == big]
        from scipy.spatial import cKDTree

        d, _ = cKDTree(body).query(p)
        keep &= d < 0.02
        centre = body.mean(axis=0)
        up = floor[:3] if np.all(np.isfinite(floor)) else None
        offset = p - centre
        if up is not None:
            offset = offset - np.outer(offset @ up, up)
        keep &= np.linalg.norm(offset, axis=1) < config.scan_subject_radius_m
    pts = p[keep]
    nrm = np.asarray(cloud.normals)[keep]
    if len(pts) == 0:
        raise ModelBuildError(
            "nothing is left of the fused scan after cutting floor and background"
        )
    return pts, nrm, floor
