"""Depth stream reassembly from iso packets, with injected faults."""

from __future__ import annotations

import numpy as np

from legmocap.capture.kinect2.stream import (
    FOOTER_BYTES,
    FRAME_BYTES,
    SUBIMAGE_BYTES,
    DepthStreamAssembler,
    make_footer,
)

BIG = 33_792


def frame_bytes(seq: int) -> bytes:
    rng = np.random.default_rng(seq)
    return rng.integers(0, 256, FRAME_BYTES, dtype=np.uint8).tobytes()


def subimage_packets(data: bytes, seq: int, sub: int, ts: int) -> list[bytes]:
    """8 x 33,792 + 1 x 28,312 bytes (the last with the footer), then a zero-length one."""
    body = data[sub * SUBIMAGE_BYTES : (sub + 1) * SUBIMAGE_BYTES] + make_footer(ts, seq, sub)
    pkts = [body[i * BIG : (i + 1) * BIG] for i in range(8)] + [body[8 * BIG :]]
    assert len(pkts[-1]) == 28_312 and sum(map(len, pkts)) == SUBIMAGE_BYTES + FOOTER_BYTES
    return pkts + [b""]


def stream(frames: dict[int, bytes], ts0: int = 5000) -> list[list[list[bytes]]]:
    return [
        [subimage_packets(d, s, k, ts0 + 267 * s + k) for k in range(10)] for s, d in frames.items()
    ]


def run(packets) -> tuple[list, DepthStreamAssembler]:
    asm = DepthStreamAssembler()
    out = []
    for p in packets:
        if p is None:
            asm.feed_error()
            continue
        f = asm.feed(p)
        if f is not None:
            out.append(f)
    return out, asm


def flat(nested) -> list:
    return [p for frame in nested for sub in frame for p in sub]


def test_clean_stream_reassembles_bit_exactly():
    frames = {s: frame_bytes(s) for s in (10, 11, 12)}
    out, asm = run(flat(stream(frames)))
    assert [f.sequence for f in out] == [10, 11, 12]
    assert all(f.data == frames[f.sequence] for f in out)
    assert out[1].timestamp == 5000 + 267 * 11  # timestamp of sub-image 0
    assert out[1].timestamp_s == out[1].timestamp * 0.000125
    assert asm.stats.dropped_frames == 0 and asm.stats.frames == 3


def test_dropped_packet_loses_only_that_frame():
    frames = {s: frame_bytes(s) for s in (1, 2, 3)}
    nested = stream(frames)
    del nested[1][4][3]  # one 33,792-byte packet of frame 2, sub-image 4
    out, asm = run(flat(nested))
    assert [f.sequence for f in out] == [1, 3]
    assert out[1].data == frames[3]
    assert asm.stats.dropped_frames == 1
    assert asm.stats.incomplete_frames == 1


def test_lost_zero_length_packet_and_short_packet():
    frames = {s: frame_bytes(s) for s in (1, 2, 3)}
    nested = stream(frames)
    nested[0][2].pop()  # the zero-length separator after sub-image 2 of frame 1
    nested[1][7][2] = nested[1][7][2][:1000]  # a short packet in frame 2
    out, asm = run(flat(nested))
    assert [f.sequence for f in out] == [1, 3]  # frame 1 intact (footer came first)
    assert all(f.data == frames[f.sequence] for f in out)
    assert asm.stats.dropped_frames == 1


def test_failed_packet_status_and_garbage():
    frames = {s: frame_bytes(s) for s in (4, 5)}
    nested = stream(frames)
    nested[0][9][5] = None  # bad iso status inside the last sub-image of frame 4
    packets = [b"\x00" * 500, b""] + flat(nested)  # a partial packet before sync
    out, asm = run(packets)
    assert [f.sequence for f in out] == [5]
    assert asm.stats.bad_status == 1


def test_bad_footer_length_and_sequence_gaps():
    frames = {s: frame_bytes(s) for s in (1, 2, 6)}
    nested = stream(frames)
    last = bytearray(nested[0][0][8])
    last[-FOOTER_BYTES + 20 : -FOOTER_BYTES + 24] = (1234).to_bytes(4, "little")
    nested[0][0][8] = bytes(last)
    out, asm = run(flat(nested))
    assert [f.sequence for f in out] == [2, 6]
    assert asm.stats.bad_footers == 1
    assert asm.stats.dropped_frames == 3  # 3, 4, 5 never seen


def test_out_of_order_subimages_and_zero_length_runs():
    frames = {7: frame_bytes(7)}
    subs = stream(frames)[0]
    order = [3, 0, 9, 1, 2, 4, 8, 5, 6, 7]
    packets = []
    for k in order:
        packets += [b"", b""] + subs[k]
    out, _ = run(packets)
    assert len(out) == 1 and out[0].data == frames[7]
