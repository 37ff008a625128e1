"""Depth rendering with Open3D's ray casting: the posed body, a floor and a wall.

Set-up (``default_camera_pose``): the sensor stands about 1.5 m to the subject's right, at
about knee-to-hip height, looking at the right leg horizontally (tilted a few degrees down),
so the camera's z axis points toward the subject's left (-Z of the body frame), its y axis
down and its x axis forward: **the subject faces the image's +x direction** (to the right of
the image). The floor is the plane y = 0 of the body frame; a wall stands 1.2 m behind the
subject's left side (about 2.8 m from the sensor), parallel to the image plane.

Each pixel's ray goes through the distorted pixel centre (``CameraIntrinsics.pixel_rays``),
and the image stores z (not the ray length), as the Kinect v2 decoder does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import invert_transform, make_transform, rot_x, transform_points

__all__ = [
    "FLOOR_LABEL",
    "WALL_LABEL",
    "NO_HIT",
    "Room",
    "RenderResult",
    "default_camera_pose",
    "Renderer",
]

_BASE_RAYS: list = []  # (pixel_rays array, its (H, W, 3) directions), cached
FLOOR_LABEL = 5
WALL_LABEL = 6
NO_HIT = -1


@dataclass(frozen=True)
class Room:
    """Floor (y = 0) and one wall (z = wall_z_m) of the body frame, half-extent in metres."""

    wall_z_m: float = -1.2
    extent_m: float = 6.0
    wall: bool = True

    def meshes(self) -> list[tuple[np.ndarray, np.ndarray, int]]:
        e = self.extent_m
        floor = np.array([[-e, 0, -e], [e, 0, -e], [e, 0, e], [-e, 0, e]], float)
        out = [(floor, np.array([[0, 2, 1], [0, 3, 2]]), FLOOR_LABEL)]
        if self.wall:
            w = self.wall_z_m
            wall = np.array([[-e, -0.5, w], [e, -0.5, w], [e, 2 * e, w], [-e, 2 * e, w]], float)
            out.append((wall, np.array([[0, 1, 2], [0, 2, 3]]), WALL_LABEL))
        return out

    def floor_plane_body(self) -> np.ndarray:
        """(4,) [nx, ny, nz, d] with n.x + d = 0, n up, in the body frame."""
        return np.array([0.0, 1.0, 0.0, 0.0])


def default_camera_pose(
    right_of_midline_m: float = 1.6,
    height_m: float = 0.75,
    forward_m: float = 0.15,
    tilt_down_deg: float = 5.0,
) -> np.ndarray:
    """``T_body_camera`` (4, 4): camera on the subject's right looking at the right leg."""
    r = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # x fwd, y down, z left
    r = r @ rot_x(-np.radians(tilt_down_deg))
    return make_transform(r, np.array([forward_m, height_m, right_of_midline_m]))


@dataclass(frozen=True)
class RenderResult:
    """One rendered image: z_m (H, W) float64 (0 = no hit), normals (H, W, 3) camera frame
    (facing the camera), label (H, W) int8 (body segment id 0-4, FLOOR_LABEL, WALL_LABEL,
    NO_HIT), directions (H, W, 3) the rays (z component 1)."""

    z_m: np.ndarray
    normals: np.ndarray
    label: np.ndarray
    directions: np.ndarray

    @property
    def points_m(self) -> np.ndarray:
        """(H, W, 3) hit points in the camera frame (0 where there is no hit)."""
        return self.z_m[..., None] * self.directions


