"""Kinect v2 USB protocol: command packets, the command transaction and response layouts.

Pure Python over the small :class:`~legmocap.capture.kinect2.transport.Transport`
interface, so everything here runs against a fake device in the tests.

The layouts follow libfreenect2 (``include/internal/libfreenect2/protocol/command.h`` and
``response.h``, ``src/command_transaction.cpp``; Apache-2.0 / GPL-2.0, OpenKinect
contributors) as summarised in ``../shared/research/kinect2-protocol.md`` sections 3-7.
Nothing here has been checked against a real sensor.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass

import numpy as np

from legmocap.errors import CaptureError

__all__ = [
    "VENDOR_ID",
    "PRODUCT_IDS",
    "COMMAND_MAGIC",
    "COMPLETION_MAGIC",
    "Command",
    "ProtocolError",
    "CommandChannel",
    "read_firmware_versions",
    "read_hardware_info",
    "read_serial",
    "read_status",
    "read_depth_params",
    "read_p0_tables",
    "read_color_params",
    "init_streams",
    "set_streaming",
    "set_mode",
    "stop_command",
    "FirmwareVersions",
    "DepthCameraParams",
    "P0Tables",
    "ColorCameraParams",
    "parse_firmware_versions",
    "parse_serial",
    "parse_hardware_info",
    "parse_status",
    "parse_depth_params",
    "parse_p0_tables",
    "parse_color_params",
    "encode_depth_params",
    "encode_p0_tables",
    "UsbControlRequest",
    "set_isoch_delay",
    "set_sel",
    "set_u1_enable",
    "set_u2_enable",
    "set_function_suspend",
]

log = logging.getLogger(__name__)

VENDOR_ID = 0x045E
#: 0x02D8 release sensor, 0x02C4 developer preview
PRODUCT_IDS = (0x02D8, 0x02C4)

COMMAND_MAGIC = 0x06022009
COMPLETION_MAGIC = 0x0A6FE000
COMPLETION_LENGTH = 16

EP_COMMAND_OUT = 0x02
EP_COMMAND_IN = 0x81
EP_DEPTH_ISO = 0x84
CONTROL_INTERFACE = 0
IR_INTERFACE = 1

CMD_READ_FIRMWARE_VERSIONS = 0x02
CMD_INIT_STREAMS = 0x09
CMD_STOP = 0x0A
CMD_READ_HARDWARE_INFO = 0x14
CMD_READ_STATUS = 0x16
CMD_READ_DATA_PAGE = 0x22
CMD_SET_STREAMING = 0x2B
CMD_SET_MODE = 0x4B

PAGE_SERIAL, PAGE_P0_TABLES, PAGE_DEPTH_PARAMS, PAGE_COLOR_PARAMS = 1, 2, 3, 4
LARGE_READ = 0x1C0000
STATUS_0x090000 = 0x090000

DEPTH_PARAMS_SIZE = 23 * 4
P0_HEADER_SIZE = 32
P0_TABLE_PIXELS = 512 * 424
P0_TABLES_SIZE = P0_HEADER_SIZE + 3 * (2 + 2 * P0_TABLE_PIXELS + 2)  # 1,302,572 bytes
COLOR_PARAMS_SIZE = 1 + 25 * 4 + (28 * 23 * 4 + 28 * 23) * 4  # 12,981 bytes


class ProtocolError(CaptureError):
    """The sensor answered a command in a way the protocol does not allow."""


# ---------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class Command:
    """One vendor command: little-endian u32 words
    ``magic, sequence, max_response_length, command_id, 0, params...``.

    ``min_response_length`` is how many data bytes the answer must at least hold
    (equal to the maximum for the small commands, the struct size for the page reads).
    """

    command_id: int
    sequence: int
    max_response_length: int
    params: tuple[int, ...] = ()
    min_response_length: int | None = None

    @property
    def min_length(self) -> int:
        if self.min_response_length is None:
            return self.max_response_length
        return self.min_response_length

    def to_bytes(self) -> bytes:
        """The packet: 20 bytes plus 4 per parameter."""
        words = (
            COMMAND_MAGIC,
            self.sequence,
            self.max_response_length,
            self.command_id,
            0,
            *self.params,
        )
        return struct.pack(f"<{len(words)}I", *(w & 0xFFFFFFFF for w in words))

    @classmethod
    def from_bytes(cls, data: bytes) -> Command:
        """Inverse of :meth:`to_bytes` (used by fake devices)."""
        if len(data) < 20 or len(data) % 4:
            raise ProtocolError(f"command packet of {len(data)} bytes is not 20 + 4k bytes")
        words = struct.unpack(f"<{len(data) // 4}I", data)
        if words[0] != COMMAND_MAGIC:
            raise ProtocolError(f"command magic 0x{words[0]:08x} is not 0x{COMMAND_MAGIC:08x}")
        return cls(words[3], words[1], words[2], tuple(words[5:]))


def read_firmware_versions(seq: int) -> Command:
    return Command(CMD_READ_FIRMWARE_VERSIONS, seq, 0x200)


def read_hardware_info(seq: int) -> Command:
    return Command(CMD_READ_HARDWARE_INFO, seq, 0x5C)


def read_serial(seq: int) -> Command:
    return Command(CMD_READ_DATA_PAGE, seq, 0x80, (PAGE_SERIAL,))


def read_p0_tables(seq: int) -> Command:
    return Command(CMD_READ_DATA_PAGE, seq, LARGE_READ, (PAGE_P0_TABLES,), P0_TABLES_SIZE)


def read_depth_params(seq: int) -> Command:
    return Command(CMD_READ_DATA_PAGE, seq, LARGE_READ, (PAGE_DEPTH_PARAMS,), DEPTH_PARAMS_SIZE)


def read_color_params(seq: int) -> Command:
    return Command(CMD_READ_DATA_PAGE, seq, LARGE_READ, (PAGE_COLOR_PARAMS,), COLOR_PARAMS_SIZE)


def read_status(seq: int, which: int = STATUS_0x090000) -> Command:
    return Command(CMD_READ_STATUS, seq, 4, (which,))


def init_streams(seq: int) -> Command:
    return Command(CMD_INIT_STREAMS, seq, 0)


def set_streaming(seq: int, on: bool) -> Command:
    return Command(CMD_SET_STREAMING, seq, 0, (1 if on else 0,))


def set_mode(seq: int, enabled: bool, value: int = 0) -> Command:
    """SET_MODE: ``{1, 0x00640064, 0, 0}``, ``{1, 0, 0, 0}`` or ``{0, 0, 0, 0}``."""
    return Command(CMD_SET_MODE, seq, 0, (1 if enabled else 0, value, 0, 0))


def stop_command(seq: int) -> Command:
    return Command(CMD_STOP, seq, 0)


# ---------------------------------------------------------------------------- transaction


def is_completion(data: bytes) -> bool:
    """True when ``data`` is a 16-byte completion ``{0x0A6FE000, sequence, ?, ?}``."""
    return len(data) == COMPLETION_LENGTH and struct.unpack_from("<I", data)[0] == COMPLETION_MAGIC


class CommandChannel:
    """Runs command transactions on the bulk endpoints 0x02 / 0x81 of a transport.

    One transaction: write the command; if it expects data, read up to
    ``max_response_length`` bytes (fewer than the minimum, or a completion in place of the
    data, is an error); then read the 16-byte completion and check its sequence number.
    A stale completion (sequence older than the command's, left over from an earlier
    timed-out command) is drained once; any other mismatch raises. On a stall the
    endpoint halt is cleared and the transaction retried once.

    Sequence numbers count from 0 per opened device.
    """

    def __init__(self, transport, *, timeout_ms: int = 1000) -> None:
        self.transport = transport
        self.timeout_ms = timeout_ms
        self._next_sequence = 0

    def next_sequence(self) -> int:
        seq = self._next_sequence
        self._next_sequence += 1
        return seq

    def execute(self, make_command, *args) -> bytes:
        """Build ``make_command(seq, *args)`` with the next sequence number and run it."""
        from legmocap.capture.kinect2.transport import UsbStallError

        command = make_command(self.next_sequence(), *args)
        try:
            return self._transaction(command)
        except UsbStallError:
            log.warning("command 0x%02x stalled; clearing halt and retrying", command.command_id)
            for ep in (EP_COMMAND_OUT, EP_COMMAND_IN):
                self.transport.clear_halt(ep)
            return self._transaction(command)

    def _transaction(self, command: Command) -> bytes:
        packet = command.to_bytes()
        written = self.transport.bulk_write(EP_COMMAND_OUT, packet, self.timeout_ms)
        if written != len(packet):
            raise ProtocolError(
                f"command 0x{command.command_id:02x}: wrote {written} of {len(packet)} bytes"
            )
        data = b""
        if command.max_response_length > 0:
            data = bytes(
                self.transport.bulk_read(
                    EP_COMMAND_IN, command.max_response_length, self.timeout_ms
                )
            )
            if is_completion(data):
                raise ProtocolError(
                    f"command 0x{command.command_id:02x}: premature completion instead of data"
                )
            if len(data) < command.min_length:
                raise ProtocolError(
                    f"command 0x{command.command_id:02x}: response of {len(data)} bytes, "
                    f"expected at least {command.min_length}"
                )
        self._read_completion(command)
        return data

    def _read_completion(self, command: Command) -> None:
        for attempt in range(2):
            done = bytes(
                self.transport.bulk_read(EP_COMMAND_IN, COMPLETION_LENGTH, self.timeout_ms)
            )
            if not is_completion(done):
                raise ProtocolError(
                    f"command 0x{command.command_id:02x}: missing completion "
                    f"(got {len(done)} bytes)"
                )
            seq = struct.unpack_from("<I", done, 4)[0]
            if seq == command.sequence:
                return
            if seq < command.sequence and attempt == 0:
                log.warning(
                    "stale completion (sequence %d, expected %d); draining", seq, command.sequence
                )
                continue
            raise ProtocolError(
                f"command 0x{command.command_id:02x}: completion has sequence {seq}, "
                f"expected {command.sequence}"
            )


# ---------------------------------------------------------------------------- responses


@dataclass(frozen=True)
class FirmwareVersions:
    """Firmware subsystem versions ``(major, minor, revision, build)``; ``main`` is entry 3."""

    versions: tuple[tuple[int, int, int, int], ...]

    @property
    def main(self) -> str:
        if len(self.versions) <= 3:
            return ""
        return ".".join(str(v) for v in self.versions[3])


def parse_firmware_versions(data: bytes) -> FirmwareVersions:
    """Up to 7 entries of ``{u32 major << 16 | minor, revision, build, reserved}``."""
    n = min(7, len(data) // 16)
    out = []
    for i in range(n):
        maj_min, rev, build, _ = struct.unpack_from("<4I", data, 16 * i)
        out.append((maj_min >> 16, maj_min & 0xFFFF, rev, build))
    return FirmwareVersions(tuple(out))


def parse_serial(data: bytes) -> str:
    """The serial: every second byte of the response, up to the first NUL."""
    chars = []
    for b in bytes(data)[::2]:
        if b == 0:
            break
        chars.append(chr(b))
    return "".join(chars)


def parse_hardware_info(data: bytes) -> str:
    """The board id found in the 92-byte hardware info (e.g. ``"GKP210.1X"``), or ''.

    The layout is undocumented; the id is the longest printable ASCII run.
    """
    best, run = b"", bytearray()
    for b in bytes(data) + b"\0":
        if 0x20 <= b < 0x7F:
            run.append(b)
        else:
            if len(run) > len(best):
                best = bytes(run)
            run.clear()
    return best.decode("ascii") if len(best) >= 4 else ""


def parse_status(data: bytes) -> int:
    """READ_STATUS answer: one little-endian u32 (bit 0 set = ready)."""
    if len(data) < 4:
        raise ProtocolError(f"status response of {len(data)} bytes, expected 4")
    return struct.unpack_from("<I", data)[0]


@dataclass(frozen=True)
class DepthCameraParams:
    """Depth (IR) camera parameters as stored on the sensor, in libfreenect2's image
    orientation (horizontally mirrored, pixel centres at +0.5)."""

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    k2: float
    k3: float
    p1: float
    p2: float


_DEPTH_FMT = "<23f"  # fx, fy, unknown0, cx, cy, k1, k2, p1, p2, k3, unknown1[13]


def parse_depth_params(data: bytes) -> DepthCameraParams:
    if len(data) < DEPTH_PARAMS_SIZE:
        raise ProtocolError(
            f"depth parameters response of {len(data)} bytes, expected {DEPTH_PARAMS_SIZE}"
        )
    v = struct.unpack_from(_DEPTH_FMT, data)
    params = DepthCameraParams(
        fx=v[0], fy=v[1], cx=v[3], cy=v[4], k1=v[5], k2=v[6], p1=v[7], p2=v[8], k3=v[9]
    )
    if not (100.0 < params.fx < 1000.0 and 100.0 < params.fy < 1000.0):
        raise ProtocolError(f"depth parameters are implausible (fx={params.fx}, fy={params.fy})")
    return params


def encode_depth_params(p: DepthCameraParams) -> bytes:
    """Inverse of :func:`parse_depth_params` (fake devices, synthetic recordings)."""
    values = [p.fx, p.fy, 0.0, p.cx, p.cy, p.k1, p.k2, p.p1, p.p2, p.k3] + [0.0] * 13
    return struct.pack(_DEPTH_FMT, *values)


@dataclass(frozen=True)
class P0Tables:
    """The three per-pixel phase-offset tables, (3, 424, 512) uint16 as the sensor sends
    them (rows in the decoder's output orientation)."""

    tables: np.ndarray
    header: tuple[int, ...]


_P0_OFFSETS = tuple(P0_HEADER_SIZE + 2 + i * (2 * P0_TABLE_PIXELS + 4) for i in range(3))


def parse_p0_tables(data: bytes) -> P0Tables:
    """Header of 8 u32, then three ``{u16 pad, u16 table[424*512], u16 pad}`` blocks."""
    if len(data) < P0_TABLES_SIZE:
        raise ProtocolError(f"P0 tables response of {len(data)} bytes, expected {P0_TABLES_SIZE}")
    buf = np.frombuffer(bytes(data[:P0_TABLES_SIZE]), np.uint8)
    tables = np.stack(
        [
            buf[o : o + 2 * P0_TABLE_PIXELS].view("<u2").reshape(424, 512).astype(np.uint16)
            for o in _P0_OFFSETS
        ]
    )
    return P0Tables(tables, struct.unpack_from("<8I", data))


def encode_p0_tables(tables: np.ndarray) -> bytes:
    """Inverse of :func:`parse_p0_tables`: a response of exactly 1,302,572 bytes."""
    tables = np.asarray(tables, np.uint16)
    if tables.shape != (3, 424, 512):
        raise ValueError(f"P0 tables must be (3, 424, 512), got {tables.shape}")
    out = bytearray(P0_TABLES_SIZE)
    struct.pack_into("<8I", out, 0, P0_HEADER_SIZE, 0, 0, 2 * P0_TABLE_PIXELS, 0, 0, 0, 0)
    for o, t in zip(_P0_OFFSETS, tables, strict=True):
        out[o : o + 2 * P0_TABLE_PIXELS] = t.astype("<u2").tobytes()
    return bytes(out)


@dataclass(frozen=True)
class ColorCameraParams:
    """Colour camera block (page 4): focal length, centre, depth shift and the two cubic
    polynomials mapping depth to colour (10 coefficients each, x^3, y^3, x^2y, xy^2,
    x^2, y^2, xy, x, y, 1)."""

    table_id: int
    fx: float
    cx: float
    cy: float
    shift_d: float
    shift_m: float
    mx: tuple[float, ...]
    my: tuple[float, ...]


def parse_color_params(data: bytes) -> ColorCameraParams:
    if len(data) < COLOR_PARAMS_SIZE:
        raise ProtocolError(
            f"colour parameters response of {len(data)} bytes, expected {COLOR_PARAMS_SIZE}"
        )
    table_id = data[0]
    v = struct.unpack_from("<25f", data, 1)
    return ColorCameraParams(table_id, v[0], v[1], v[2], v[3], v[4], v[5:15], v[15:25])


# ---------------------------------------------------------------------------- USB 3 control


@dataclass(frozen=True)
class UsbControlRequest:
    """A standard host-to-device control request (no data stage unless ``data``)."""

    name: str
    request_type: int
    request: int
    value: int
    index: int
    data: bytes = b""


def set_isoch_delay(delay_ns: int = 40) -> UsbControlRequest:
    return UsbControlRequest("SET_ISOCH_DELAY", 0x00, 0x31, delay_ns, 0)


def set_sel() -> UsbControlRequest:
    """U1SEL, U1PEL, U2SEL, U2PEL = 0x55, 0, 0x55, 0 (libfreenect2 skips it: it overflows)."""
    return UsbControlRequest("SET_SEL", 0x00, 0x30, 0, 0, bytes([0x55, 0, 0x55, 0, 0, 0]))


def set_u1_enable() -> UsbControlRequest:
    return UsbControlRequest("SET_FEATURE U1_ENABLE", 0x00, 0x03, 48, 0)


def set_u2_enable() -> UsbControlRequest:
    return UsbControlRequest("SET_FEATURE U2_ENABLE", 0x00, 0x03, 49, 0)


def set_function_suspend(suspended: bool) -> UsbControlRequest:
    """FUNCTION_SUSPEND of interface 0: options 0 = running, 3 = low power + remote wake."""
    options = 0x03 if suspended else 0x00
    return UsbControlRequest("SET_FEATURE FUNCTION_SUSPEND", 0x01, 0x03, 0, (options << 8) | 0)
