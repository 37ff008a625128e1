"""Build a model file from one or several scans and their landmark files.

``build_model_file`` reads the scans (PLY) and landmarks (.pp / CSV), checks each landmark
file against its scan, merges partial scans (``legmocap.preprocess.scan_merge``), builds the
articulated model (``legmocap.models.build``) and writes it with its provenance
(``legmocap.formats.model_file``). Errors name the file they concern; nothing is written
unless the whole build succeeds.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from legmocap.config import Config, ModelConfig
from legmocap.errors import FormatError, ModelBuildError
from legmocap.formats.hashing import file_sha256
from legmocap.formats.landmarks import read_landmarks
from legmocap.formats.model_file import write_model
from legmocap.formats.ply import Scan, read_scan
from legmocap.kinematics.landmarks import LANDMARKS
from legmocap.models.articulated import ArticulatedModel
from legmocap.models.build import build_model
from legmocap.models.checks import (
    check_landmark_names,
    check_landmarks,
    check_landmarks_on_surface,
)
from legmocap.preprocess.scan_merge import PartialScan, merge_scans

__all__ = ["build_model_file", "build_model_from_files", "fuse_scan_file", "sha256_file"]

log = logging.getLogger(__name__)


sha256_file = file_sha256


def _scan_points(scan: Scan, voxel_size_m: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and normals of a scan. A mesh whose vertices are sparser than the model's
    voxel grid is sampled uniformly on its triangles (about one point per voxel face, with
    the triangles' normals); a mesh without normals gets area-weighted vertex normals."""
    if not scan.is_mesh:
        return scan.points_m, scan.normals
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(scan.points_m), o3d.utility.Vector3iVector(scan.triangles)
    )
    area = mesh.get_surface_area()
    wanted = int(min(area / voxel_size_m**2, 3_000_000))
    if wanted > 2 * len(scan.points_m):
        o3d.utility.random.seed(0)
        mesh.compute_triangle_normals()
        cloud = mesh.sample_points_uniformly(number_of_points=wanted, use_triangle_normal=True)
        return np.asarray(cloud.points).copy(), np.asarray(cloud.normals).copy()
    if scan.normals is not None:
        return scan.points_m, scan.normals
    mesh.compute_vertex_normals()
    normals = np.asarray(mesh.vertex_normals).copy()
    return scan.points_m, normals if np.all(np.isfinite(normals)) else None


def _model_config(config: Config | ModelConfig | None) -> ModelConfig:
    if config is None:
        return ModelConfig()
    return config.model if isinstance(config, Config) else config


def build_model_from_files(
    scan_paths: Sequence[str | Path],
    landmark_paths: Sequence[str | Path],
    config: Config | ModelConfig | None = None,
    *,
    subject_id: str = "",
    navel_height: float | None = None,
) -> ArticulatedModel:
    """The articulated model of the scans (not written); see :func:`build_model_file`."""
    cfg = _model_config(config)
    scan_paths = [Path(p) for p in scan_paths]
    landmark_paths = [Path(p) for p in landmark_paths]
    if not scan_paths:
        raise ModelBuildError("no scan given")
    if len(landmark_paths) != len(scan_paths):
        raise ModelBuildError(
            f"{len(scan_paths)} scan(s) need {len(scan_paths)} landmark file(s), one per scan "
            f"in the same order, got {len(landmark_paths)}"
        )
    several = len(scan_paths) > 1
    partial = []
    for scan_path, lm_path in zip(scan_paths, landmark_paths, strict=True):
        scan = read_scan(scan_path)
        if len(scan.points_m) == 0:
            raise FormatError(f"{scan_path}: the scan has no points")
        lm = read_landmarks(lm_path, required=() if several else LANDMARKS)
        points, normals = _scan_points(scan, cfg.voxel_size_m)
        if several:
            try:
                check_landmarks_on_surface(lm, points, cfg)
            except ModelBuildError as exc:
                raise ModelBuildError(f"{lm_path}: {exc} of {scan_path.name}") from None
        partial.append(PartialScan(points, normals, lm, name=str(scan_path)))

    if several:
        merged = merge_scans(partial, cfg)
        points, normals, landmarks = merged.points_m, merged.normals, merged.landmarks
        merge_info = {
            "T_first_scan": merged.T_first_scan.tolist(),
            "landmark_rms_m": merged.landmark_rms_m.tolist(),
        }
        where = ", ".join(str(p) for p in landmark_paths)
    else:
        points, normals, landmarks = partial[0].points_m, partial[0].normals, partial[0].landmarks
        merge_info = None
        where = str(landmark_paths[0])

    fewest = cfg.min_segment_points * 4
    if len(points) < fewest:
        raise ModelBuildError(
            f"{', '.join(str(p) for p in scan_paths)}: the scan has only {len(points)} points "
            f"(a model needs at least {fewest})"
        )
    try:
        check_landmark_names(landmarks)
        check_landmarks(landmarks, points, cfg)
    except ModelBuildError as exc:
        raise ModelBuildError(f"{where}: {exc}") from None
    try:
        model = build_model(points, normals, landmarks, cfg, navel_height, subject_id=subject_id)
    except ModelBuildError as exc:
        raise ModelBuildError(f"{', '.join(str(p) for p in scan_paths)}: {exc}") from None

    inputs = [
        {"role": role, "path": str(p.resolve()), "sha256": sha256_file(p)}
        for sp, lp in zip(scan_paths, landmark_paths, strict=True)
        for role, p in (("scan", sp), ("landmarks", lp))
    ]
    provenance = {**model.provenance, "inputs": inputs}
    if merge_info is not None:
        provenance["merge"] = merge_info
    if navel_height is not None:
        provenance["navel_height_m"] = float(navel_height)
    return dataclasses.replace(model, provenance=provenance)


