"""Raw Kinect v2 recordings in libfreenect2's replay layout, and their replay source.

A folder holds one file per frame, ``<timestamp>_<timestamp>_<sequence>.depth`` with the
10 undecoded sub-images (2,984,960 bytes, footers removed), exactly what libfreenect2's
``Freenect2Replay`` reads (its header documents ``<prefix>_<timestamp>_<sequence>``
while its parser takes the timestamp before the first underscore; repeating the
timestamp as the prefix satisfies both). Beside the frames are the sensor's command
responses, byte for byte, so the frames can be decoded again later::

    p0_tables.bin      READ_DATA_PAGE 2 (1,302,572 bytes)
    depth_params.bin   READ_DATA_PAGE 3
    color_params.bin   READ_DATA_PAGE 4        (optional)
    firmware.bin       READ_FIRMWARE_VERSIONS  (optional)
    serial.bin         READ_DATA_PAGE 1        (optional)
    hardware_info.bin  READ_HARDWARE_INFO      (optional)

``--source kinect2-raw:DIR`` opens such a folder (:func:`open_raw_replay_source`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from legmocap.capture.kinect2.decoder import DecoderParams, DepthDecoder
from legmocap.capture.kinect2.protocol import (
    ProtocolError,
    parse_depth_params,
    parse_firmware_versions,
    parse_p0_tables,
    parse_serial,
)
from legmocap.capture.kinect2.stream import FRAME_BYTES, TIMESTAMP_TICK_S, RawDepthFrame
from legmocap.config import CaptureConfig, Config
from legmocap.errors import CaptureError, FormatError
from legmocap.formats.atomic import atomic_path
from legmocap.sensor import DepthFrame, SensorInfo

__all__ = [
    "BLOB_FILES",
    "write_raw_folder",
    "write_raw_frame",
    "read_raw_blobs",
    "list_raw_frames",
    "decoder_from_blobs",
    "decoder_params_from_config",
    "sensor_info_from_blobs",
    "split_sensor_blobs",
    "RawReplaySource",
    "open_raw_replay_source",
]

log = logging.getLogger(__name__)

#: SensorInfo.extra / session blob name -> file name in a raw folder
BLOB_FILES = {
    "kinect2_p0_tables": "p0_tables.bin",
    "kinect2_depth_params": "depth_params.bin",
    "kinect2_color_params": "color_params.bin",
    "kinect2_firmware": "firmware.bin",
    "kinect2_serial": "serial.bin",
    "kinect2_hardware_info": "hardware_info.bin",
}
_REQUIRED = ("kinect2_p0_tables", "kinect2_depth_params")
_NAME = re.compile(r"^(?:.*_)?(\d+)_(\d+)\.depth$")


def write_raw_frame(folder: str | Path, frame: RawDepthFrame) -> Path:
    """Write one frame file (atomically) and return its path."""
    folder = Path(folder)
    if len(frame.data) != FRAME_BYTES:
        raise CaptureError(f"raw frame of {len(frame.data)} bytes, expected {FRAME_BYTES}")
    ts = max(int(frame.timestamp), 1)  # libfreenect2 rejects timestamp 0
    path = folder / f"{ts}_{ts}_{int(frame.sequence)}.depth"
    with atomic_path(path) as tmp:
        tmp.write_bytes(frame.data)
    return path


def write_raw_folder(
    folder: str | Path, blobs: dict[str, bytes], frames: Iterable[RawDepthFrame] = ()
) -> int:
    """Write the response files of ``blobs`` (names of :data:`BLOB_FILES`) and the frames.

    The folder is created if needed; returns the number of frames written.
    """
    folder = Path(folder)
    missing = [k for k in _REQUIRED if k not in blobs]
    if missing:
        raise CaptureError(f"{folder}: cannot write a raw recording without {missing[0]}")
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in blobs.items():
        if name in BLOB_FILES:
            with atomic_path(folder / BLOB_FILES[name]) as tmp:
                tmp.write_bytes(bytes(data))
    n = 0
    for frame in frames:
        write_raw_frame(folder, frame)
        n += 1
    return n


def read_raw_blobs(folder: str | Path) -> dict[str, bytes]:
    """The response files present in ``folder`` (P0 tables and depth parameters required)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: raw Kinect v2 folder not found")
    blobs = {}
    for name, file in BLOB_FILES.items():
        if (folder / file).is_file():
            blobs[name] = (folder / file).read_bytes()
    for name in _REQUIRED:
        if name not in blobs:
            raise FormatError(f"{folder}: {BLOB_FILES[name]} is missing (needed to decode)")
    return blobs


def list_raw_frames(folder: str | Path) -> list[tuple[int, int, Path]]:
    """``(sequence, timestamp, path)`` of every ``.depth`` file, by sequence."""
    out = []
    for path in Path(folder).glob("*.depth"):
        m = _NAME.match(path.name)
        if m is None:
            log.warning("%s: not a <prefix>_<timestamp>_<sequence>.depth name; skipped", path)
            continue
        out.append((int(m.group(2)), int(m.group(1)), path))
    return sorted(out)