class Renderer:
    """Ray casts one posed scene; build one per frame (scene construction is cheap).

    The room's planes are intersected analytically; the body (an Open3D ray-casting scene)
    only within the bounding box of its projection. vertices_camera : (n, 3) posed body
    vertices in the camera frame (None: the empty room); triangles : (m, 3);
    triangle_labels : (m,) segment ids.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        T_camera_body: np.ndarray,
        room: Room,
        vertices_camera: np.ndarray | None,
        triangles: np.ndarray | None,
        triangle_labels: np.ndarray | None,
    ):
        self.intrinsics = intrinsics
        self.planes: list[tuple[np.ndarray, float, int]] = []
        for v, _, lab in room.meshes():
            vc = transform_points(T_camera_body, v)
            n = np.cross(vc[1] - vc[0], vc[2] - vc[0])
            n = n / np.linalg.norm(n)
            self.planes.append((n, -float(n @ vc[0]), lab))
        self.scene = None
        self.window = (0, 0, 0, 0)
        self.vertices_camera = vertices_camera
        if vertices_camera is not None:
            self.scene = o3d.t.geometry.RaycastingScene()
            self.scene.add_triangles(
                np.ascontiguousarray(vertices_camera, np.float32),
                np.ascontiguousarray(triangles, np.uint32),
            )
            self.tri_labels = np.asarray(triangle_labels, np.int8)
            front = vertices_camera[vertices_camera[:, 2] > 0.05]
            u, v = intrinsics.project(front)
            m = 3
            self.window = (
                int(np.clip(np.floor(u.min()) - m, 0, intrinsics.width)),
                int(np.clip(np.ceil(u.max()) + m, 0, intrinsics.width)),
                int(np.clip(np.floor(v.min()) - m, 0, intrinsics.height)),
                int(np.clip(np.ceil(v.max()) + m, 0, intrinsics.height)),
            )

    def rays(self, jitter: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) ray directions (x/z, y/z, 1), optionally shifted by jitter (H, W, 2)."""
        r = self.intrinsics.pixel_rays()
        if jitter is None:
            if not _BASE_RAYS or _BASE_RAYS[0][0] is not r:
                _BASE_RAYS[:] = [(r, np.concatenate([r, np.ones(r.shape[:2] + (1,))], axis=-1))]
            return _BASE_RAYS[0][1]
        return np.concatenate([r + jitter, np.ones(r.shape[:2] + (1,))], axis=-1)

    def cast(self, directions: np.ndarray, room: RenderResult | None = None) -> RenderResult:
        """Cast rays from the camera centre along directions (H, W, 3) with z component 1.

        room : the empty room rendered along the same directions (reused instead of
        intersecting the planes again).
        """
        h, w = directions.shape[:2]
        if room is not None:
            z = np.where(room.z_m > 0, room.z_m, np.inf)
            normals = room.normals.copy()
            label = room.label.copy()
        else:
            z = np.full((h, w), np.inf)
            which = np.full((h, w), -1, np.int8)
            dx, dy = directions[..., 0], directions[..., 1]
            for k, (n, d, _) in enumerate(self.planes):
                denom = dx * n[0] + dy * n[1] + directions[..., 2] * n[2]
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = -d / denom
                hit = (t > 0) & (t < z)
                z[hit] = t[hit]
                which[hit] = k
            table = np.zeros((len(self.planes) + 1, 3))
            labels = np.full(len(self.planes) + 1, NO_HIT, np.int8)
            for k, (n, d, lab) in enumerate(self.planes):
                table[k] = n if d < 0 else -n  # toward the camera (the origin)
                labels[k] = lab
            normals = table[which]
            label = labels[which]
        if self.scene is not None:
            u0, u1, v0, v1 = self.window
            sub = directions[v0:v1, u0:u1]
            if sub.size:
                rays = np.zeros((sub.shape[0] * sub.shape[1], 6), np.float32)
                rays[:, 3:] = sub.reshape(-1, 3)
                ans = self.scene.cast_rays(o3d.core.Tensor(rays))
                t = ans["t_hit"].numpy().reshape(sub.shape[:2])
                pid = ans["primitive_ids"].numpy().reshape(sub.shape[:2])
                nb = ans["primitive_normals"].numpy().reshape(sub.shape)
                zw = z[v0:v1, u0:u1]
                hit = np.isfinite(t) & (t < zw)
                zw[hit] = t[hit]
                nw = normals[v0:v1, u0:u1]
                nw[hit] = nb[hit]
                label[v0:v1, u0:u1][hit] = self.tri_labels[pid[hit]]
        if self.scene is not None:  # room normals face the camera; only body ones can flip
            u0, u1, v0, v1 = self.window
            nw = normals[v0:v1, u0:u1]
            flip = np.einsum("hwi,hwi->hw", nw, directions[v0:v1, u0:u1]) > 0
            nw[flip] *= -1
        z[~np.isfinite(z)] = 0.0  # z component of every direction is 1: t is the depth
        return RenderResult(z, normals, label, directions)


def body_to_camera(T_body_camera: np.ndarray) -> np.ndarray:
    """``T_camera_body`` from ``T_body_camera``."""
    return invert_transform(T_body_camera)