def build_model_file(
    scan_paths: Sequence[str | Path] | str | Path,
    landmark_paths: Sequence[str | Path] | str | Path,
    out_path: str | Path,
    config: Config | ModelConfig | None = None,
    *,
    subject_id: str = "",
    navel_height: float | None = None,
) -> Path:
    """Build the model of the scans and write it to ``out_path`` (atomically).

    Parameters
    ----------
    scan_paths : one PLY scan, or several partial scans (merged by shared landmarks).
    landmark_paths : one landmark file (.pp or CSV) per scan, in the same order.
    out_path : the model ``.h5`` file.
    config : the resolved configuration (its ``[model]`` table is used).
    subject_id : stored in the model.
    navel_height : pelvis cut height above mid-ASIS (m) when no NAVEL landmark is given.

    Returns
    -------
    Path
        ``out_path``.
    """
    if isinstance(scan_paths, str | Path):
        scan_paths = [scan_paths]
    if isinstance(landmark_paths, str | Path):
        landmark_paths = [landmark_paths]
    out_path = Path(out_path)
    if not out_path.parent.exists():
        raise FormatError(f"{out_path.parent}: output folder does not exist")
    model = build_model_from_files(
        scan_paths, landmark_paths, config, subject_id=subject_id, navel_height=navel_height
    )
    full = config if isinstance(config, Config) else None
    write_model(out_path, model, full if full is not None else _model_config(config))
    log.info("wrote %s", out_path)
    return out_path


def fuse_scan_file(
    session_path: str | Path,
    recording: str | None,
    out_path: str | Path,
    config: Config | ModelConfig | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Fuse a scan recording of a session into a PLY with normals (atomically).

    Parameters
    ----------
    session_path : the session ``.h5``.
    recording : the recording's name; None picks the session's only ``kind="scan"`` one.
    out_path : the ``.ply`` written (points and outward normals, metres, in the camera frame
        of the recording's first fused frame).
    config : its ``[model]`` table holds the fusion settings (``scan_*``).
    progress : called with (frames done, frames in total).

    Returns
    -------
    Path
        ``out_path``.
    """
    from legmocap.formats.ply import write_ply
    from legmocap.formats.session import open_session
    from legmocap.preprocess.fusion import fuse_depth_frames

    cfg = _model_config(config)
    out_path = Path(out_path)
    if not out_path.parent.exists():
        raise FormatError(f"{out_path.parent}: output folder does not exist")
    with open_session(session_path) as session:
        scans = session.scans
        if recording is None:
            if len(scans) != 1:
                names = ", ".join(scans) or "none"
                raise FormatError(
                    f"{session_path}: give --trial: the session has {len(scans)} scan "
                    f"recordings ({names})"
                )
            recording = next(iter(scans))
        if recording not in session.recordings:
            known = ", ".join(session.recordings) or "none"
            raise FormatError(f"{session_path}: no recording {recording!r} (it has: {known})")
        rec = session.recordings[recording]
        if rec.kind == "background":
            raise FormatError(f"{session_path}: {recording!r} is the background recording")
        if rec.n_frames == 0:
            raise FormatError(f"{session_path}: recording {recording!r} has no frames")
        total = rec.n_frames

        def frames():
            for i in range(total):
                yield rec.depth(i)
                if progress is not None:
                    progress(i + 1, total)

        try:
            offset = config.preprocess.depth_offset_m if isinstance(config, Config) else 0.0
            fused = fuse_depth_frames(frames(), session.intrinsics, cfg, depth_offset_m=offset)
        except ModelBuildError as exc:
            raise ModelBuildError(f"{session_path}: recording {recording!r}: {exc}") from None
    log.info(
        "fused %d frames (%d skipped) into %d points",
        len(fused.T_world_camera),
        fused.n_frames_skipped,
        len(fused.points_m),
    )
    write_ply(out_path, fused.points_m, fused.normals)
    return out_path
