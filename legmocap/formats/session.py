"""The session file: one subject's raw depth recordings in HDF5 (layout: docs/session-format.md).

Writing streams frame by frame and survives a crash: each recording is written in HDF5's
single-writer/multiple-reader (SWMR) mode and flushed at least every
``FLUSH_INTERVAL_S``, so a writer killed at any moment (even by SIGKILL) leaves a file
whose frames up to the last flush are readable. Between recordings the file is closed, so
it is a clean HDF5 file whenever no recording is being streamed. Recordings are never
modified after they are closed; adding a recording never touches the others::

    with create_session(path, sensor, subject_id="S01") as s:
        with s.add_recording("background", kind="background", fps=30.0) as rec:
            for frame in frames:
                rec.append(frame)
    with append_to_session(path) as s: ...
    with open_session(path) as session:
        session.trials["trial1"].read_depth(0, 10)      # (10, 424, 512) uint16
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from legmocap import __version__
from legmocap.errors import FormatError
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.sensor import DepthFrame, SensorInfo

__all__ = [
    "FORMAT_VERSION",
    "SUPPORTED_VERSIONS",
    "RECORDING_KINDS",
    "FLUSH_INTERVAL_S",
    "create_session",
    "append_to_session",
    "open_session",
    "recover_session",
    "SessionWriter",
    "RecordingWriter",
    "Session",
    "Recording",
]

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
RECORDING_KINDS = ("trial", "background", "scan")
#: a streaming writer flushes to the file at least this often (seconds)
FLUSH_INTERVAL_S = 0.25
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]{0,99}$")
_RAW_CHUNK = 1 << 16


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _open_h5(path: Path, mode: str) -> h5py.File:
    try:
        return h5py.File(path, mode, libver="latest")
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except FileExistsError:
        raise FormatError(f"{path}: exists already (refusing to overwrite)") from None
    except OSError as exc:
        text = str(exc)
        if "already open for write" in text:
            raise FormatError(
                f"{path}: session was not closed cleanly (a writer crashed or is still "
                "writing); it can be read, or copied with recover_session, but not appended to"
            ) from None
        if "signature" in text or "not an HDF5" in text.lower():
            raise FormatError(f"{path}: not an HDF5 file") from None
        raise FormatError(f"{path}: cannot open HDF5 file ({text})") from None


# --------------------------------------------------------------------------- writing


def create_session(
    path: str | Path,
    sensor: SensorInfo,
    *,
    subject_id: str = "",
    notes: str = "",
    body_mass_kg: float | None = None,
    compression_level: int = 4,
) -> SessionWriter:
    """Create a new session file (error if it exists) and return its writer.

    Parameters
    ----------
    path : the new ``.h5`` file.
    sensor : the depth sensor (intrinsics with distortion and depth scale).
    subject_id, notes : free text stored as root attributes.
    body_mass_kg : the subject's mass, or None when unknown (stored as NaN).
    compression_level : gzip level 0-9 of depth and IR frames
        (``CaptureConfig.compression_level``).
    """
    path = Path(path)
    if body_mass_kg is not None and not (math.isfinite(body_mass_kg) and body_mass_kg > 0):
        raise FormatError(f"{path}: body mass must be a positive number, got {body_mass_kg}")
    if path.exists():
        raise FormatError(f"{path}: exists already (refusing to overwrite)")
    if not path.parent.exists():
        raise FormatError(f"{path.parent}: output folder does not exist")
    with _open_h5(path, "w-") as f:
        f.attrs["legmocap_kind"] = "session"
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["legmocap_version"] = __version__
        f.attrs["created_utc"] = _utc_now()
        f.attrs["subject_id"] = str(subject_id)
        f.attrs["notes"] = str(notes)
        f.attrs["body_mass_kg"] = float("nan") if body_mass_kg is None else float(body_mass_kg)
        _write_sensor(f.create_group("sensor"), sensor)
        f.create_group("sensor/blobs")
        f.create_group("recordings")
    return SessionWriter(path, compression_level=compression_level)


def append_to_session(path: str | Path, *, compression_level: int = 4) -> SessionWriter:
    """A writer that adds recordings (or sensor blobs) to an existing, valid session."""
    path = Path(path)
    with open_session(path) as session:
        if not session.closed_cleanly:
            raise FormatError(
                f"{path}: session was not closed cleanly (a writer crashed or is still "
                "writing); it can be read, or copied with recover_session, but not appended to"
            )
    return SessionWriter(path, compression_level=compression_level)


def recover_session(path: str | Path, out_path: str | Path) -> Path:
    """Copy a session that was not closed cleanly into a new, clean file (atomically).

    Every recording is copied unchanged; an interrupted recording keeps ``complete``
    False and gets ``n_frames`` (the readable frames) and ``recovered_utc``. The new file
    can be appended to; ``path`` is only read.
    """
    from legmocap.formats.atomic import atomic_path

    path, out_path = Path(path), Path(out_path)
    with open_session(path) as session, atomic_path(out_path, overwrite=False) as tmp:
        src = session._f
        with h5py.File(tmp, "w-", libver="latest") as dst:
            dst.attrs.update(dict(src.attrs))
            src.copy(src["sensor"], dst, "sensor")
            dst.create_group("recordings")
            for name, rec in session.recordings.items():
                src.copy(src["recordings"][name], dst["recordings"], name)
                if not rec.complete:
                    g = dst["recordings"][name]
                    for key in ("depth", "times_s", "sequence", "ir", "raw_end"):
                        if key in g:
                            g[key].resize(rec.n_frames, axis=0)
                    g.attrs["n_frames"] = np.int64(rec.n_frames)
                    g.attrs["recovered_utc"] = _utc_now()
    return out_path


def _write_sensor(g: h5py.Group, sensor: SensorInfo) -> None:
    g.attrs["model"] = str(sensor.model)
    g.attrs["serial"] = str(sensor.serial)
    g.attrs["firmware"] = str(sensor.firmware)
    # bytes (e.g. Kinect v2 P0 tables) belong in sensor blobs (add_sensor_blob), not here
    plain = {k: v for k, v in sensor.extra.items() if not isinstance(v, bytes | bytearray)}
    g.attrs["extra_json"] = json.dumps(plain, sort_keys=True, default=str)
    k = sensor.intrinsics
    d = g.create_group("depth_intrinsics")
    d.attrs["width"] = np.int64(k.width)
    d.attrs["height"] = np.int64(k.height)
    d.attrs["camera_matrix"] = k.matrix
    d.attrs["distortion"] = np.asarray(k.distortion, dtype=np.float64)
    d.attrs["depth_scale"] = float(k.depth_scale)


class SessionWriter:
    """Adds recordings and sensor blobs to a session file.

    The file is open only while something is written; a recording streams in SWMR mode.
    Use as a context manager (``create_session``/``append_to_session`` return one).
    """

    def __init__(self, path: Path, *, compression_level: int = 4) -> None:
        if not 0 <= int(compression_level) <= 9:
            raise FormatError(f"{path}: compression level must be 0-9, got {compression_level}")
        self.path = Path(path)
        self.compression_level = int(compression_level)
        self._active: RecordingWriter | None = None
        with _open_h5(self.path, "r") as f:
            d = f["sensor/depth_intrinsics"].attrs
            self.frame_shape = (int(d["height"]), int(d["width"]))

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._active is not None:
            self._active.close()

    def add_recording(
        self,
        name: str,
        kind: str = "trial",
        fps: float = 30.0,
        with_ir: bool = False,
        with_raw: bool = False,
        *,
        discard_on_error: bool = False,
    ) -> RecordingWriter:
        """Start a new recording; its frames are streamed with ``append``.

        A name that exists is an error, as is a second background recording. With
        ``discard_on_error`` an exception inside the ``with`` block deletes the partial
        recording (used by imports); otherwise it is kept and marked incomplete, except
        after KeyboardInterrupt (Ctrl-C ends a capture), which closes it normally with
        the attribute ``stopped_by = "interrupt"``.
        """
        if self._active is not None:
            raise FormatError(f"{self.path}: recording {self._active.name!r} is still open")
        if not isinstance(name, str) or not _NAME.match(name):
            raise FormatError(
                f"{self.path}: invalid recording name {name!r} "
                "(letters, digits, _ . + - ; at most 100 characters)"
            )
        if kind not in RECORDING_KINDS:
            raise FormatError(
                f"{self.path}: recording kind must be one of {', '.join(RECORDING_KINDS)}, "
                f"got {kind!r}"
            )
        if not (math.isfinite(fps) and fps > 0):
            raise FormatError(f"{self.path}: frame rate must be positive, got {fps}")
        f = _open_h5(self.path, "r+")
        try:
            recs = f["recordings"]
            if name in recs:
                raise FormatError(f"{self.path}: recording {name!r} exists already")
            if kind == "background" and any(
                r.attrs.get("kind") == "background" for r in recs.values()
            ):
                raise FormatError(f"{self.path}: session has a background recording already")
            g = recs.create_group(name)
            g.attrs["kind"] = kind
            g.attrs["fps"] = float(fps)
            g.attrs["created_utc"] = _utc_now()
            g.attrs["complete"] = False
            g.attrs["with_ir"] = bool(with_ir)
            g.attrs["with_raw"] = bool(with_raw)
            h, w = self.frame_shape
            frame_opts: dict[str, Any] = {"chunks": (1, h, w)}
            if self.compression_level > 0:
                frame_opts.update(
                    compression="gzip", compression_opts=self.compression_level, shuffle=True
                )
            g.create_dataset("depth", (0, h, w), np.uint16, maxshape=(None, h, w), **frame_opts)
            g.create_dataset("times_s", (0,), np.float64, maxshape=(None,), chunks=(1024,))
            g.create_dataset("sequence", (0,), np.int64, maxshape=(None,), chunks=(1024,))
            if with_ir:
                g.create_dataset("ir", (0, h, w), np.float32, maxshape=(None, h, w), **frame_opts)
            if with_raw:
                g.create_dataset(
                    "raw_bytes", (0,), np.uint8, maxshape=(None,), chunks=(_RAW_CHUNK,)
                )
                g.create_dataset("raw_end", (0,), np.int64, maxshape=(None,), chunks=(1024,))
            f.flush()
            f.swmr_mode = True
        except BaseException:
            f.close()
            raise
        self._active = RecordingWriter(self, f, name, kind, with_ir, with_raw, discard_on_error)
        return self._active

    def add_sensor_blob(self, name: str, data: bytes) -> None:
        """Store opaque sensor bytes (e.g. Kinect v2 P0 tables) as ``/sensor/blobs/<name>``."""
        if self._active is not None:
            raise FormatError(f"{self.path}: cannot add a blob while a recording is open")
        if not isinstance(name, str) or not _NAME.match(name):
            raise FormatError(f"{self.path}: invalid blob name {name!r}")
        with _open_h5(self.path, "r+") as f:
            blobs = f.require_group("sensor/blobs")
            if name in blobs:
                raise FormatError(f"{self.path}: sensor blob {name!r} exists already")
            blobs.create_dataset(name, data=np.frombuffer(bytes(data), dtype=np.uint8))

    def _finished(self) -> None:
        self._active = None


class RecordingWriter:
    """Streams frames of one recording (from :meth:`SessionWriter.add_recording`).

    ``attrs`` (str -> JSON-able scalar) are stored on the recording when it closes,
    e.g. ``rec.attrs["dropped_frames"] = 3``.
    """

    def __init__(
        self,
        session: SessionWriter,
        f: h5py.File,
        name: str,
        kind: str,
        with_ir: bool,
        with_raw: bool,
        discard_on_error: bool,
    ) -> None:
        self._session = session
        self._f: h5py.File | None = f
        self.name = name
        self.kind = kind
        self.with_ir = with_ir
        self.with_raw = with_raw
        self.discard_on_error = discard_on_error
        self.attrs: dict[str, Any] = {}
        self.n_frames = 0
        self._g = f["recordings"][name]
        self._raw_size = 0
        self._last_time: float | None = None
        self._last_flush = time.monotonic()
        self._sha = hashlib.sha256()
        # frames are flushed within FLUSH_INTERVAL_S even when the source stalls
        self._lock = threading.Lock()
        self._dirty = False
        self._stop = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_loop, name=f"legmocap-flush-{name}", daemon=True
        )
        self._flusher.start()

    def _flush_loop(self) -> None:
        while not self._stop.wait(FLUSH_INTERVAL_S):
            with self._lock:
                if self._f is None or not self._dirty:
                    continue
                if time.monotonic() - self._last_flush < FLUSH_INTERVAL_S:
                    continue
                try:
                    self._f.flush()
                except (OSError, RuntimeError, ValueError) as exc:  # pragma: no cover
                    log.warning("%s: background flush failed: %s", self.path, exc)
                    continue
                self._dirty = False
                self._last_flush = time.monotonic()

    def _stop_flusher(self) -> None:
        self._stop.set()
        if self._flusher.is_alive() and self._flusher is not threading.current_thread():
            self._flusher.join()

    @property
    def path(self) -> Path:
        return self._session.path

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        elif self.discard_on_error:
            self._discard()
        elif exc_type is KeyboardInterrupt:  # Ctrl-C ends a capture: its frames are good
            self.attrs["stopped_by"] = "interrupt"
            self.close()
        else:
            self.close(error=f"{getattr(exc_type, '__name__', exc_type)}: {exc}")

    def append(self, frame: DepthFrame) -> None:
        """Write one frame (depth (H, W) uint16; IR and raw bytes when the recording has them)."""
        if self._f is None:
            raise FormatError(f"{self.path}: recording {self.name!r} is closed")
        where = f"{self.path}: recording {self.name!r} frame {self.n_frames}"
        depth = np.asarray(frame.depth)
        if depth.dtype != np.uint16:
            raise FormatError(f"{where}: depth must be uint16, got {depth.dtype}")
        if depth.shape != self._session.frame_shape:
            raise FormatError(
                f"{where}: depth shape {depth.shape} != sensor {self._session.frame_shape}"
            )
        t = float(frame.timestamp_s)
        if not math.isfinite(t):
            raise FormatError(f"{where}: timestamp is not finite")
        if self._last_time is not None and t <= self._last_time:
            raise FormatError(
                f"{where}: timestamp {t:.6f} s is not after the previous {self._last_time:.6f} s"
            )
        if self.with_ir:
            if frame.ir is None or np.shape(frame.ir) != depth.shape:
                raise FormatError(f"{where}: recording has IR but the frame has no matching IR")
        with self._lock:
            self._write(frame, np.ascontiguousarray(depth), t)

    def _write(self, frame: DepthFrame, depth: np.ndarray, t: float) -> None:
        assert self._f is not None
        i = self.n_frames
        g = self._g
        g["depth"].resize(i + 1, axis=0)
        g["depth"][i] = depth
        if self.with_ir:
            g["ir"].resize(i + 1, axis=0)
            g["ir"][i] = np.asarray(frame.ir, dtype=np.float32)
        if self.with_raw:
            raw = np.frombuffer(frame.raw or b"", dtype=np.uint8)
            if len(raw):
                g["raw_bytes"].resize(self._raw_size + len(raw), axis=0)
                g["raw_bytes"][self._raw_size :] = raw
                self._raw_size += len(raw)
            g["raw_end"].resize(i + 1, axis=0)
            g["raw_end"][i] = self._raw_size
        g["sequence"].resize(i + 1, axis=0)
        g["sequence"][i] = int(frame.sequence)
        # times_s last: a frame counts once its timestamp is written
        g["times_s"].resize(i + 1, axis=0)
        g["times_s"][i] = t
        self._sha.update(depth.astype("<u2", copy=False).tobytes())
        self.n_frames = i + 1
        self._last_time = t
        self._dirty = True
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_INTERVAL_S:
            self._f.flush()
            self._dirty = False
            self._last_flush = now

    def close(self, error: str | None = None) -> None:
        """End the recording: mark it complete (or record the error that stopped it)."""
        self._stop_flusher()
        if self._f is None:
            return
        with self._lock:
            self._f.flush()
            self._f.close()
            self._f = None
        with _open_h5(self.path, "r+") as f:
            g = f["recordings"][self.name]
            g.attrs["n_frames"] = np.int64(self.n_frames)
            g.attrs["closed_utc"] = _utc_now()
            g.attrs["depth_sha256"] = self._sha.hexdigest()
            for key, value in self.attrs.items():
                g.attrs[str(key)] = value
            if error is None:
                g.attrs["complete"] = True
            else:
                g.attrs["error"] = error[:500]
        self._session._finished()

    def _discard(self) -> None:
        self._stop_flusher()
        if self._f is not None:
            self._f.close()
            self._f = None
            with _open_h5(self.path, "r+") as f:
                del f["recordings"][self.name]
        self._session._finished()


# --------------------------------------------------------------------------- reading


class Recording:
    """One recording of an open session (read-only).

    times_s : (T,) float64 seconds since the recording started; ``depth(i)`` (H, W) uint16.
    ``complete`` is False when the writer stopped before closing the recording (crash);
    its frames up to the last flush are still readable.
    """

    def __init__(self, group: h5py.Group, path: Path, n_frames: int) -> None:
        self._g = group
        self.path = path
        self.name = group.name.rsplit("/", 1)[-1]
        a = group.attrs
        self.kind = str(a["kind"])
        self.fps = float(a["fps"])
        self.complete = bool(a["complete"])
        self.created_utc = str(a.get("created_utc", ""))
        self.error = str(a["error"]) if "error" in a else None
        self.has_ir = "ir" in group
        self.has_raw = "raw_bytes" in group
        self.n_frames = n_frames
        self.attrs = {k: _plain(v) for k, v in a.items()}
        self._times = np.asarray(group["times_s"][:n_frames], dtype=np.float64)
        self.times_s.setflags(write=False)

    @property
    def times_s(self) -> np.ndarray:
        return self._times

    @property
    def frame_shape(self) -> tuple[int, int]:
        return tuple(self._g["depth"].shape[1:])  # type: ignore[return-value]

    @property
    def duration_s(self) -> float:
        return float(self._times[-1] - self._times[0]) if self.n_frames > 1 else 0.0

    @property
    def measured_fps(self) -> float:
        """Frame rate from the median time step (nan for fewer than two frames)."""
        if self.n_frames < 2:
            return float("nan")
        return float(1.0 / np.median(np.diff(self._times)))

    @property
    def sequence(self) -> np.ndarray:
        return np.asarray(self._g["sequence"][: self.n_frames])

    def _check(self, i: int) -> int:
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"{self.path}: recording {self.name!r} has {self.n_frames} frames")
        return i % self.n_frames

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i``: (H, W) uint16 depth units (0 = no reading)."""
        return self._g["depth"][self._check(i)]

    def read_depth(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``start:stop``: (n, H, W) uint16."""
        start, stop, _ = slice(start, stop).indices(self.n_frames)
        return self._g["depth"][start : max(start, stop)]

    def ir(self, i: int) -> np.ndarray | None:
        """IR amplitude of frame ``i`` (H, W) float32, or None."""
        return self._g["ir"][self._check(i)] if self.has_ir else None

    def raw(self, i: int) -> bytes | None:
        """The undecoded sensor bytes of frame ``i``, or None when not recorded."""
        if not self.has_raw:
            return None
        i = self._check(i)
        end = self._g["raw_end"]
        start = int(end[i - 1]) if i > 0 else 0
        return self._g["raw_bytes"][start : int(end[i])].tobytes()

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[DepthFrame]:
        """Frames ``start:stop`` as :class:`DepthFrame` (depth, time, sequence, IR, raw)."""
        start, stop, _ = slice(start, stop).indices(self.n_frames)
        seq = self._g["sequence"]
        for i in range(start, stop):
            yield DepthFrame(
                depth=self._g["depth"][i],
                timestamp_s=float(self._times[i]),
                sequence=int(seq[i]),
                ir=self.ir(i),
                raw=self.raw(i),
            )

    def verify(self) -> bool:
        """Recompute the depth checksum stored at close (False when it differs)."""
        expected = self.attrs.get("depth_sha256")
        if expected is None:
            return False
        sha = hashlib.sha256()
        for i in range(self.n_frames):
            sha.update(self.depth(i).astype("<u2", copy=False).tobytes())
        return sha.hexdigest() == expected

    def __repr__(self) -> str:
        return f"Recording({self.name!r}, kind={self.kind!r}, n_frames={self.n_frames})"


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return v


class Session:
    """A session file opened read-only and validated (from :func:`open_session`)."""

    def __init__(self, f: h5py.File, path: Path, closed_cleanly: bool) -> None:
        self._f = f
        self.path = path
        self.closed_cleanly = closed_cleanly
        self.warnings: list[str] = []
        if not closed_cleanly:
            self.warnings.append(
                "file was not closed cleanly (a writer crashed or is still writing)"
            )
        a = f.attrs
        self.format_version = int(a["format_version"])
        self.legmocap_version = str(a.get("legmocap_version", ""))
        self.created_utc = str(a.get("created_utc", ""))
        self.subject_id = str(a.get("subject_id", ""))
        self.notes = str(a.get("notes", ""))
        mass = float(a.get("body_mass_kg", float("nan")))
        self.body_mass_kg: float | None = mass if math.isfinite(mass) else None
        self.sensor = _read_sensor(f["sensor"], path)
        self.recordings: dict[str, Recording] = {}
        for name, g in f["recordings"].items():
            self.recordings[name] = _open_recording(g, path, self.sensor, self.warnings)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.sensor.intrinsics

    @property
    def trials(self) -> dict[str, Recording]:
        return {n: r for n, r in self.recordings.items() if r.kind == "trial"}

    @property
    def scans(self) -> dict[str, Recording]:
        return {n: r for n, r in self.recordings.items() if r.kind == "scan"}

    @property
    def background(self) -> Recording | None:
        return next((r for r in self.recordings.values() if r.kind == "background"), None)

    @property
    def sensor_blobs(self) -> dict[str, bytes]:
        blobs = self._f["sensor"].get("blobs", {})
        return {name: np.asarray(d[()]).tobytes() for name, d in blobs.items()}

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Session({str(self.path)!r}, recordings={list(self.recordings)})"


def open_session(path: str | Path) -> Session:
    """Open a session file read-only and validate its layout and version.

    A file whose writer was killed is opened too (``closed_cleanly`` False, a warning in
    ``warnings``); its unfinished recording has ``complete`` False.

    Raises
    ------
    FormatError
        naming the file and what is wrong: not HDF5, not a session, unknown format
        version, missing group or attribute, wrong dtype or shape, frame count mismatch,
        timestamps not increasing.
    """
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: file not found")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a session file")
    closed_cleanly = True
    try:
        f = _open_read(path)
    except OSError as exc:
        if "already open for write" not in str(exc):
            if "signature" in str(exc):
                raise FormatError(f"{path}: not an HDF5 file") from None
            raise FormatError(f"{path}: cannot open HDF5 file ({exc})") from None
        try:
            f = _open_read(path, libver="latest", swmr=True)
        except OSError as exc2:
            raise FormatError(
                f"{path}: was not closed cleanly and cannot be recovered ({exc2})"
            ) from None
        closed_cleanly = False
    try:
        _validate_root(f, path)
        return Session(f, path, closed_cleanly)
    except FormatError:
        f.close()
        raise
    except (KeyError, ValueError, TypeError, OSError) as exc:
        f.close()
        raise FormatError(f"{path}: malformed session file ({exc})") from None


def _open_read(path: Path, **options: Any) -> h5py.File:
    """Open read-only; retry without HDF5 file locking where the file system lacks it (NFS)."""
    try:
        return h5py.File(path, "r", **options)
    except OSError as exc:
        if "lock" not in str(exc).lower():
            raise
        log.debug("%s: file locking unavailable (%s); opening without it", path, exc)
        return h5py.File(path, "r", locking=False, **options)


def _need(obj: h5py.Group, key: str, path: Path, what: str = "group") -> Any:
    if key not in obj:
        raise FormatError(f"{path}: missing {what} {obj.name.rstrip('/')}/{key}")
    item = obj[key]
    if what == "group" and not isinstance(item, h5py.Group):
        raise FormatError(f"{path}: {item.name} is not a group")
    if what == "dataset" and not isinstance(item, h5py.Dataset):
        raise FormatError(f"{path}: {item.name} is not a dataset")
    return item


def _need_attr(obj: h5py.HLObject, key: str, path: Path) -> Any:
    if key not in obj.attrs:
        raise FormatError(f"{path}: {obj.name} lacks attribute {key!r}")
    return obj.attrs[key]


def _validate_root(f: h5py.File, path: Path) -> None:
    kind = f.attrs.get("legmocap_kind")
    if kind is None:
        raise FormatError(f"{path}: not a legmocap file (no legmocap_kind attribute)")
    if _plain(kind) != "session":
        raise FormatError(f"{path}: is a legmocap {_plain(kind)} file, not a session")
    version = _need_attr(f, "format_version", path)
    try:
        version = int(version)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: format_version {version!r} is not an integer") from None
    if version not in SUPPORTED_VERSIONS:
        raise FormatError(
            f"{path}: unknown session format version {version} (this legmocap "
            f"{__version__} reads {', '.join(map(str, SUPPORTED_VERSIONS))})"
        )
    _need(f, "sensor", path)
    _need(f, "recordings", path)


def _read_sensor(g: h5py.Group, path: Path) -> SensorInfo:
    d = _need(g, "depth_intrinsics", path)
    try:
        width = int(_need_attr(d, "width", path))
        height = int(_need_attr(d, "height", path))
        k = np.asarray(_need_attr(d, "camera_matrix", path), dtype=np.float64)
        dist = np.asarray(_need_attr(d, "distortion", path), dtype=np.float64)
        scale = float(_need_attr(d, "depth_scale", path))
    except (TypeError, ValueError) as exc:
        raise FormatError(f"{path}: {d.name} has a malformed attribute ({exc})") from None
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise FormatError(f"{path}: {d.name} camera_matrix must be a finite (3, 3) matrix")
    if dist.shape != (5,):
        raise FormatError(f"{path}: {d.name} distortion must have 5 values, has {dist.shape}")
    if width <= 0 or height <= 0 or not scale > 0:
        raise FormatError(f"{path}: {d.name} width, height and depth_scale must be positive")
    intrinsics = CameraIntrinsics(
        width=width,
        height=height,
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]),
        cy=float(k[1, 2]),
        distortion=tuple(float(x) for x in dist),  # type: ignore[arg-type]
        depth_scale=scale,
    )
    try:
        extra = json.loads(str(g.attrs.get("extra_json", "{}")))
    except json.JSONDecodeError:
        raise FormatError(f"{path}: /sensor extra_json is not valid JSON") from None
    return SensorInfo(
        model=str(_need_attr(g, "model", path)),
        serial=str(_need_attr(g, "serial", path)),
        intrinsics=intrinsics,
        firmware=str(g.attrs.get("firmware", "")),
        extra=extra,
    )


def _open_recording(
    g: h5py.Group, path: Path, sensor: SensorInfo, warnings: list[str]
) -> Recording:
    if not isinstance(g, h5py.Group):
        raise FormatError(f"{path}: {g.name} is not a group")
    kind = _plain(_need_attr(g, "kind", path))
    if kind not in RECORDING_KINDS:
        raise FormatError(f"{path}: {g.name} has unknown kind {kind!r}")
    fps = float(_need_attr(g, "fps", path))
    if not (math.isfinite(fps) and fps > 0):
        raise FormatError(f"{path}: {g.name} fps must be positive, got {fps}")
    complete = bool(_need_attr(g, "complete", path))
    h, w = sensor.intrinsics.height, sensor.intrinsics.width
    depth = _need(g, "depth", path, "dataset")
    if depth.dtype != np.uint16:
        raise FormatError(f"{path}: {depth.name} has dtype {depth.dtype}, expected uint16")
    if depth.ndim != 3 or depth.shape[1:] != (h, w):
        raise FormatError(
            f"{path}: {depth.name} has shape {depth.shape}, expected (T, {h}, {w}) "
            "as the sensor intrinsics say"
        )
    lengths = {"depth": depth.shape[0]}
    for key, dtype in (("times_s", np.float64), ("sequence", np.int64)):
        ds = _need(g, key, path, "dataset")
        if ds.dtype != dtype or ds.ndim != 1:
            raise FormatError(
                f"{path}: {ds.name} has dtype {ds.dtype} shape {ds.shape}, "
                f"expected {np.dtype(dtype)} (T,)"
            )
        lengths[key] = ds.shape[0]
    if "ir" in g:
        ir = g["ir"]
        if ir.dtype != np.float32 or ir.shape[1:] != (h, w):
            raise FormatError(
                f"{path}: {ir.name} has dtype {ir.dtype} shape {ir.shape}, "
                f"expected float32 (T, {h}, {w})"
            )
        lengths["ir"] = ir.shape[0]
    if "raw_bytes" in g:
        end = _need(g, "raw_end", path, "dataset")
        lengths["raw_end"] = end.shape[0]
    if complete:
        n_attr = int(_need_attr(g, "n_frames", path))
        bad = {k: v for k, v in lengths.items() if v != n_attr}
        if bad:
            key, value = next(iter(bad.items()))
            raise FormatError(
                f"{path}: {g.name} frame count mismatch: n_frames is {n_attr} but {key} has {value}"
            )
        n = n_attr
    else:
        n = min(lengths.values())
        why = f" ({_plain(g.attrs['error'])})" if "error" in g.attrs else ""
        warnings.append(f"recording {g.name.rsplit('/', 1)[-1]!r} is incomplete{why}: {n} frames")
    times = np.asarray(g["times_s"][:n])
    if not np.all(np.isfinite(times)):
        raise FormatError(f"{path}: {g.name}/times_s has non-finite timestamps")
    steps = np.diff(times)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise FormatError(
            f"{path}: {g.name}/times_s not increasing at frame {i} "
            f"({times[i - 1]:.6f} s then {times[i]:.6f} s)"
        )
    return Recording(g, path, n)