def decoder_params_from_config(capture: CaptureConfig, **options: Any) -> DecoderParams:
    """Decoder switches from ``[capture]``; ``table_rows`` / ``mirror`` options override."""
    return DecoderParams(
        min_depth_mm=capture.min_depth_m * 1000.0,
        max_depth_mm=capture.max_depth_m * 1000.0,
        bilateral_filter=capture.bilateral_filter,
        edge_aware_filter=capture.edge_aware_filter,
        table_rows=options.get("table_rows") or getattr(capture, "kinect2_table_rows", "output"),
        mirror=bool(options.get("mirror", getattr(capture, "kinect2_mirror", False))),
    )


def decoder_from_blobs(
    blobs: dict[str, bytes], params: DecoderParams | None = None, *, backend: str = "auto"
) -> DepthDecoder:
    """A decoder from the sensor's depth-parameter and P0 responses."""
    try:
        depth_params = parse_depth_params(blobs["kinect2_depth_params"])
        p0 = parse_p0_tables(blobs["kinect2_p0_tables"])
    except KeyError as exc:
        raise CaptureError(f"cannot decode Kinect v2 raw frames without {exc.args[0]}") from None
    return DepthDecoder(depth_params, p0.tables, params, backend=backend)


def sensor_info_from_blobs(
    blobs: dict[str, bytes], decoder: DepthDecoder, model: str = "Kinect v2"
) -> SensorInfo:
    serial = parse_serial(blobs["kinect2_serial"]) if "kinect2_serial" in blobs else ""
    firmware = ""
    if "kinect2_firmware" in blobs:
        firmware = parse_firmware_versions(blobs["kinect2_firmware"]).main
    extra = dict(blobs)
    extra["kinect2_table_rows"] = decoder.params.table_rows
    extra["kinect2_mirror"] = decoder.params.mirror
    return SensorInfo(model, serial, decoder.intrinsics, firmware, extra)


def split_sensor_blobs(sensor: SensorInfo) -> tuple[SensorInfo, dict[str, bytes]]:
    """(sensor without the bytes in ``extra``, the bytes): for session writers that keep
    ``extra`` as JSON and the responses as blobs (``add_sensor_blob``)."""
    import dataclasses

    blobs = {k: bytes(v) for k, v in sensor.extra.items() if isinstance(v, bytes | bytearray)}
    rest = {k: v for k, v in sensor.extra.items() if k not in blobs}
    return dataclasses.replace(sensor, extra=rest), blobs


class RawReplaySource:
    """A :class:`~legmocap.sensor.DepthSource` decoding a raw folder frame by frame.

    Times are seconds since the first frame, from the sensor timestamps (0.125 ms).
    ``dropped_frames`` counts sequence numbers missing between the files.
    """

    def __init__(
        self,
        folder: str | Path,
        config: Config,
        *,
        raw: bool = False,
        with_ir: bool = True,
        backend: str = "auto",
        **options: Any,
    ) -> None:
        self.folder = Path(folder)
        blobs = read_raw_blobs(self.folder)
        self._files = list_raw_frames(self.folder)
        if not self._files:
            raise FormatError(f"{self.folder}: no .depth frames")
        try:
            self.decoder = decoder_from_blobs(
                blobs, decoder_params_from_config(config.capture, **options), backend=backend
            )
        except ProtocolError as exc:
            raise FormatError(f"{self.folder}: {exc}") from None
        self.sensor = sensor_info_from_blobs(blobs, self.decoder, "Kinect v2 (raw replay)")
        self.raw = raw
        self.with_ir = with_ir
        self._dropped = 0

    def __enter__(self) -> RawReplaySource:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def dropped_frames(self) -> int:
        return self._dropped

    @property
    def provides_raw(self) -> bool:
        """Frames carry ``raw`` bytes (``raw=True``)."""
        return self.raw

    def __len__(self) -> int:
        return len(self._files)

    def frames(self) -> Iterator[DepthFrame]:
        t0 = self._files[0][1]
        last = None
        for seq, ts, path in self._files:
            data = path.read_bytes()
            if len(data) != FRAME_BYTES:
                raise FormatError(f"{path}: {len(data)} bytes, a raw frame has {FRAME_BYTES}")
            if last is not None and seq > last + 1:
                self._dropped += seq - last - 1
            last = seq
            depth, ir = self.decoder.decode_u16(data)
            yield DepthFrame(
                depth=depth,
                timestamp_s=(ts - t0) * TIMESTAMP_TICK_S,
                sequence=seq,
                ir=ir if self.with_ir else None,
                raw=data if self.raw else None,
            )


def open_raw_replay_source(argument: str | None, config: Config, **options: Any) -> RawReplaySource:
    """``--source kinect2-raw:DIR``: options ``raw``, ``with_ir``, ``backend``,
    ``table_rows`` ("output" | "processing"), ``mirror``."""
    if not argument:
        raise CaptureError("kinect2-raw needs a folder: --source kinect2-raw:DIR")
    return RawReplaySource(argument, config, **options)


def frames_to_array(source: RawReplaySource) -> np.ndarray:
    """All decoded depth frames of a replay, (T, 424, 512) uint16 (small folders only)."""
    return np.stack([f.depth for f in source.frames()])
