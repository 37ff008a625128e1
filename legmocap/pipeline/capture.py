"""Stream a depth source into a session: one recording (trial, background or scan).

The source is opened with :func:`legmocap.pipeline.sources.open_source`; the recording stores
the sources' raw bytes (``DepthFrame.raw``) when its first frame carries them; frames are appended
as they arrive (the session file is streamed, see ``docs/session-format.md``), a status is
reported for every frame and a preview PNG is refreshed every
``CaptureConfig.preview_interval_s``. Ctrl-C (KeyboardInterrupt) stops the capture cleanly:
the frames so far are kept, the recording is closed (marked ``stopped_by = "interrupt"``)
and the summary says so.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from legmocap.config import Config
from legmocap.errors import CaptureError
from legmocap.formats.atomic import atomic_path
from legmocap.pipeline.sources import open_source

__all__ = ["CaptureStatus", "CaptureSummary", "capture_recording", "write_preview_png"]


@dataclass(frozen=True)
class CaptureStatus:
    """The live state of a capture (what the status line shows)."""

    frames: int
    elapsed_s: float
    fps: float
    dropped_frames: int
    valid_fraction: float
    nearest_m: float | None
    target_frames: int | None


@dataclass(frozen=True)
class CaptureSummary:
    """What a capture wrote."""

    session: Path
    recording: str
    kind: str
    frames: int
    duration_s: float
    dropped_frames: int
    interrupted: bool
    created_session: bool
    preview: Path | None


def write_preview_png(path: str | Path, depth: np.ndarray, max_depth_m: float = 4.5) -> Path:
    """A false-colour preview of a depth frame (near = bright, no reading = black)."""
    from PIL import Image

    d = np.asarray(depth, float) / 1000.0
    valid = d > 0
    x = np.clip(1.0 - d / max_depth_m, 0.0, 1.0)
    rgb = np.zeros(d.shape + (3,), np.uint8)
    rgb[..., 0] = (255 * np.clip(2 * x - 0.6, 0, 1)).astype(np.uint8)
    rgb[..., 1] = (255 * np.clip(1.6 * x, 0, 1) * valid).astype(np.uint8)
    rgb[..., 2] = (255 * np.clip(1.4 - 2 * x, 0, 1) * valid).astype(np.uint8)
    rgb[~valid] = 0
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(rgb).save(tmp, format="PNG")
    return path


def capture_recording(
    session_path: str | Path,
    name: str,
    config: Config,
    *,
    source: str = "sim",
    kind: str = "trial",
    seconds: float | None = None,
    frames: int | None = None,
    preview_path: str | Path | None = None,
    status: Callable[[CaptureStatus], None] | None = None,
    source_options: dict[str, Any] | None = None,
) -> CaptureSummary:
    """Capture one recording from ``source`` into ``session_path`` (created when missing).

    Exactly one of ``seconds`` / ``frames`` limits the recording. For ``kind="background"``
    a simulated source shows the empty room (``sim:background``), for ``kind="scan"`` a camera
    circling the standing subject (``sim:scan``).
    """
    session_path = Path(session_path)
    if (seconds is None) == (frames is None):
        raise CaptureError("give exactly one of seconds or frames")
    if seconds is not None and not seconds > 0:
        raise CaptureError(f"seconds must be positive, got {seconds}")
    if frames is not None and frames < 1:
        raise CaptureError(f"frames must be at least 1, got {frames}")
    if kind not in ("trial", "background", "scan"):
        raise CaptureError(f"recording kind must be trial, background or scan, got {kind!r}")
    from legmocap.formats.session import append_to_session, create_session

    options = dict(source_options or {})
    spec = source
    fps = config.capture.fps
    if source.split(":", 1)[0] == "sim":
        if kind == "background":
            spec = "sim:background"
        elif kind == "scan":
            spec = "sim:scan"
        target = frames if frames is not None else int(np.ceil(seconds * fps))
        options.setdefault("max_frames", target)
    src = open_source(spec, config, **options)
    created = not session_path.exists()
    n = 0
    t_first: float | None = None
    interrupted = False
    last_depth = None
    preview = Path(preview_path) if preview_path is not None else None
    start = time.monotonic()
    try:
        with src:
            writer = (
                create_session(
                    session_path, src.sensor, compression_level=config.capture.compression_level
                )
                if created
                else append_to_session(
                    session_path, compression_level=config.capture.compression_level
                )
            )
            with writer as s:
                if created:  # sensor responses (e.g. Kinect v2 P0 tables) kept for re-decoding
                    for key, blob in src.sensor.extra.items():
                        if isinstance(blob, bytes | bytearray):
                            s.add_sensor_blob(key, bytes(blob))
                stream = src.frames()
                first = next(stream, None)  # the first frame tells whether raw bytes come
                if first is None:
                    raise CaptureError(f"source {spec!r} delivered no frames")
                with_raw = first.raw is not None or bool(getattr(src, "provides_raw", False))
                with s.add_recording(name, kind=kind, fps=fps, with_raw=with_raw) as rec:
                    start = time.monotonic()
                    last_preview = -np.inf
                    for frame in itertools.chain([first], stream):
                        if t_first is None:
                            t_first = frame.timestamp_s
                        if seconds is not None and frame.timestamp_s - t_first >= seconds - 1e-9:
                            break
                        rec.append(frame)
                        n += 1
                        last_depth = frame.depth
                        now = time.monotonic()
                        if preview is not None and now - last_preview >= (
                            config.capture.preview_interval_s
                        ):
                            write_preview_png(preview, frame.depth, config.capture.max_depth_m)
                            last_preview = now
                        if status is not None:
                            valid = frame.depth > 0
                            elapsed = now - start
                            status(
                                CaptureStatus(
                                    frames=n,
                                    elapsed_s=elapsed,
                                    fps=(n - 1) / elapsed if n > 1 and elapsed > 0 else 0.0,
                                    dropped_frames=int(src.dropped_frames),
                                    valid_fraction=float(valid.mean()),
                                    nearest_m=float(frame.depth[valid].min()) / 1000.0
                                    if valid.any()
                                    else None,
                                    target_frames=frames,
                                )
                            )
                        if frames is not None and n >= frames:
                            break
    except KeyboardInterrupt:
        interrupted = True
    if preview is not None and last_depth is not None:
        write_preview_png(preview, last_depth, config.capture.max_depth_m)
    return CaptureSummary(
        session=session_path,
        recording=name,
        kind=kind,
        frames=n,
        duration_s=time.monotonic() - start,
        dropped_frames=int(src.dropped_frames),
        interrupted=interrupted,
        created_session=created,
        preview=preview if last_depth is not None else None,
    )
