"""The usb1 iso completion callback on faked libusb transfer structures.

Technique of python-libusb1's own ``usb1/testUSB1.py`` (USBTransferTests): the C
``libusb_transfer`` lives in a bytearray, the kernel's work (per-packet actual_length and
status, the data) is written into it by hand, then the real callback runs.
"""

from __future__ import annotations

import ctypes
import weakref

import numpy as np
import pytest

from legmocap.capture.kinect2.iso import IsoPacketHandler, load_usb1, ring_size
from legmocap.capture.kinect2.stream import FRAME_BYTES, SUBIMAGE_BYTES, make_footer
from legmocap.capture.kinect2.transport import ISO_PACKET_BYTES

usb1 = load_usb1()
libusb1 = usb1.libusb1


@pytest.fixture
def fake_alloc(monkeypatch):
    def alloc(n_iso):
        buf = bytearray(
            ctypes.sizeof(libusb1.libusb_transfer)
            + ctypes.sizeof(libusb1.libusb_iso_packet_descriptor) * max(0, n_iso - 1)
        )
        transfer = libusb1.libusb_transfer.from_buffer(buf)
        weakref.finalize(transfer, lambda _: None, buf)
        return ctypes.pointer(transfer)

    monkeypatch.setattr(libusb1, "libusb_alloc_transfer", alloc)
    monkeypatch.setattr(libusb1, "libusb_free_transfer", lambda _: None)


def make_transfer(n_packets: int, handler):
    transfer = usb1.USBTransfer(
        context=None,
        handle=None,
        iso_packets=n_packets,
        before_submit=lambda x: None,
        after_completion=lambda x: None,
        getFinalizer=lambda obj, func, **kw: weakref.finalize(obj, func, **kw),
        short_is_error=False,
        add_zero_packet=False,
    )
    transfer.setIsochronous(0x84, bytearray(n_packets * ISO_PACKET_BYTES), handler)
    submits = []
    transfer.submit = lambda: submits.append(1)  # a faked transfer cannot reach the kernel
    return transfer, submits


def complete(transfer, payloads, statuses=None, status=None):
    """Write what the kernel would: data at each packet's slot, actual lengths, status."""
    c = getattr(transfer, "_USBTransfer__transfer")  # noqa: B009 - name-mangled
    buf = transfer.getBuffer()
    descs = libusb1.get_iso_packet_list(c)
    for i, desc in enumerate(descs):
        data = payloads[i] if i < len(payloads) else b""
        buf[i * ISO_PACKET_BYTES : i * ISO_PACKET_BYTES + len(data)] = data
        desc.actual_length = len(data)
        desc.status = usb1.TRANSFER_COMPLETED if statuses is None else statuses[i]
    c.contents.status = usb1.TRANSFER_COMPLETED if status is None else status


def packets_of(frame: bytes, seq: int) -> list[bytes]:
    out = []
    for sub in range(10):
        body = frame[sub * SUBIMAGE_BYTES : (sub + 1) * SUBIMAGE_BYTES] + make_footer(
            9000 + sub, seq, sub
        )
        out += [body[i * ISO_PACKET_BYTES : (i + 1) * ISO_PACKET_BYTES] for i in range(9)]
        out.append(b"")
    return out


def test_callback_reassembles_a_frame_and_resubmits(fake_alloc):
    frame = np.random.default_rng(4).integers(0, 256, FRAME_BYTES, dtype=np.uint8).tobytes()
    got = []
    handler = IsoPacketHandler(usb1, got.append)
    transfer, submits = make_transfer(32, handler)
    pkts = packets_of(frame, 42)  # 100 packets
    for start in range(0, len(pkts), 32):
        complete(transfer, pkts[start : start + 32])
        handler(transfer)
    assert len(got) == 1 and got[0].data == frame and got[0].sequence == 42
    assert got[0].timestamp == 9000
    assert len(submits) == 4


def test_failed_packet_does_not_shift_later_packets(fake_alloc):
    frame = np.random.default_rng(5).integers(0, 256, FRAME_BYTES, dtype=np.uint8).tobytes()
    got = []
    handler = IsoPacketHandler(usb1, got.append)
    transfer, _ = make_transfer(10, handler)
    pkts = packets_of(frame, 1) + packets_of(frame, 2)
    for start in range(0, len(pkts), 10):
        chunk = pkts[start : start + 10]
        statuses = [usb1.TRANSFER_COMPLETED] * 10
        if start == 10:  # sub-image 1 of frame 1: its 3rd packet fails
            statuses[2] = usb1.TRANSFER_ERROR
        complete(transfer, chunk, statuses)
        handler(transfer)
    assert [f.sequence for f in got] == [2]
    assert got[0].data == frame
    assert handler.assembler.stats.bad_status == 1


def test_cancelled_and_failed_transfers(fake_alloc):
    handler = IsoPacketHandler(usb1, lambda f: None)
    handler.in_flight = 2
    transfer, submits = make_transfer(4, handler)
    complete(transfer, [], status=usb1.TRANSFER_CANCELLED)
    handler(transfer)
    assert handler.in_flight == 1 and not submits
    complete(transfer, [], status=usb1.TRANSFER_ERROR)
    handler(transfer)
    assert handler.transfer_errors == 1 and submits == [1]
    handler.running = False
    complete(transfer, [b"x"])
    handler(transfer)
    assert handler.in_flight == 0 and submits == [1]


def test_ring_fits_the_usbfs_limit():
    n, k = ring_size(16)
    assert n * k * ISO_PACKET_BYTES < 16 * 2**20 - 2**20
    assert ring_size(0) == (16, 128)
    assert ring_size(1000) == (16, 128)


def test_pump_process_reports_a_missing_sensor():
    # spawns the real pump process (usb1 context, shared memory) for a sensor that is not
    # there: it must answer with an error, not hang, and clean up its shared memory
    from legmocap.capture.kinect2.iso import IsoPumpClient
    from legmocap.capture.kinect2.transport import UsbError

    with pytest.raises(UsbError, match="depth stream"):
        IsoPumpClient(255, 127, start_timeout_s=30.0)


def test_superspeed_companion_descriptor_is_read():
    from types import SimpleNamespace

    from legmocap.capture.kinect2.transport import iso_bytes_per_interval

    # SS endpoint companion: bLength 6, type 0x30, bMaxBurst, bmAttributes, wBytesPerInterval
    ep = SimpleNamespace(bEndpointAddress=0x84, extra_descriptors=[6, 0x30, 15, 2, 0x00, 0x84])
    cfg = {(1, 1): [SimpleNamespace(bEndpointAddress=0x83, extra_descriptors=[]), ep]}
    dev = SimpleNamespace(get_active_configuration=lambda: cfg)
    assert iso_bytes_per_interval(dev) == 0x8400
    ep.extra_descriptors = []
    assert iso_bytes_per_interval(dev) is None
