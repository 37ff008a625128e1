"""USB transport of the Kinect v2 behind a small interface, and sensor discovery.

:class:`Transport` is all the protocol layer needs (control requests, bulk command
endpoints, alternate settings, the depth stream). :class:`UsbTransport` implements it
with pyusb on interface 0 (using the libusb of the ``libusb-package`` wheel, so no system
library is needed) and an isochronous pump process (:mod:`.iso`, python-libusb1) that owns
interface 1. Tests implement it with fakes.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from legmocap.capture.kinect2.protocol import (
    CONTROL_INTERFACE,
    IR_INTERFACE,
    PRODUCT_IDS,
    VENDOR_ID,
    UsbControlRequest,
)
from legmocap.capture.kinect2.stream import RawDepthFrame, StreamStats
from legmocap.errors import CaptureError

__all__ = [
    "UsbError",
    "UsbStallError",
    "UsbTimeoutError",
    "Transport",
    "SensorEntry",
    "UsbTransport",
    "libusb_backend",
    "list_sensors",
    "usbfs_memory_mb",
    "ISO_PACKET_BYTES",
    "SPEED_NAMES",
]

log = logging.getLogger(__name__)

ISO_PACKET_BYTES = 0x8400  # 33,792: wBytesPerInterval the sensor needs on 0x84
#: libusb speed codes
SPEED_NAMES = {
    0: "unknown",
    1: "low (USB 1)",
    2: "full (USB 1)",
    3: "high (USB 2)",
    4: "super (USB 3)",
    5: "super+ (USB 3.1)",
}
USBFS_PARAM = Path("/sys/module/usbcore/parameters/usbfs_memory_mb")


class UsbError(CaptureError):
    """A USB operation failed."""


class UsbStallError(UsbError):
    """An endpoint stalled (halt condition)."""


class UsbTimeoutError(UsbError):
    """A USB transfer timed out."""


class SensorReenumerated(UsbError):
    """The sensor re-enumerated after a reset (new address): find it again."""


def iso_bytes_per_interval(dev) -> int | None:
    """wBytesPerInterval of endpoint 0x84 (interface 1, alternate setting 1) from its
    SuperSpeed endpoint companion descriptor (type 0x30), None when absent."""
    try:
        cfg = dev.get_active_configuration()
    except Exception:  # noqa: BLE001 - unconfigured or inaccessible
        try:
            cfg = dev[0]
        except Exception:  # noqa: BLE001
            return None
    try:
        intf = cfg[(IR_INTERFACE, 1)]
    except (KeyError, IndexError, ValueError, TypeError):
        return None
    for ep in intf:
        if ep.bEndpointAddress != 0x84:
            continue
        extra = list(getattr(ep, "extra_descriptors", []) or [])
        i = 0
        while i + 1 < len(extra) and extra[i] > 0:
            if extra[i + 1] == 0x30 and i + 5 < len(extra):
                return extra[i + 4] | (extra[i + 5] << 8)
            i += extra[i]
    return None


class Transport(Protocol):
    """What the protocol layer needs from the USB link to one sensor."""

    def control_out(self, request: UsbControlRequest, timeout_ms: int = 1000) -> None: ...

    def bulk_write(self, endpoint: int, data: bytes, timeout_ms: int) -> int: ...

    def bulk_read(self, endpoint: int, size: int, timeout_ms: int) -> bytes: ...

    def clear_halt(self, endpoint: int) -> None: ...

    def set_alt(self, interface: int, alt: int) -> None:
        """Alternate setting; (1, 1) starts the isochronous depth stream, (1, 0) stops it."""

    def read_frame(self, timeout_s: float) -> RawDepthFrame | None:
        """Next reassembled depth frame, or None after ``timeout_s``."""

    def stream_stats(self) -> StreamStats: ...

    def close(self) -> None: ...


def libusb_backend():
    """pyusb backend on the libusb shipped by ``libusb-package`` (falls back to the system)."""
    import usb.backend.libusb1

    try:
        import libusb_package

        backend = libusb_package.get_libusb1_backend()
    except Exception as exc:  # noqa: BLE001 - any failure: fall back to the system library
        log.debug("libusb-package backend unavailable: %s", exc)
        backend = None
    if backend is None:
        backend = usb.backend.libusb1.get_backend()
    if backend is None:
        raise CaptureError(
            "no libusb found: pip install libusb-package (or install libusb-1.0 from the system)"
        )
    return backend


def usbfs_memory_mb() -> int | None:
    """Linux usbfs memory limit in MB (0 = unlimited), None when unknown."""
    try:
        return int(USBFS_PARAM.read_text().strip())
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class SensorEntry:
    """A connected Kinect v2 as discovery sees it."""

    bus: int
    address: int
    product_id: int
    speed: int
    serial: str | None
    firmware: str | None
    accessible: bool
    problems: tuple[str, ...]

    @property
    def speed_name(self) -> str:
        return SPEED_NAMES.get(self.speed, str(self.speed))

    @property
    def usable(self) -> bool:
        return not self.problems


def _device_node(bus: int, address: int) -> Path:
    return Path(f"/dev/bus/usb/{bus:03d}/{address:03d}")


def _translate(exc: Exception, what: str) -> UsbError:
    import usb.core

    errno = getattr(exc, "errno", None)
    if isinstance(exc, usb.core.USBTimeoutError) or errno == 110:
        return UsbTimeoutError(f"{what}: timed out")
    if errno == 32:
        return UsbStallError(f"{what}: endpoint stalled")
    if errno in (13, 1):
        return UsbError(f"{what}: permission denied (install the udev rule, docs/kinect2.md)")
    if errno == 19:
        return UsbError(f"{what}: the sensor was unplugged")
    return UsbError(f"{what}: {exc}")


def list_sensors(*, probe: bool = True, ring_bytes: int = 0) -> list[SensorEntry]:
    """Connected Kinect v2 sensors with what is wrong with each (empty ``problems`` = ok).

    probe : also open the sensor and read the firmware version and serial over the
        command endpoints (only when it is accessible and on a USB 3 port).
    ring_bytes : iso transfer memory the capture will need (checked against usbfs).
    """
    import usb.core

    backend = libusb_backend()
    out = []
    for pid in PRODUCT_IDS:
        for dev in (
            usb.core.find(find_all=True, idVendor=VENDOR_ID, idProduct=pid, backend=backend) or ()
        ):
            problems = []
            bus, address = int(dev.bus), int(dev.address)
            speed = int(dev.speed or 0)
            node = _device_node(bus, address)
            accessible = not node.exists() or os.access(node, os.R_OK | os.W_OK)
            if not accessible:
                problems.append(
                    f"no permission on {node}: install the udev rule (docs/kinect2.md) "
                    "and replug the sensor"
                )
            if speed and speed < 4:
                problems.append(
                    f"connected at {SPEED_NAMES.get(speed, speed)} speed: the depth stream "
                    "needs a USB 3 (SuperSpeed) port, ideally on its own controller"
                )
            limit = usbfs_memory_mb()
            if ring_bytes and limit not in (None, 0) and ring_bytes > limit * 1024 * 1024:
                problems.append(
                    f"usbfs memory limit is {limit} MB but the depth stream needs "
                    f"{ring_bytes / 2**20:.1f} MB: raise "
                    "/sys/module/usbcore/parameters/usbfs_memory_mb (docs/kinect2.md)"
                )
            if accessible and speed >= 4:
                per_interval = iso_bytes_per_interval(dev)
                if per_interval is not None and per_interval < ISO_PACKET_BYTES:
                    problems.append(
                        f"endpoint 0x84 reserves {per_interval} bytes per interval, the depth "
                        f"stream needs {ISO_PACKET_BYTES} (libusb or controller limit)"
                    )
            serial = firmware = None
            if probe and accessible and speed >= 4:
                try:
                    serial, firmware = _probe(dev)
                except CaptureError as exc:
                    problems.append(f"the sensor does not answer commands ({exc})")
            out.append(
                SensorEntry(bus, address, pid, speed, serial, firmware, accessible, tuple(problems))
            )
    return out


def _probe(dev) -> tuple[str, str]:
    from legmocap.capture.kinect2.protocol import (
        CommandChannel,
        parse_firmware_versions,
        parse_serial,
        read_firmware_versions,
        read_serial,
    )

    transport = UsbTransport(dev, reset=False, stream=False)
    try:
        channel = CommandChannel(transport)
        firmware = parse_firmware_versions(channel.execute(read_firmware_versions)).main
        serial = parse_serial(channel.execute(read_serial))
    finally:
        transport.close()
    return serial, firmware


class UsbTransport:
    """pyusb on interface 0 (commands) plus an iso pump process on interface 1."""

    def __init__(
        self,
        dev,
        *,
        reset: bool = True,
        stream: bool = True,
        n_transfers: int | None = None,
        packets_per_transfer: int | None = None,
    ) -> None:
        import usb.core
        import usb.util

        self._usb_util = usb.util
        self.dev = dev
        self.bus, self.address = int(dev.bus), int(dev.address)
        self._pump = None
        try:
            if reset:
                try:
                    dev.reset()
                except usb.core.USBError as exc:
                    if getattr(exc, "backend_error_code", None) in (-4, -5):
                        raise SensorReenumerated("the sensor re-enumerated after reset") from None
                    raise
            try:
                if dev.is_kernel_driver_active(CONTROL_INTERFACE):
                    dev.detach_kernel_driver(CONTROL_INTERFACE)
            except (NotImplementedError, usb.core.USBError):
                pass
            cfg = dev.get_active_configuration() if _has_config(dev) else None
            if cfg is None or cfg.bConfigurationValue != 1:
                dev.set_configuration(1)
            usb.util.claim_interface(dev, CONTROL_INTERFACE)
        except usb.core.USBError as exc:
            raise _translate(exc, f"Kinect v2 at bus {self.bus} address {self.address}") from None
        if stream:
            from legmocap.capture.kinect2.iso import IsoPumpClient

            self._pump = IsoPumpClient(
                self.bus,
                self.address,
                n_transfers=n_transfers,
                packets_per_transfer=packets_per_transfer,
            )

    def control_out(self, request: UsbControlRequest, timeout_ms: int = 1000) -> None:
        import usb.core

        try:
            self.dev.ctrl_transfer(
                request.request_type,
                request.request,
                request.value,
                request.index,
                request.data or None,
                timeout_ms,
            )
        except usb.core.USBError as exc:
            raise _translate(exc, request.name) from None

    def bulk_write(self, endpoint: int, data: bytes, timeout_ms: int) -> int:
        import usb.core

        try:
            return int(self.dev.write(endpoint, data, timeout_ms))
        except usb.core.USBError as exc:
            raise _translate(exc, f"bulk write to 0x{endpoint:02x}") from None

    def bulk_read(self, endpoint: int, size: int, timeout_ms: int) -> bytes:
        import usb.core

        try:
            return bytes(self.dev.read(endpoint, size, timeout_ms))
        except usb.core.USBError as exc:
            raise _translate(exc, f"bulk read from 0x{endpoint:02x}") from None

    def clear_halt(self, endpoint: int) -> None:
        import usb.core

        try:
            self.dev.clear_halt(endpoint)
        except usb.core.USBError as exc:
            log.warning("clear_halt(0x%02x) failed: %s", endpoint, exc)

    def set_alt(self, interface: int, alt: int) -> None:
        if interface != IR_INTERFACE:
            raise UsbError(f"set_alt({interface}, {alt}): only interface 1 switches")
        if self._pump is None:
            raise UsbError("this transport has no depth stream")
        self._pump.set_alt(alt)

    def read_frame(self, timeout_s: float) -> RawDepthFrame | None:
        if self._pump is None:
            return None
        return self._pump.read_frame(timeout_s)

    def stream_stats(self) -> StreamStats:
        return self._pump.stats() if self._pump is not None else StreamStats()

    def close(self) -> None:
        import usb.core

        if self._pump is not None:
            self._pump.close()
            self._pump = None
        try:
            self._usb_util.release_interface(self.dev, CONTROL_INTERFACE)
        except usb.core.USBError:
            pass
        self._usb_util.dispose_resources(self.dev)


def _has_config(dev) -> bool:
    import usb.core

    try:
        dev.get_active_configuration()
        return True
    except usb.core.USBError:
        return False


def open_usb_transport(serial: str | None = None, **options) -> UsbTransport:
    """Open the first usable sensor (or the one with ``serial``)."""
    sensors = list_sensors(probe=serial is not None)
    if not sensors:
        raise CaptureError("no Kinect v2 found (run `legmocap devices`)")
    chosen = [s for s in sensors if serial is None or s.serial == serial]
    if not chosen:
        raise CaptureError(f"no Kinect v2 with serial {serial} (run `legmocap devices`)")
    entry = chosen[0]
    if entry.problems:
        raise CaptureError(f"Kinect v2 at bus {entry.bus}: {entry.problems[0]}")
    import usb.core

    dev = usb.core.find(
        idVendor=VENDOR_ID,
        idProduct=entry.product_id,
        backend=libusb_backend(),
        custom_match=lambda d: d.bus == entry.bus and d.address == entry.address,
    )
    if dev is None:
        raise CaptureError("the Kinect v2 disappeared while opening it")
    try:
        return UsbTransport(dev, **options)
    except SensorReenumerated:
        # as libfreenect2 does: wait, enumerate again, open without a reset
        import time

        time.sleep(1.0)
        again = [
            s
            for s in list_sensors(probe=serial is not None)
            if s.usable and (serial is None or s.serial == serial)
        ]
        if not again:
            raise CaptureError("the Kinect v2 did not come back after its USB reset") from None
        entry = again[0]
        dev = usb.core.find(
            idVendor=VENDOR_ID,
            idProduct=entry.product_id,
            backend=libusb_backend(),
            custom_match=lambda d: d.bus == entry.bus and d.address == entry.address,
        )
        return UsbTransport(dev, **{**options, "reset": False})
