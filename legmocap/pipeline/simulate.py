"""Write a simulated session: background + trials (+ scan recording), scan PLY + .pp, truth.

Output folder layout::

    DIR/session.h5              background, one trial per motion, optional scan recording
    DIR/<trial>/, DIR/background/   instead of session.h5 with ``folders=True``
                                (recording folders of conventions.md)
    DIR/scan.ply, DIR/scan.pp   the fused static scan (points + normals) and its landmarks
    DIR/truth/<trial>.npz       ground truth per trial (legmocap.formats.sim_truth)
    DIR/truth/scan.npz          scan truth (segment ids, true and placed landmarks,
                                camera poses of the scan recording)
    DIR/simulation.json         what was simulated (request, effects, versions)
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legmocap.config import Config
from legmocap.errors import SimulationError
from legmocap.formats.atomic import atomic_write_text
from legmocap.formats.sim_truth import ScanTruth, write_scan_truth, write_trial_truth
from legmocap.simulate.body import build_body
from legmocap.simulate.effects import LEVELS, SimEffects, effects_preset
from legmocap.simulate.motions import get_motion
from legmocap.simulate.render import default_camera_pose
from legmocap.simulate.simulator import TrialSimulator, simulated_sensor

__all__ = ["SimulationRequest", "SimulationOutput", "simulate_session"]

log = logging.getLogger(__name__)

#: progress(stage, done, total)
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class SimulationRequest:
    """What to simulate (see ``legmocap simulate --help``)."""

    motions: tuple[str, ...] = ("flex90",)
    body: str = "medium"
    level: str = "realistic"
    fps: float = 30.0
    seconds: float | None = None
    seed: int = 0
    folders: bool = False
    background_frames: int = 15
    scan: bool = True
    scan_recording_frames: int = 0
    scan_spacing_m: float = 0.0025
    effects_overrides: dict = field(default_factory=dict)
    #: the sensor's place: (metres to the right of the body's midline, height above the
    #: floor, forward of the body's origin, downward tilt in deg) (``default_camera_pose``)
    camera: tuple[float, float, float, float] | None = None

    def camera_pose(self) -> np.ndarray | None:
        """``T_body_camera`` of ``camera`` (None: the simulator's default place)."""
        if self.camera is None:
            return None
        right, height, forward, tilt = (float(v) for v in self.camera)
        if not (0.5 <= right <= 4.5 and 0.1 <= height <= 2.5 and -2 <= forward <= 2):
            raise SimulationError(
                f"camera {self.camera}: 0.5-4.5 m to the right, 0.1-2.5 m high and within "
                "2 m forward or back"
            )
        if not -45 <= tilt <= 45:
            raise SimulationError(f"camera tilt {tilt:g} deg: use -45 to 45")
        return default_camera_pose(right, height, forward, tilt)

    def effects(self, config: Config) -> SimEffects:
        if self.level not in LEVELS:
            raise SimulationError(f"unknown level {self.level!r} (use one of: {', '.join(LEVELS)})")
        return effects_preset(
            self.level,
            min_depth_m=config.capture.min_depth_m,
            max_depth_m=config.capture.max_depth_m,
            **self.effects_overrides,
        )


@dataclass(frozen=True)
class SimulationOutput:
    """The files written."""

    out_dir: Path
    session: Path | None
    folders: tuple[Path, ...]
    scan_ply: Path | None
    scan_pp: Path | None
    truth: tuple[Path, ...]
    manifest: Path
    trials: tuple[str, ...]

    def paths(self) -> list[Path]:
        out = [self.session, *self.folders, self.scan_ply, self.scan_pp, *self.truth]
        return [p for p in out if p is not None] + [self.manifest]


def _trial_names(motions: tuple[str, ...]) -> list[str]:
    names, seen = [], {}
    for m in motions:
        seen[m] = seen.get(m, 0) + 1
        names.append(m if seen[m] == 1 else f"{m}_{seen[m]}")
    return names


def simulate_session(
    out_dir: str | Path,
    request: SimulationRequest,
    config: Config,
    progress: Progress | None = None,
) -> SimulationOutput:
    """Simulate everything of ``request`` into ``out_dir`` (created; must be empty if it
    exists). Returns what was written."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SimulationError(f"{out}: output folder exists and is not empty")
    if not request.motions:
        raise SimulationError("nothing to simulate: give at least one motion")
    for m in request.motions:
        get_motion(m)
    if request.fps not in (15.0, 30.0):
        raise SimulationError(f"fps must be 15 or 30 (Kinect v2), got {request.fps:g}")
    effects = request.effects(config)
    T_body_camera = request.camera_pose()
    body = build_body(request.body)
    out.mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir()
    names = _trial_names(request.motions)
    sims = []
    for k, (name, motion) in enumerate(zip(names, request.motions, strict=True)):
        sims.append(
            (
                name,
                TrialSimulator(
                    body,
                    motion,
                    fps=request.fps,
                    duration_s=request.seconds,
                    effects=effects,
                    seed=request.seed * 1000 + k + 1,
                    T_body_camera=T_body_camera,
                ),
            )
        )
    bg_effects = dataclasses.replace(effects, dropped_frames=False, zero_frame=False)
    background = TrialSimulator(
        body,
        None,
        fps=request.fps,
        duration_s=request.background_frames / request.fps,
        effects=bg_effects,
        seed=request.seed * 1000,
        T_body_camera=T_body_camera,
    )
    truth_paths: list[Path] = []
    for name, sim in sims:
        truth_paths.append(
            write_trial_truth(out / "truth" / f"{name}.npz", sim.truth({"trial": name}))
        )

    scan_ply = scan_pp = None
    scan_truth: ScanTruth | None = None
    if request.scan:
        scan_ply, scan_pp, scan_truth = _write_scan(
            out, body, effects, request.seed, request.scan_spacing_m, progress
        )

    session = None
    folders: list[Path] = []
    if request.folders:
        folders = _write_folders(out, background, sims, progress)
    else:
        session = _write_session(out, body, background, sims, request, effects, progress)
    if scan_truth is not None:
        if request.scan_recording_frames and session is not None:
            scan_truth = _write_scan_recording(
                session, body, effects, request, scan_truth, progress
            )
        truth_paths.append(write_scan_truth(out / "truth" / "scan.npz", scan_truth))

    from legmocap import __version__

    manifest = out / "simulation.json"
    atomic_write_text(
        manifest,
        json.dumps(
            {
                "legmocap_version": __version__,
                "request": dataclasses.asdict(request),
                "effects": effects.to_dict(),
                "body": dataclasses.asdict(body.size),
                "trials": names,
                "camera": "T_lab_camera in truth/<trial>.npz; subject faces image +x",
                "wall_distance_m": background.wall_distance_m,
            },
            indent=2,
            default=str,
        )
        + "\n",
    )
    return SimulationOutput(
        out_dir=out,
        session=session,
        folders=tuple(folders),
        scan_ply=scan_ply,
        scan_pp=scan_pp,
        truth=tuple(truth_paths),
        manifest=manifest,
        trials=tuple(names),
    )


def _frames_with_progress(sim: TrialSimulator, stage: str, progress: Progress | None):
    total = len(sim)
    for frame in sim.frames():
        yield frame
        if progress:
            progress(stage, frame.sequence + 1, total)


def _write_session(out, body, background, sims, request, effects, progress) -> Path:
    from legmocap.formats.session import create_session

    path = out / "session.h5"
    notes = (
        f"simulated by legmocap: body {body.size.name} ({body.size.height_m} m, "
        f"{body.size.mass_kg} kg), level {request.level}, seed {request.seed}"
    )
    with create_session(
        path,
        simulated_sensor(),
        subject_id=f"sim-{body.size.name}",
        notes=notes,
        body_mass_kg=body.size.mass_kg,
    ) as s:
        with s.add_recording("background", kind="background", fps=request.fps) as rec:
            for frame in _frames_with_progress(background, "background", progress):
                rec.append(frame)
        for name, sim in sims:
            with s.add_recording(name, kind="trial", fps=request.fps) as rec:
                for frame in _frames_with_progress(sim, name, progress):
                    rec.append(frame)
    return path


def _write_folders(out, background, sims, progress) -> list[Path]:
    from legmocap.formats.recording_folder import write_recording_folder

    written = []
    for name, sim in [("background", background), *sims]:
        frames = list(_frames_with_progress(sim, name, progress))
        written.append(
            write_recording_folder(
                out / name,
                sim.intrinsics,
                np.array([f.timestamp_s for f in frames]),
                (f.depth for f in frames),
            )
        )
    return written


def _write_scan(out, body, effects, seed, spacing_m, progress):
    from legmocap.formats.landmarks import write_pp
    from legmocap.formats.ply import write_ply
    from legmocap.simulate.scan import simulate_scan

    if progress:
        progress("scan", 0, 1)
    scan = simulate_scan(body, effects, seed=seed, spacing_m=spacing_m)
    ply = write_ply(out / "scan.ply", scan.points_m, normals=scan.normals)
    pp = write_pp(out / "scan.pp", scan.placed_landmarks, scan_name="scan.ply")
    if progress:
        progress("scan", 1, 1)
    return Path(ply), Path(pp), scan.truth


def _write_scan_recording(session, body, effects, request, scan_truth, progress) -> ScanTruth:
    """A camera circling the standing subject, as a kind="scan" recording."""
    from legmocap.formats.session import append_to_session
    from legmocap.simulate.scan import scan_camera_path

    poses = scan_camera_path(body, request.scan_recording_frames)
    fx = dataclasses.replace(
        effects, dropped_frames=False, zero_frame=False, motion_smear=False, arm_occlusion=False
    )
    n = len(poses)
    times = np.arange(n) / request.fps
    with append_to_session(session) as s:
        with s.add_recording("scan", kind="scan", fps=request.fps) as rec:
            for i, T in enumerate(poses):
                sim = TrialSimulator(
                    body, "still", fps=request.fps, duration_s=1.0, effects=fx,
                    seed=request.seed * 1000 + 500 + i, T_body_camera=T,
                )  # fmt: skip
                from legmocap.sensor import DepthFrame

                rec.append(DepthFrame(depth=sim.render(0), timestamp_s=float(times[i]), sequence=i))
                if progress:
                    progress("scan recording", i + 1, n)
    return dataclasses.replace(scan_truth, camera_poses=poses, camera_times_s=times)
