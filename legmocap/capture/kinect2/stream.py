"""Reassembly of Kinect v2 depth frames from isochronous packets.

A frame is 10 sub-images of 298,496 bytes (512 x 424 x 11 bits); each sub-image is
followed by a 152-byte footer ``{u32 magic0, magic1, timestamp, sequence, subsequence,
length, fields[32]}`` and arrives as eight 33,792-byte packets and one of 28,312 bytes,
separated by zero-length packets (libfreenect2 ``src/depth_packet_stream_parser.cpp``;
``../shared/research/kinect2-protocol.md`` section 8).

Unlike libfreenect2 the assembler emits a frame as soon as its 10th sub-image arrives
(not when the next frame begins), starts a new sub-image when a packet would overflow
the current one (a lost zero-length packet), and counts every sequence number it never
emitted as a dropped frame.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field

__all__ = [
    "SUBIMAGE_BYTES",
    "FOOTER_BYTES",
    "SUBIMAGES",
    "FRAME_BYTES",
    "TIMESTAMP_TICK_S",
    "RawDepthFrame",
    "StreamStats",
    "DepthStreamAssembler",
    "make_footer",
]

log = logging.getLogger(__name__)

SUBIMAGE_BYTES = 512 * 424 * 11 // 8  # 298,496
FOOTER_BYTES = 152
SUBIMAGES = 10
FRAME_BYTES = SUBIMAGES * SUBIMAGE_BYTES  # 2,984,960: the libfreenect2 replay .depth size
TIMESTAMP_TICK_S = 0.000125  # footer timestamps count 0.125 ms
_ALL = (1 << SUBIMAGES) - 1
_CAPACITY = SUBIMAGE_BYTES + FOOTER_BYTES


@dataclass(frozen=True)
class RawDepthFrame:
    """One undecoded depth frame: the 10 sub-images without footers (2,984,960 bytes),
    the sensor's frame sequence number and timestamp (0.125 ms ticks)."""

    data: bytes
    sequence: int
    timestamp: int

    @property
    def timestamp_s(self) -> float:
        return self.timestamp * TIMESTAMP_TICK_S


@dataclass
class StreamStats:
    """Counters of one stream (all cumulative)."""

    packets: int = 0
    zero_length: int = 0
    bad_status: int = 0
    overflows: int = 0
    bad_footers: int = 0
    incomplete_frames: int = 0
    frames: int = 0
    dropped_frames: int = 0
    extra: dict = field(default_factory=dict)


def make_footer(timestamp: int, sequence: int, subsequence: int) -> bytes:
    """A 152-byte footer as the sensor sends it (magics 0 and 9, length 298,496)."""
    head = struct.pack("<6I", 0, 9, timestamp, sequence, subsequence, SUBIMAGE_BYTES)
    return head + bytes(FOOTER_BYTES - len(head))


class DepthStreamAssembler:
    """Feed iso packets in order; completed frames come back from :meth:`feed`.

    Tolerates dropped packets (the short sub-image is discarded), short packets,
    zero-length packets (sub-image boundaries) and failed packets (:meth:`feed_error`).
    """

    def __init__(self) -> None:
        self.stats = StreamStats()
        self._work = bytearray(_CAPACITY)
        self._work_len = 0
        self._frame = bytearray(FRAME_BYTES)
        self._sequence: int | None = None
        self._mask = 0
        self._emitted = False
        self._timestamp = 0
        self._last_emitted: int | None = None

    def feed_error(self) -> None:
        """A packet failed (non-COMPLETED status): drop the sub-image in progress."""
        self.stats.bad_status += 1
        self._work_len = 0

    def feed(self, packet) -> RawDepthFrame | None:
        """One packet's payload (bytes-like, possibly empty); a frame when one completes."""
        n = len(packet)
        self.stats.packets += 1
        if n == 0:
            self.stats.zero_length += 1
            self._work_len = 0
            return None
        if self._work_len + n > _CAPACITY:
            # the end of the previous sub-image was lost: this packet starts a new one
            self.stats.overflows += 1
            self._work_len = 0
            if n > _CAPACITY:
                return None
        self._work[self._work_len : self._work_len + n] = packet
        self._work_len += n
        if self._work_len != _CAPACITY:
            return None
        self._work_len = 0
        return self._on_subimage()

    def _on_subimage(self) -> RawDepthFrame | None:
        _, _, timestamp, sequence, sub, length = struct.unpack_from(
            "<6I", self._work, SUBIMAGE_BYTES
        )
        if length != SUBIMAGE_BYTES or sub >= SUBIMAGES:
            self.stats.bad_footers += 1
            log.debug("bad footer: length %d, subsequence %d", length, sub)
            return None
        if sequence != self._sequence:
            if self._sequence is not None and not self._emitted and self._mask:
                self.stats.incomplete_frames += 1
            if self._last_emitted is not None and sequence < self._last_emitted:
                log.warning("depth sequence went back from %d to %d", self._last_emitted, sequence)
                self._last_emitted = None
            self._sequence, self._mask, self._emitted = sequence, 0, False
            self._timestamp = timestamp
        if self._emitted:
            return None
        if sub == 0:
            self._timestamp = timestamp
        o = sub * SUBIMAGE_BYTES
        self._frame[o : o + SUBIMAGE_BYTES] = self._work[:SUBIMAGE_BYTES]
        self._mask |= 1 << sub
        if self._mask != _ALL:
            return None
        self._emitted = True
        if self._last_emitted is not None and sequence > self._last_emitted + 1:
            self.stats.dropped_frames += sequence - self._last_emitted - 1
        self._last_emitted = sequence
        self.stats.frames += 1
        return RawDepthFrame(bytes(self._frame), sequence, self._timestamp)
