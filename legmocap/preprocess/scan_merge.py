"""Merge partial scans of a standing subject by their shared landmarks, refined by ICP.

The thesis needed three partial scans (knee to navel, floor to knee, the raised foot). Each
scan after the first is moved into the first scan's frame by the least-squares rigid fit
of the landmarks it shares with the scans merged so far (Kabsch; at least three), then
refined by point-to-plane ICP (Open3D) against them. Landmarks keep the position of the
scan that first gave them; later scans add the ones not yet known.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from legmocap.config import ModelConfig
from legmocap.errors import ModelBuildError
from legmocap.geometry.rotations import kabsch, transform_points

__all__ = ["PartialScan", "MergedScan", "merge_scans"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PartialScan:
    """One partial scan: points (n, 3), normals (n, 3) or None, landmarks name -> (3,)."""

    points_m: np.ndarray
    normals: np.ndarray | None
    landmarks: dict[str, np.ndarray]
    name: str = ""


@dataclass(frozen=True)
class MergedScan:
    """Merged points (n, 3) and normals (n, 3) or None, in the first scan's frame.

    landmarks : name -> (3,); T_first_scan : (k, 4, 4) the transform of each input scan;
    landmark_rms_m : (k,) RMS residual of the shared landmarks after the final transform
    (0 for the first scan).
    """

    points_m: np.ndarray
    normals: np.ndarray | None
    landmarks: dict[str, np.ndarray]
    T_first_scan: np.ndarray
    landmark_rms_m: np.ndarray


def _icp(
    source: np.ndarray,
    target: np.ndarray,
    target_normals: np.ndarray | None,
    init: np.ndarray,
    max_distance_m: float,
    iterations: int,
) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
    if target_normals is None:
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(3 * max_distance_m, 30))
    else:
        tgt.normals = o3d.utility.Vector3dVector(target_normals)
    result = reg.registration_icp(
        src,
        tgt,
        max_distance_m,
        init,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=iterations),
    )
    if result.fitness < 0.05:  # too little overlap: keep the landmark fit
        log.info("ICP found too little overlap (fitness %.3f); landmark fit kept", result.fitness)
        return init
    return np.asarray(result.transformation).copy()


def merge_scans(scans: list[PartialScan], config: ModelConfig) -> MergedScan:
    """Merge partial scans into the first one's frame (see module docstring).

    Raises ModelBuildError naming the scan when it shares fewer than three landmarks with
    the scans before it or their fit is worse than ``config.merge_max_landmark_rms_m``.
    """
    if not scans:
        raise ModelBuildError("no scan given")
    first = scans[0]
    points = [np.asarray(first.points_m, float)]
    with_normals = all(s.normals is not None for s in scans)
    normals = [np.asarray(first.normals, float)] if with_normals else []
    landmarks = {k: np.asarray(v, float) for k, v in first.landmarks.items()}
    transforms = [np.eye(4)]
    rms = [0.0]
    for i, scan in enumerate(scans[1:], start=1):
        label = scan.name or f"scan {i + 1}"
        shared = [n for n in scan.landmarks if n in landmarks]
        if len(shared) < 3:
            raise ModelBuildError(
                f"{label}: shares {len(shared)} landmark(s) with the scans before it "
                f"({', '.join(shared) or 'none'}); at least 3 are needed to merge it"
            )
        src = np.stack([scan.landmarks[n] for n in shared])
        dst = np.stack([landmarks[n] for n in shared])
        centred = src - src.mean(axis=0)
        if np.linalg.svd(centred, compute_uv=False)[1] < 1e-3:
            raise ModelBuildError(
                f"{label}: the shared landmarks {', '.join(shared)} are (nearly) collinear"
            )
        T = kabsch(src, dst)
        fit = float(np.sqrt(np.mean(np.sum((transform_points(T, src) - dst) ** 2, axis=1))))
        if fit > config.merge_max_landmark_rms_m:
            raise ModelBuildError(
                f"{label}: its shared landmarks {', '.join(shared)} fit the scans before it "
                f"with an RMS of {1000 * fit:.1f} mm (limit "
                f"{1000 * config.merge_max_landmark_rms_m:.0f} mm)"
            )
        pts = np.asarray(scan.points_m, float)
        if config.merge_icp_iterations > 0:
            target = np.concatenate(points)
            target_n = np.concatenate(normals) if with_normals else None
            T = _icp(
                pts,
                target,
                target_n,
                T,
                config.merge_icp_max_distance_m,
                config.merge_icp_iterations,
            )
        after = float(np.sqrt(np.mean(np.sum((transform_points(T, src) - dst) ** 2, axis=1))))
        log.info("%s: landmark RMS %.1f mm (fit) -> %.1f mm (ICP)", label, fit * 1e3, after * 1e3)
        points.append(transform_points(T, pts))
        if with_normals:
            normals.append(np.asarray(scan.normals, float) @ T[:3, :3].T)
        for n, x in scan.landmarks.items():
            if n not in landmarks:
                landmarks[n] = transform_points(T, np.asarray(x, float)[None])[0]
        transforms.append(T)
        rms.append(after)
    return MergedScan(
        points_m=np.concatenate(points),
        normals=np.concatenate(normals) if with_normals else None,
        landmarks=landmarks,
        T_first_scan=np.stack(transforms),
        landmark_rms_m=np.array(rms),
    )
