"""The static scan of the standing subject, as a fused (KinectFusion-like) scan looks.

The outer surface of the standing body (arms folded) is sampled uniformly (every part's
points inside another closed part are removed, as a fused surface has no interior), the
floor region (below 1 cm) is cut away, the surface is smoothed like TSDF fusion smooths it
(``scan_fusion_smoothing``: a Gaussian of ``scan_smoothing_m`` along the normals, which
fills creases a little), residual noise of 0.5 mm is added and the cloud is thinned on a
2.5 mm voxel grid. With ``scan_tissue_mismatch`` the scan's soft tissue differs from the
trials' (thigh +``scan_tissue_m``, shank -0.5 ``scan_tissue_m``: the subject standing
relaxed for the scan). Landmarks are the anatomical points; the placed ones carry a
palpation error (``landmark_sigma_m`` per tangent direction, then projected back onto the
scan surface).

Scan recordings (``scan_camera_path``): a depth camera moved around the standing subject,
for the TSDF fusion of ``legmocap scan``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from legmocap.formats.sim_truth import ScanTruth
from legmocap.geometry.rotations import make_transform, unit
from legmocap.simulate.body import BONES, SEGMENT_IDS, Body
from legmocap.simulate.effects import SimEffects
from legmocap.simulate.rig import PoseTrack, bone_poses, skin_vertices
from legmocap.simulate.tissue import displaced_rest

__all__ = ["SimulatedScan", "simulate_scan", "scan_camera_path", "standing_track"]


@dataclass(frozen=True)
class SimulatedScan:
    """points_m (n, 3), normals (n, 3) outward, in the body frame (= scan frame);
    truth: per-point segment ids and landmarks; placed_landmarks: what the .pp holds."""

    points_m: np.ndarray
    normals: np.ndarray
    truth: ScanTruth

    @property
    def placed_landmarks(self) -> dict[str, np.ndarray]:
        return self.truth.placed_landmarks_m


def standing_track(body: Body, arms: str = "folded") -> PoseTrack:
    """The rest pose (one frame) with the arms folded over the chest."""
    from legmocap.simulate.motions import _arms

    z = np.zeros((1, 3))
    return PoseTrack(
        z, z.copy(), body.rest_angles_rad[None].copy(), np.zeros((1, 4)),
        _arms(arms, np.zeros(1), np.zeros(1)),
    )  # fmt: skip


def _posed_parts(body: Body, effects: SimEffects) -> np.ndarray:
    coeffs = {}
    if effects.scan_tissue_mismatch:
        coeffs = {
            "radial_thigh": effects.scan_tissue_m,
            "radial_shank": -0.5 * effects.scan_tissue_m,
        }
    rest = displaced_rest(body, coeffs)
    poses = bone_poses(body, standing_track(body))[0]
    return skin_vertices(body, poses, rest)


def simulate_scan(
    body: Body,
    effects: SimEffects,
    *,
    seed: int = 0,
    spacing_m: float = 0.0025,
    top_above_navel_m: float = 0.10,
) -> SimulatedScan:
    """The fused scan of the standing subject with its truth (see module docstring)."""
    rng = np.random.default_rng([seed, 11])
    v = _posed_parts(body, effects)
    tri = body.triangles
    top = body.navel_height_m + top_above_navel_m
    pts_all, nrm_all, seg_all = [], [], []
    part_scenes = []
    for k in range(len(body.part_names)):
        sel = body.part[tri[:, 0]] == k
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(v.astype(np.float32), tri[sel].astype(np.uint32))
        part_scenes.append(scene)
    for k in range(len(body.part_names)):
        sel = body.part[tri[:, 0]] == k
        if v[np.unique(tri[sel])][:, 1].min() > top:
            continue
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(tri[sel])
        )
        mesh.remove_unreferenced_vertices()
        mesh.compute_vertex_normals()
        n_pts = int(mesh.get_surface_area() / spacing_m**2 * 1.6)
        o3d.utility.random.seed(int(rng.integers(0, 2**31)))
        pc = mesh.sample_points_uniformly(
            number_of_points=max(n_pts, 100), use_triangle_normal=True
        )
        p = np.asarray(pc.points)
        n = np.asarray(pc.normals)
        keep = (p[:, 1] > 0.01) & (p[:, 1] < top)
        q = o3d.core.Tensor((p + 0.0005 * n).astype(np.float32))
        for j, scene in enumerate(part_scenes):
            if j != k:
                keep &= scene.compute_occupancy(q).numpy() == 0
        pts_all.append(p[keep])
        nrm_all.append(n[keep])
    p = np.concatenate(pts_all)
    n = np.concatenate(nrm_all)
    if effects.scan_fusion_smoothing:
        p = _smooth_along_normals(p, n, effects.scan_smoothing_m)
    p = p + n * rng.normal(0.0, 0.0005, size=(len(p), 1))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.normals = o3d.utility.Vector3dVector(n)
    pc = pc.voxel_down_sample(spacing_m)
    p, n = np.asarray(pc.points), unit(np.asarray(pc.normals))
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(v).query(p)
    seg = body.segment_id[nearest]
    del seg_all
    truth_lm = {k: val.copy() for k, val in body.landmarks_m.items()}
    placed = _place_landmarks(truth_lm, v, tri, effects, rng)
    truth = ScanTruth(
        segment_ids=seg.astype(np.int8),
        segment_names=tuple(SEGMENT_IDS),
        landmarks_m=truth_lm,
        placed_landmarks_m=placed,
        joint_centres_m=body.joint_centres_m,
        T_scan_body=np.eye(4),
        meta={
            "body": body.size.name,
            "seed": seed,
            "effects": effects.to_dict(),
            "frame": "body (lab): X forward, Y up, Z right, origin on the floor",
            "bones": list(BONES),
        },
        surface_vertices_m=v,
        surface_triangles=tri,
    )
    return SimulatedScan(p, n, truth)


def _smooth_along_normals(p: np.ndarray, n: np.ndarray, sigma_m: float) -> np.ndarray:
    """Move each point along its normal to the Gaussian-weighted mean of its neighbours."""
    from scipy.spatial import cKDTree

    tree = cKDTree(p)
    dm = tree.sparse_distance_matrix(tree, 2.0 * sigma_m, output_type="coo_matrix")
    w = np.exp(-0.5 * (dm.data / sigma_m) ** 2)
    import scipy.sparse as sp

    wm = sp.coo_matrix((w, (dm.row, dm.col)), shape=(len(p), len(p))).tocsr()
    wm = wm + sp.identity(len(p), format="csr")
    mean = (wm @ p) / np.asarray(wm.sum(axis=1))
    return p + n * np.sum((mean - p) * n, axis=1, keepdims=True)


def _place_landmarks(
    truth: dict[str, np.ndarray],
    v: np.ndarray,
    tri: np.ndarray,
    effects: SimEffects,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    if not effects.landmark_error:
        return {k: p.copy() for k, p in truth.items()}
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(v.astype(np.float32), tri.astype(np.uint32))
    out = {}
    for name, p in truth.items():
        closest = scene.compute_closest_points(o3d.core.Tensor(p[None].astype(np.float32)))
        nrm = closest["primitive_normals"].numpy()[0].astype(float)
        a = unit(np.cross(nrm, [0.0, 1.0, 0.0]) + 1e-9)
        b = np.cross(nrm, a)
        moved = p + effects.landmark_sigma_m * (
            rng.standard_normal() * a + rng.standard_normal() * b
        )
        back = scene.compute_closest_points(o3d.core.Tensor(moved[None].astype(np.float32)))
        out[name] = back["points"].numpy()[0].astype(float)
    return out


def scan_camera_path(
    body: Body, n_frames: int = 60, radius_m: float = 1.1, sweep_deg: float = 300.0
) -> np.ndarray:
    """``T_body_camera`` (n, 4, 4): a camera circling the standing subject at hip height,
    looking at the mid-thigh, starting on the subject's right."""
    centre = np.array([0.0, 0.55 * body.T_body_bone[1, 1, 3], 0.0])
    out = []
    for a in np.radians(np.linspace(0.0, sweep_deg, n_frames)):
        eye = np.array(
            [np.sin(a) * radius_m, 1.05 * body.T_body_bone[1, 1, 3], np.cos(a) * radius_m]
        )
        z = unit(centre - eye)
        x = unit(np.cross([0.0, -1.0, 0.0], z))
        y = np.cross(z, x)
        out.append(make_transform(np.column_stack([x, y, z]), eye))
    return np.stack(out)
