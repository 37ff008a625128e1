"""One simulated recording: poses -> skinned mesh -> ray cast -> Kinect v2 errors -> uint16.

``TrialSimulator`` renders the frames of one motion (or of the empty room, for the
background recording) lazily and holds their ground truth; every frame draws its noise from
its own seeded generator, so frame i is the same whatever order frames are rendered in.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from legmocap.errors import SimulationError
from legmocap.formats.sim_truth import TrialTruth
from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics
from legmocap.geometry.rotations import invert_transform, transform_points
from legmocap.sensor import DepthFrame, SensorInfo
from legmocap.simulate import noise
from legmocap.simulate.body import Body, build_body
from legmocap.simulate.effects import SimEffects
from legmocap.simulate.motions import get_motion, motion_times, pose_track
from legmocap.simulate.render import (
    FLOOR_LABEL,
    Renderer,
    RenderResult,
    Room,
    default_camera_pose,
)
from legmocap.simulate.rig import bone_poses, skin_vertices
from legmocap.simulate.tissue import displaced_rest, tissue_coefficients
from legmocap.simulate.truth import trial_truth

__all__ = ["SIM_SENSOR_MODEL", "simulated_sensor", "TrialSimulator", "glitch_frames"]

SIM_SENSOR_MODEL = "simulated Kinect v2"
_FINE = 8  # tissue dynamics are integrated at 8x the frame rate


def simulated_sensor(
    intrinsics: CameraIntrinsics = KINECT_V2_DEPTH, serial: str = "SIM000000001"
) -> SensorInfo:
    """The SensorInfo of the simulated Kinect v2."""
    return SensorInfo(model=SIM_SENSOR_MODEL, serial=serial, intrinsics=intrinsics, firmware="sim")


def glitch_frames(
    n: int, effects: SimEffects, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(dropped, zero) frame indices: drops in bursts of 1-2 at ``dropped_frame_rate`` (at
    least one when on, never frame 0), one all-zero frame in the middle third."""
    dropped: set[int] = set()
    if effects.dropped_frames and n > 4:
        n_events = max(1, rng.binomial(n, effects.dropped_frame_rate))
        for start in rng.choice(np.arange(1, n - 1), size=min(n_events, n - 2), replace=False):
            dropped.update(range(int(start), min(n - 1, int(start) + int(rng.integers(1, 3)))))
    zero: list[int] = []
    if effects.zero_frame and n > 3:
        candidates = [i for i in range(n // 3, max(n // 3 + 1, 2 * n // 3)) if i not in dropped]
        if candidates:
            zero = [int(rng.choice(candidates))]
    return np.array(sorted(dropped), np.int64), np.array(zero, np.int64)


@dataclass(frozen=True)
class _Posed:
    vertices_camera: np.ndarray


class TrialSimulator:
    """A simulated recording of ``motion`` (None: the empty room).

    Parameters
    ----------
    body : the subject (``build_body``) or a size name.
    motion : a name of ``legmocap.simulate.motions.MOTIONS``, or None for a background.
    fps : frame rate (Kinect v2: 30 or 15).
    duration_s : length (default: the motion's; background: 0.5 s).
    effects : the error model.
    seed : seeds every random choice (noise, glitches).
    T_body_camera : (4, 4) camera pose in the body (lab) frame (default_camera_pose()).
    """

    def __init__(
        self,
        body: Body | str = "medium",
        motion: str | None = "flex90",
        *,
        fps: float = 30.0,
        duration_s: float | None = None,
        effects: SimEffects | None = None,
        seed: int = 0,
        intrinsics: CameraIntrinsics = KINECT_V2_DEPTH,
        T_body_camera: np.ndarray | None = None,
        room: Room | None = None,
    ):
        self.body = build_body(body) if isinstance(body, str) else body
        self.motion = None if motion is None else get_motion(motion)
        self.fps = float(fps)
        self.effects = effects or SimEffects()
        self.seed = int(seed)
        self.intrinsics = intrinsics
        self.room = room or Room()
        self.T_body_camera = default_camera_pose() if T_body_camera is None else T_body_camera
        self.T_camera_body = invert_transform(self.T_body_camera)
        if duration_s is None:
            duration_s = 0.5 if self.motion is None else self.motion.duration_s
        self.times_s = motion_times(duration_s, self.fps)
        self.arms = "hanging" if self.effects.arm_occlusion else "folded"
        rng = np.random.default_rng([self.seed, 7])
        self.dropped, self.zero = glitch_frames(len(self.times_s), self.effects, rng)
        self._tri_labels = self.body.triangle_segment_id
        self._tissue_t: np.ndarray | None = None
        self._tissue_c: dict[str, np.ndarray] = {}
        if self.motion is not None:
            self.track = pose_track(self.motion, self.times_s, self.body, self.arms)
            self._prepare_tissue(duration_s)
        parts = self.body.part_names
        self._left = np.isin(self.body.part, [parts.index("left_leg"), parts.index("left_foot")])
        self._right = np.isin(self.body.part, [parts.index("right_leg"), parts.index("right_foot")])

    @property
    def sensor(self) -> SensorInfo:
        return simulated_sensor(self.intrinsics)

    @property
    def wall_distance_m(self) -> float | None:
        """Perpendicular distance (m) from the camera to the room's wall, which a lab would
        measure for ``legmocap calibrate-depth``; None without a wall."""
        if not self.room.wall:
            return None
        return float(abs(self.T_body_camera[2, 3] - self.room.wall_z_m))

    def __len__(self) -> int:
        return len(self.times_s)

    # ------------------------------------------------------------------ truth
    def truth(self, meta: dict | None = None) -> TrialTruth:
        """Ground truth of every nominal frame (None motion: SimulationError)."""
        from legmocap import __version__

        if self.motion is None:
            raise SimulationError("the empty room (background) has no subject ground truth")

        base = {
            "motion": self.motion.name if self.motion else None,
            "body": self.body.size.name,
            "height_m": self.body.size.height_m,
            "mass_kg": self.body.size.mass_kg,
            "fps": self.fps,
            "seed": self.seed,
            "arms": self.arms,
            "effects": self.effects.to_dict(),
            "legmocap_version": __version__,
        }
        return trial_truth(
            self.body,
            self.track,
            self.times_s,
            self.T_body_camera,
            dropped_frames=self.dropped,
            zero_frames=self.zero,
            meta={**base, **(meta or {})},
        )

    # ------------------------------------------------------------------ posing
    def _prepare_tissue(self, duration_s: float) -> None:
        fx = self.effects
        if not (fx.muscle_bulging or fx.wobbling_mass or fx.skin_sliding):
            return
        pad = 0.25
        t = np.arange(-pad, duration_s + pad, 1.0 / (self.fps * _FINE))
        track = pose_track(self.motion, np.clip(t, 0, None), self.body, self.arms)
        self._tissue_t = t
        self._tissue_c = tissue_coefficients(self.body, track, t, fx)

    def _vertices_camera(self, t: float) -> np.ndarray:
        track = pose_track(self.motion, np.array([t]), self.body, self.arms)
        poses = bone_poses(self.body, track)[0]
        rest = None
        if self._tissue_c:
            coeffs = {k: np.interp(t, self._tissue_t, c) for k, c in self._tissue_c.items()}
            rest = displaced_rest(self.body, coeffs)
        v = skin_vertices(self.body, poses, rest)
        return transform_points(self.T_camera_body, v)

    def _renderer(self, t: float | None) -> Renderer:
        if self.motion is None or t is None:
            return Renderer(self.intrinsics, self.T_camera_body, self.room, None, None, None)
        v = self._vertices_camera(t)
        return Renderer(
            self.intrinsics, self.T_camera_body, self.room, v, self.body.triangles, self._tri_labels
        )

    # ------------------------------------------------------------------ rendering
    def _room(self) -> RenderResult:
        if getattr(self, "_room_base", None) is None:
            empty = Renderer(self.intrinsics, self.T_camera_body, self.room, None, None, None)
            self._room_base = empty.cast(empty.rays())
        return self._room_base

    def _unit_rays(self) -> np.ndarray:
        if getattr(self, "_rays_unit", None) is None:
            r = np.concatenate(
                [
                    self.intrinsics.pixel_rays(),
                    np.ones(self.intrinsics.pixel_rays().shape[:2] + (1,)),
                ],
                axis=-1,
            )
            self._rays_unit = r / np.linalg.norm(r, axis=-1, keepdims=True)
        return self._rays_unit

    def render_geometry(self, i: int, lateral: bool | None = None) -> RenderResult:
        """Noise-free geometry of frame i (with lateral jitter and motion smear when on)."""
        fx = self.effects
        rng = np.random.default_rng([self.seed, 1, i])
        t = float(self.times_s[i]) if self.motion is not None else None
        ren = self._renderer(t)
        if fx.lateral_noise if lateral is None else lateral:
            # jitter of sigma_L / z in normalised image coordinates: z from the empty room,
            # and the body's median depth inside its window
            z0 = np.where(self._room().z_m > 0, self._room().z_m, 3.0)
            if ren.vertices_camera is not None:
                u0, u1, v0, v1 = ren.window
                z0 = z0.copy()
                z0[v0:v1, u0:u1] = np.median(ren.vertices_camera[:, 2])
            jitter = rng.standard_normal(z0.shape + (2,)) * (fx.lateral_sigma_m / z0)[..., None]
            res = ren.cast(ren.rays(jitter))
        else:
            res = ren.cast(ren.rays(), room=self._room())
        if fx.motion_smear and t is not None:
            res = self._smear(res, t, rng)
        if fx.multipath and t is not None:
            res = self._multipath(res, ren)
        self._last_renderer = ren
        return res

    def _smear(self, res: RenderResult, t: float, rng: np.random.Generator) -> RenderResult:
        """The phase images of a Kinect v2 frame are taken one after the other
        (Sarbolandi et al. 2015): where the scene moves by more than ``smear_threshold_m``
        within the exposure, the sub-exposures see different depths. Such a pixel decodes
        to the mean of the sub-exposure depths (a mixed, "smeared" value) or, in half of
        the cases, fails the decoder's consistency checks and has no reading."""
        fx = self.effects
        half = 0.5 * fx.smear_exposure_s
        if self._max_displacement(max(0.0, t - half), t + half) < fx.smear_threshold_m:
            return res  # nothing moves far enough within the exposure
        subs = [self._renderer(max(0.0, t + dt)) for dt in (-half, half)]
        stack = np.stack([res.z_m] + [s.cast(s.rays(), room=self._room()).z_m for s in subs])
        valid = stack > 0
        moving = (np.abs(stack[1:] - stack[0]).max(0) > fx.smear_threshold_m) | (
            valid.any(0) & ~valid.all(0)
        )
        mean = np.where(valid.all(0), stack.mean(0), 0.0)
        lost = rng.random(res.z_m.shape) < 0.5
        z = np.where(moving, np.where(lost, 0.0, mean), res.z_m)
        return RenderResult(z, res.normals, res.label, res.directions)

    def _max_displacement(self, t0: float, t1: float) -> float:
        """Largest displacement of (every 25th) body vertex between t0 and t1 (metres)."""
        track = pose_track(self.motion, np.array([t0, t1]), self.body, self.arms)
        poses = bone_poses(self.body, track)
        from legmocap.geometry.rotations import invert_transform as inv

        sub = slice(None, None, 25)
        v = self.body.vertices_m[sub]
        w = self.body.weights[sub]
        moved = []
        for k in range(2):
            m = poses[k] @ inv(self.body.T_body_bone)
            moved.append(
                np.einsum("nb,bni->ni", w, v @ np.swapaxes(m[:, :3, :3], 1, 2) + m[:, None, :3, 3])
            )
        return float(np.linalg.norm(moved[1] - moved[0], axis=1).max())

    def _multipath(self, res: RenderResult, ren: Renderer) -> RenderResult:
        """Positive bias A exp(-d / L) where a surface is within d of another one that faces
        it: body pixels near the floor or the other leg, floor pixels near the feet. d is
        approximated by the distance to the nearest vertex of the other surface (vertex
        spacing ~1 cm, small against L), on every 2nd pixel."""
        from scipy.spatial import cKDTree

        fx = self.effects
        v = ren.vertices_camera
        u0, u1, v0, v1 = ren.window
        # the bias is smooth (L ~ 6 px at 1.5 m): evaluate it on every 2nd pixel
        zs = res.z_m[v0:v1:2, u0:u1:2]
        pts = (zs[..., None] * res.directions[v0:v1:2, u0:u1:2]).reshape(-1, 3)
        lab = res.label[v0:v1:2, u0:u1:2].reshape(-1)
        body_px = (lab >= 0) & (lab <= 4)
        d = np.full(len(lab), np.inf)
        r = self.T_body_camera[:3, :3]
        d[body_px] = pts[body_px] @ r[1] + self.T_body_camera[1, 3]  # height above the floor
        reach = 4 * fx.multipath_length_m
        near_floor = lab == FLOOR_LABEL
        for other in (self._left, self._right):
            tree = cKDTree(v[other][::2])
            dd, _ = tree.query(pts[body_px], distance_upper_bound=reach)
            d[body_px] = np.minimum(d[body_px], np.where(dd > 0.012, dd, np.inf))
            if near_floor.any():
                dd, _ = tree.query(pts[near_floor], distance_upper_bound=reach)
                d[near_floor] = np.minimum(d[near_floor], dd)
        coarse = (fx.multipath_bias_m * np.exp(-d / fx.multipath_length_m)).reshape(zs.shape)
        bias = np.zeros_like(res.z_m)
        bias[v0:v1, u0:u1] = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[
            : v1 - v0, : u1 - u0
        ]
        z = np.where(res.z_m > 0, res.z_m + bias, res.z_m)
        return RenderResult(z, res.normals, res.label, res.directions)

    def render(self, i: int) -> np.ndarray:
        """Frame i as the sensor would deliver it: (H, W) uint16 depth units."""
        fx = self.effects
        intr = self.intrinsics
        if i in self.zero:
            return np.zeros((intr.height, intr.width), np.uint16)
        res = self.render_geometry(i)
        rng = np.random.default_rng([self.seed, 2, i])
        z = res.z_m
        theta = noise.incidence_angle(res.normals, self._unit_rays())
        if fx.depth_offset:
            z = np.where(
                z > 0,
                z
                + noise.systematic_error_m(
                    z, fx.offset_m, fx.wiggle_amplitude_m, fx.wiggle_period_m
                ),
                0.0,
            )
        if fx.grazing_dropout:
            z = noise.grazing_dropout(z, theta, rng, fx.grazing_start_deg, fx.grazing_full_deg)
        if fx.flying_pixels:
            z = noise.add_flying_pixels(
                z,
                rng,
                probability=fx.flying_pixel_probability,
                edge_filter=fx.edge_filter,
                filter_efficiency=fx.edge_filter_efficiency,
            )
        if fx.axial_noise:
            z = noise.add_axial_noise(z, theta, rng)
        lo, hi = (fx.min_depth_m, fx.max_depth_m) if fx.range_clip else (None, None)
        return noise.to_depth_units(z, intr.depth_scale, lo, hi)

    def frames(self) -> Iterator[DepthFrame]:
        """The delivered frames (dropped ones skipped; sequence numbers keep counting)."""
        dropped = set(self.dropped.tolist())
        for i, t in enumerate(self.times_s):
            if i in dropped:
                continue
            yield DepthFrame(depth=self.render(i), timestamp_s=float(t), sequence=i)
