"""An in-memory Kinect v2 behind the :class:`~legmocap.capture.kinect2.transport.Transport`
interface, for tests and demos without hardware.

It answers commands as the protocol notes say the sensor does (exactly
``max_response_length`` bytes for small commands, the struct size for page reads, then a
16-byte completion carrying the sequence number), records every request in ``log``, and
streams the raw frames it was given once the IR interface is switched to alternate
setting 1. Faults can be injected per command id: ``stall_once``, ``premature``,
``wrong_sequence``, ``stale_completion``, ``timeout``.

Use with the live source::

    open_kinect2_source(None, config, transport_factory=lambda: FakeKinect(frames=...))
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Iterable

import numpy as np

from legmocap.capture.kinect2 import protocol as P
from legmocap.capture.kinect2.stream import RawDepthFrame, StreamStats
from legmocap.capture.kinect2.synthetic import EXAMPLE_DEPTH_PARAMS, synthetic_p0_tables
from legmocap.capture.kinect2.transport import UsbStallError, UsbTimeoutError

__all__ = [
    "FakeKinect",
    "HARDWARE_INFO_ISSUE_237",
    "firmware_response",
    "serial_response",
    "color_params_response",
]

#: The 92-byte READ_HARDWARE_INFO answer quoted in OpenKinect/libfreenect2 issue #237
#: (board id "GKP210.1X").
HARDWARE_INFO_ISSUE_237 = bytes.fromhex(
    "00001200000000000100000043c11f41"
    "00000000000000000000000000000000"
    "0a213355c20017200008000010000000"
    "00010000001000000000800001000000"
    "3133000000020e04474b503231302e31"
    "580000000000000007000000"
)


def firmware_response(main=(2, 3, 3913, 0), n: int = 7) -> bytes:
    """A 0x200-byte firmware answer whose entry 3 is ``main`` (major, minor, rev, build)."""
    out = bytearray(0x200)
    for i in range(n):
        maj, mn, rev, build = main if i == 3 else (1, i, 100 + i, 0)
        struct.pack_into("<4I", out, 16 * i, (maj << 16) | mn, rev, build, 0)
    return bytes(out)


def serial_response(serial: str = "031084540347") -> bytes:
    """A 0x80-byte page-1 answer: the serial as UTF-16LE, NUL padded."""
    data = serial.encode("utf-16-le")
    return data + bytes(0x80 - len(data))


def color_params_response(fx: float = 1081.372, cx: float = 959.5, cy: float = 539.5) -> bytes:
    out = bytearray(P.COLOR_PARAMS_SIZE)
    out[0] = 1
    struct.pack_into("<5f", out, 1, fx, cx, cy, 863.0, 52.0)
    return bytes(out)


class FakeKinect:
    """A scripted sensor. ``frames``: raw frames (bytes) streamed in order after alt 1."""

    def __init__(
        self,
        *,
        frames: Iterable[bytes] = (),
        depth_params: P.DepthCameraParams = EXAMPLE_DEPTH_PARAMS,
        p0_tables: np.ndarray | None = None,
        not_ready_polls: int = 2,
        stall_once: Iterable[int] = (),
        premature: Iterable[int] = (),
        wrong_sequence: dict[int, int] | None = None,
        stale_completion: Iterable[int] = (),
        timeout: Iterable[int] = (),
        refuse_alt1: bool = False,
        frame_interval_ticks: int = 267,
        first_sequence: int = 100,
        skip_sequences: Iterable[int] = (),
    ) -> None:
        p0 = synthetic_p0_tables(0) if p0_tables is None else p0_tables
        self.responses = {
            ("page", P.PAGE_SERIAL): serial_response(),
            ("page", P.PAGE_P0_TABLES): P.encode_p0_tables(p0),
            ("page", P.PAGE_DEPTH_PARAMS): P.encode_depth_params(depth_params),
            ("page", P.PAGE_COLOR_PARAMS): color_params_response(),
            P.CMD_READ_FIRMWARE_VERSIONS: firmware_response(),
            P.CMD_READ_HARDWARE_INFO: HARDWARE_INFO_ISSUE_237,
        }
        self.log: list[tuple] = []
        self._in: deque[bytes] = deque()
        self._frames = deque(frames)
        self._not_ready = not_ready_polls
        self._stall_once = set(stall_once)
        self._premature = set(premature)
        self._wrong_seq = dict(wrong_sequence or {})
        self._stale = set(stale_completion)
        self._timeout = set(timeout)
        self.refuse_alt1 = refuse_alt1
        self.streaming = False
        self.alt = {0: 0, 1: 0}
        self.closed = False
        self._seq = first_sequence
        self._skip = set(skip_sequences)
        self._ticks = 1000
        self._interval = frame_interval_ticks
        self.halts_cleared: list[int] = []
        self.frames_sent = 0

    # ------------------------------------------------------------------ Transport

    def control_out(self, request: P.UsbControlRequest, timeout_ms: int = 1000) -> None:
        self.log.append(("control", request.name, request.value, request.index))

    def bulk_write(self, endpoint: int, data: bytes, timeout_ms: int) -> int:
        cmd = P.Command.from_bytes(bytes(data))
        self.log.append(("cmd", cmd.command_id, cmd.params))
        cid = cmd.command_id
        if cid in self._stall_once:
            self._stall_once.discard(cid)
            raise UsbStallError(f"bulk write to 0x{endpoint:02x}: endpoint stalled")
        if cid in self._timeout:
            return len(data)  # never answered: the read times out
        if cid in self._stale:
            self._stale.discard(cid)
            self._in.append(self._completion(max(cmd.sequence - 1, 0)))
        if cmd.max_response_length > 0:
            if cid in self._premature:
                self._premature.discard(cid)
                self._in.append(self._completion(cmd.sequence))
                return len(data)
            self._in.append(self._answer(cmd))
        if cid == P.CMD_SET_STREAMING:
            self.streaming = bool(cmd.params[0])
        self._in.append(self._completion(self._wrong_seq.pop(cid, cmd.sequence)))
        return len(data)

    def bulk_read(self, endpoint: int, size: int, timeout_ms: int) -> bytes:
        if not self._in:
            raise UsbTimeoutError(f"bulk read from 0x{endpoint:02x}: timed out")
        data = self._in.popleft()
        return data[:size]

    def clear_halt(self, endpoint: int) -> None:
        self.halts_cleared.append(endpoint)
        self._in.clear()

    def set_alt(self, interface: int, alt: int) -> None:
        self.log.append(("alt", interface, alt))
        if interface == 1 and alt == 1 and self.refuse_alt1:
            from legmocap.capture.kinect2.transport import UsbError

            raise UsbError("set_alt(1, 1): no bandwidth")
        self.alt[interface] = alt

    def read_frame(self, timeout_s: float) -> RawDepthFrame | None:
        if self.alt[1] != 1 or not self.streaming or not self._frames:
            return None
        while self._seq in self._skip:
            self._seq += 1
            self._ticks += self._interval
        frame = RawDepthFrame(self._frames.popleft(), self._seq, self._ticks)
        self._seq += 1
        self._ticks += self._interval
        self.frames_sent += 1
        return frame

    def stream_stats(self) -> StreamStats:
        return StreamStats(
            frames=self.frames_sent, dropped_frames=len([s for s in self._skip if s < self._seq])
        )

    def close(self) -> None:
        self.log.append(("close",))
        self.closed = True

    # ------------------------------------------------------------------ helpers

    def commands(self) -> list[tuple]:
        """The log without control requests: ("cmd", id, params) and ("alt", i, a)."""
        return [e for e in self.log if e[0] in ("cmd", "alt")]

    @staticmethod
    def _completion(seq: int) -> bytes:
        return struct.pack("<4I", P.COMPLETION_MAGIC, seq, 0, 0)

    def _answer(self, cmd: P.Command) -> bytes:
        cid = cmd.command_id
        if cid == P.CMD_READ_DATA_PAGE:
            return self.responses[("page", cmd.params[0])]
        if cid == P.CMD_READ_STATUS:
            if self._not_ready > 0:
                self._not_ready -= 1
                return bytes([0x00, 0x26, 0, 0])
            return bytes([0x01, 0x26, 0, 0])  # libfreenect2 issue #237
        if cid in self.responses:
            return self.responses[cid]
        return bytes(cmd.max_response_length)
