"""Import depth recordings (recording folders, MATLAB .mat files) into a session file.

A new session is written atomically (nothing is left behind on error); adding a trial to
an existing session never touches its recordings (a failed import removes only the
partial new recording). Every input is validated before the session is opened.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legmocap.config import Config
from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_path
from legmocap.formats.matlab import MatRecording, open_mat_recording
from legmocap.formats.recording_folder import RecordingFolder, open_recording_folder
from legmocap.formats.session import (
    SessionWriter,
    append_to_session,
    create_session,
    open_session,
)
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.sensor import DepthFrame, SensorInfo

__all__ = ["ImportedRecording", "ImportSummary", "open_depth_recording", "import_recordings"]

log = logging.getLogger(__name__)

#: progress(recording name, frames done, frames in total)
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class ImportedRecording:
    name: str
    kind: str
    n_frames: int
    fps: float
    source: Path


@dataclass(frozen=True)
class ImportSummary:
    session_path: Path
    created: bool
    recordings: list[ImportedRecording] = field(default_factory=list)


def open_depth_recording(
    path: str | Path, *, intrinsics: CameraIntrinsics | None = None, fps: float | None = None
) -> RecordingFolder | MatRecording:
    """A recording folder or a ``.mat`` file, validated (frames are decoded later)."""
    path = Path(path)
    if path.is_dir():
        return open_recording_folder(path)
    if path.suffix.lower() == ".mat":
        return open_mat_recording(path, intrinsics=intrinsics, fps=fps)
    if not path.exists():
        raise FormatError(f"{path}: not found")
    raise FormatError(f"{path}: not a depth recording (expected a recording folder or a .mat file)")


def _nominal_fps(times_s: np.ndarray) -> float:
    if len(times_s) < 2:
        return 30.0
    return float(round(1.0 / float(np.median(np.diff(times_s))), 3))


def _same_intrinsics(a: CameraIntrinsics, b: CameraIntrinsics) -> bool:
    return (
        (a.width, a.height) == (b.width, b.height)
        and np.allclose(
            [a.fx, a.fy, a.cx, a.cy, a.depth_scale], [b.fx, b.fy, b.cx, b.cy, b.depth_scale],
            rtol=0, atol=1e-6,
        )
        and np.allclose(a.distortion, b.distortion, rtol=0, atol=1e-9)
    )  # fmt: skip


def _trial_name(path: Path) -> str:
    name = re.sub(r"[^A-Za-z0-9_.+-]", "_", path.stem if path.is_file() else path.name)
    return name.lstrip(".") or "trial"


def import_recordings(
    source: str | Path,
    session_path: str | Path,
    *,
    background: str | Path | None = None,
    trial: str | None = None,
    subject_id: str | None = None,
    body_mass_kg: float | None = None,
    notes: str | None = None,
    intrinsics: CameraIntrinsics | None = None,
    fps: float | None = None,
    config: Config | None = None,
    progress: Progress | None = None,
) -> ImportSummary:
    """Import ``source`` as a trial (and ``background``) into ``session_path``.

    Creates the session when it does not exist, else adds the recordings to it.

    Parameters
    ----------
    source : recording folder or ``.mat`` file of the trial.
    background : recording folder or ``.mat`` file of the empty scene, or None.
    trial : name of the trial (default: the folder or file name).
    subject_id, body_mass_kg, notes : for a new session (an existing one keeps its own).
    intrinsics, fps : for ``.mat`` files that lack them.
    config : its ``capture.compression_level`` sets the gzip level of the frames.
    """
    config = config or Config()
    source, session_path = Path(source), Path(session_path)
    trial_rec = open_depth_recording(source, intrinsics=intrinsics, fps=fps)
    name = trial or _trial_name(source)
    jobs: list[tuple[str, str, RecordingFolder | MatRecording, Path]] = []
    if background is not None:
        bg = open_depth_recording(Path(background), intrinsics=intrinsics, fps=fps)
        if not _same_intrinsics(bg.intrinsics, trial_rec.intrinsics):
            raise FormatError(f"{background}: background intrinsics differ from those of {source}")
        if name == "background":
            raise FormatError(f"{source}: trial name 'background' is taken by the background")
        jobs.append(("background", "background", bg, Path(background)))
    jobs.append((name, "trial", trial_rec, source))
    if body_mass_kg is not None and not (math.isfinite(body_mass_kg) and body_mass_kg > 0):
        raise FormatError(f"{session_path}: body mass must be positive, got {body_mass_kg}")
    level = config.capture.compression_level

    if session_path.exists():
        with open_session(session_path) as existing:
            if not _same_intrinsics(existing.intrinsics, trial_rec.intrinsics):
                raise FormatError(
                    f"{source}: intrinsics differ from those of the session {session_path}"
                )
            for rec_name, kind, _, _ in jobs:
                if rec_name in existing.recordings:
                    raise FormatError(f"{session_path}: recording {rec_name!r} exists already")
                if kind == "background" and existing.background is not None:
                    raise FormatError(f"{session_path}: session has a background recording already")
            for what, given, have in (
                ("subject id", subject_id, existing.subject_id),
                ("body mass", body_mass_kg, existing.body_mass_kg),
            ):
                if given is not None and given != have:
                    raise FormatError(
                        f"{session_path}: session has {what} {have!r}; "
                        f"cannot change it to {given!r}"
                    )
        with append_to_session(session_path, compression_level=level) as writer:
            done = [_write(writer, *job, progress) for job in jobs]
        return ImportSummary(session_path, False, done)

    sensor = SensorInfo(
        model="imported depth recording",
        serial="",
        intrinsics=trial_rec.intrinsics,
        extra={
            "imported_from": str(source),
            "intrinsics_source": getattr(trial_rec, "intrinsics_source", "file"),
        },
    )
    with atomic_path(session_path, overwrite=False) as tmp:
        with create_session(
            tmp,
            sensor,
            subject_id=subject_id or "",
            notes=notes if notes is not None else f"imported from {source}",
            body_mass_kg=body_mass_kg,
            compression_level=level,
        ) as writer:
            done = [_write(writer, *job, progress) for job in jobs]
    return ImportSummary(session_path, True, done)


def _write(
    writer: SessionWriter,
    name: str,
    kind: str,
    rec: RecordingFolder | MatRecording,
    source: Path,
    progress: Progress | None,
) -> ImportedRecording:
    times = np.asarray(rec.times_s, dtype=np.float64)
    fps = _nominal_fps(times)
    total = rec.n_frames
    with writer.add_recording(name, kind=kind, fps=fps, discard_on_error=True) as out:
        out.attrs["source"] = str(source)
        out.attrs["time_origin_s"] = float(times[0])
        for i, depth in enumerate(rec.iter_depth()):
            out.append(DepthFrame(depth=depth, timestamp_s=float(times[i] - times[0]), sequence=i))
            if progress is not None:
                progress(name, i + 1, total)
    log.info("imported %s as %s %r (%d frames, %.3f Hz)", source, kind, name, total, fps)
    return ImportedRecording(name, kind, total, fps, source)
