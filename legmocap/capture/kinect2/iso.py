"""The isochronous depth stream (interface 1, alternate setting 1, endpoint 0x84).

pyusb 1.3 keeps one iso transfer in flight and hides per-packet lengths, so the stream
uses python-libusb1 (``usb1``): a ring of asynchronous transfers, each of many
33,792-byte packets, resubmitted from the completion callback. The ring is pumped in its
own process (:func:`pump_main`) so that a slow Python consumer cannot starve it; completed
raw frames go through a small shared-memory ring of 4 slots; a frame that completes while
every slot is still held by the consumer is dropped and counted.

:class:`IsoPacketHandler` is the completion callback; it walks the per-packet descriptors
and always advances the buffer offset by each packet's *requested* length (libfreenect2's
``transfer_pool.cpp`` does not advance it for a failed packet, misreading the rest).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing as mp
import os
import queue
import signal
import time
from collections.abc import Callable
from dataclasses import asdict

from legmocap.capture.kinect2.protocol import EP_DEPTH_ISO, IR_INTERFACE, PRODUCT_IDS, VENDOR_ID
from legmocap.capture.kinect2.stream import (
    FRAME_BYTES,
    DepthStreamAssembler,
    RawDepthFrame,
    StreamStats,
)
from legmocap.capture.kinect2.transport import ISO_PACKET_BYTES, UsbError, usbfs_memory_mb

__all__ = [
    "load_usb1",
    "ring_size",
    "IsoPacketHandler",
    "IsoPumpClient",
    "pump_main",
]

log = logging.getLogger(__name__)

N_SLOTS = 4


def load_usb1():
    """Import ``usb1`` bound to the libusb of ``libusb-package`` when available."""
    import usb1

    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path:
            usb1._libusb1.loadLibrary(ctypes.CDLL(str(path)))
    except Exception as exc:  # noqa: BLE001 - fall back to usb1's own search
        log.debug("usb1 uses its own libusb (%s)", exc)
    return usb1


def ring_size(limit_mb: int | None = None) -> tuple[int, int]:
    """(transfers, packets per transfer) that fit the usbfs limit.

    The default 16 MB limit allows 14 x 32 packets (about 56 ms in flight); a raised or
    unlimited limit gets 16 x 128 (about 256 ms).
    """
    if limit_mb is None:
        limit_mb = usbfs_memory_mb()
    if limit_mb is not None and 0 < limit_mb < 64:
        budget = limit_mb * 1024 * 1024 - 1024 * 1024  # leave 1 MB for commands
        packets = 32
        return max(2, min(14, budget // (packets * ISO_PACKET_BYTES))), packets
    return 16, 128


class IsoPacketHandler:
    """Completion callback of the iso transfers: feeds packets to the assembler.

    on_frame(RawDepthFrame) receives completed frames; ``running`` False stops resubmits.
    """

    def __init__(self, usb1, on_frame: Callable[[RawDepthFrame], None]) -> None:
        self.usb1 = usb1
        self.assembler = DepthStreamAssembler()
        self.on_frame = on_frame
        self.running = True
        self.in_flight = 0
        self.transfer_errors = 0

    def __call__(self, transfer) -> None:
        usb1 = self.usb1
        status = transfer.getStatus()
        if status == usb1.TRANSFER_COMPLETED:
            buffer = transfer.getBuffer()
            offset = 0
            for setup in transfer.getISOSetupList():
                if setup["status"] == usb1.TRANSFER_COMPLETED:
                    frame = self.assembler.feed(buffer[offset : offset + setup["actual_length"]])
                    if frame is not None:
                        self.on_frame(frame)
                else:
                    self.assembler.feed_error()
                offset += setup["length"]
        elif status == usb1.TRANSFER_CANCELLED:
            self.in_flight -= 1
            return
        else:
            self.transfer_errors += 1
            self.assembler.feed_error()
        if self.running and status != usb1.TRANSFER_NO_DEVICE:
            try:
                transfer.submit()
                return
            except usb1.USBError as exc:
                log.error("iso resubmit failed: %s", exc)
        self.in_flight -= 1


# ---------------------------------------------------------------------------- pump process


def pump_main(bus, address, conn, shm_name, ready_q, free_q, n_transfers, n_packets) -> None:
    """Entry point of the pump process: owns interface 1 of the sensor at bus/address.

    Commands on ``conn``: ("alt", 1) starts the stream, ("alt", 0) stops it,
    ("stats",) answers a dict of counters, ("quit",) closes. SIGINT is ignored: the
    parent stops the stream (and the sensor) on Ctrl-C; the pump also quits when the
    parent disappears.
    """
    from multiprocessing import shared_memory

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    shm = shared_memory.SharedMemory(name=shm_name)
    parent = os.getppid()
    usb1 = load_usb1()
    dropped_consumer = 0

    def on_frame(frame: RawDepthFrame) -> None:
        nonlocal dropped_consumer
        try:
            slot = free_q.get_nowait()
        except queue.Empty:
            dropped_consumer += 1
            return
        o = slot * FRAME_BYTES
        shm.buf[o : o + FRAME_BYTES] = frame.data
        ready_q.put((slot, frame.sequence, frame.timestamp))

    try:
        with usb1.USBContext() as ctx:
            handle = None
            for dev in ctx.getDeviceIterator(skip_on_error=True):
                if (
                    dev.getVendorID() == VENDOR_ID
                    and dev.getProductID() in PRODUCT_IDS
                    and dev.getBusNumber() == bus
                    and dev.getDeviceAddress() == address
                ):
                    handle = dev.open()
                    break
            if handle is None:
                conn.send(("error", f"no Kinect v2 at bus {bus} address {address}"))
                return
            handle.claimInterface(IR_INTERFACE)
            handle.setInterfaceAltSetting(IR_INTERFACE, 0)
            conn.send(("ok",))
            handler = IsoPacketHandler(usb1, on_frame)
            transfers = []
            try:
                while True:
                    if conn.poll(0.0 if transfers else 0.1):
                        cmd = conn.recv()
                        if cmd[0] == "alt" and cmd[1] == 1 and not transfers:
                            handle.setInterfaceAltSetting(IR_INTERFACE, 1)
                            handler.running = True
                            for _ in range(n_transfers):
                                t = handle.getTransfer(iso_packets=n_packets)
                                t.setIsochronous(
                                    EP_DEPTH_ISO,
                                    bytearray(n_packets * ISO_PACKET_BYTES),
                                    handler,
                                    timeout=0,
                                )
                                t.submit()
                                handler.in_flight += 1
                                transfers.append(t)
                            conn.send(("ok",))
                        elif cmd[0] == "alt" and cmd[1] == 0:
                            _cancel(ctx, handler, transfers)
                            handle.setInterfaceAltSetting(IR_INTERFACE, 0)
                            conn.send(("ok",))
                        elif cmd[0] == "alt":
                            conn.send(("ok",))
                        elif cmd[0] == "stats":
                            stats = asdict(handler.assembler.stats)
                            stats["dropped_frames"] += dropped_consumer
                            stats["extra"] = {
                                "consumer_drops": dropped_consumer,
                                "transfer_errors": handler.transfer_errors,
                            }
                            conn.send(("ok", stats))
                        elif cmd[0] == "quit":
                            break
                    if transfers:
                        ctx.handleEventsTimeout(0.05)
                    if os.getppid() != parent:
                        break
            finally:
                _cancel(ctx, handler, transfers)
                try:
                    handle.setInterfaceAltSetting(IR_INTERFACE, 0)
                    handle.releaseInterface(IR_INTERFACE)
                except usb1.USBError:
                    pass
                handle.close()
    except Exception as exc:  # noqa: BLE001 - report anything to the parent, then exit
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except (OSError, ValueError):
            pass
    finally:
        shm.close()


def _cancel(ctx, handler: IsoPacketHandler, transfers: list) -> None:
    handler.running = False
    for t in transfers:
        try:
            t.cancel()
        except Exception:  # noqa: BLE001 - already completed or not submitted
            pass
    deadline = time.monotonic() + 1.0
    while handler.in_flight > 0 and time.monotonic() < deadline:
        ctx.handleEventsTimeout(0.05)
    transfers.clear()


class IsoPumpClient:
    """Parent side of the pump: starts the process, switches the stream, hands out frames."""

    def __init__(
        self,
        bus: int,
        address: int,
        *,
        n_transfers: int | None = None,
        packets_per_transfer: int | None = None,
        start_timeout_s: float = 10.0,
    ) -> None:
        from multiprocessing import shared_memory

        auto_t, auto_p = ring_size()
        self.n_transfers = n_transfers or auto_t
        self.n_packets = packets_per_transfer or auto_p
        ctx = mp.get_context("spawn")
        self._shm = shared_memory.SharedMemory(create=True, size=N_SLOTS * FRAME_BYTES)
        self._ready = ctx.Queue()
        self._free = ctx.Queue()
        for i in range(N_SLOTS):
            self._free.put(i)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=pump_main,
            args=(
                bus,
                address,
                child,
                self._shm.name,
                self._ready,
                self._free,
                self.n_transfers,
                self.n_packets,
            ),
            daemon=True,
            name="kinect2-iso-pump",
        )
        self._proc.start()
        try:
            self._call(None, start_timeout_s)
        except BaseException:
            self.close()
            raise

    def _call(self, cmd, timeout_s: float = 5.0):
        if cmd is not None:
            self._conn.send(cmd)
        if not self._conn.poll(timeout_s):
            raise UsbError("the depth stream process does not answer")
        answer = self._conn.recv()
        if answer[0] == "error":
            raise UsbError(f"depth stream: {answer[1]}")
        return answer

    def set_alt(self, alt: int) -> None:
        self._call(("alt", int(alt)))

    def read_frame(self, timeout_s: float) -> RawDepthFrame | None:
        try:
            slot, seq, ts = self._ready.get(timeout=timeout_s)
        except queue.Empty:
            if not self._proc.is_alive():
                raise UsbError("the depth stream process died") from None
            return None
        o = slot * FRAME_BYTES
        data = bytes(self._shm.buf[o : o + FRAME_BYTES])
        self._free.put(slot)
        return RawDepthFrame(data, seq, ts)

    def stats(self) -> StreamStats:
        try:
            d = self._call(("stats",))[1]
        except (UsbError, OSError):
            return StreamStats()
        return StreamStats(**d)

    def close(self) -> None:
        try:
            self._conn.send(("quit",))
        except (OSError, ValueError):
            pass
        self._proc.join(3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        self._shm.close()
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass
