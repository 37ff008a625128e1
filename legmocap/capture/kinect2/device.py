"""The Kinect v2 as a device (open / start / stop / close) and as a DepthSource.

Sequences follow libfreenect2 ``src/libfreenect2.cpp`` (``openDevice``, ``open``,
``startStreams``, ``stop``, ``close``; ``../shared/research/kinect2-protocol.md``
sections 4 and 6). The stop sequence runs on every exit path: ``with`` blocks, generator
close, Ctrl-C (KeyboardInterrupt unwinds through ``__exit__``) and interpreter exit
(``atexit``). Each stop step is tried even when an earlier one fails.
"""

from __future__ import annotations

import atexit
import logging
import time
import weakref
from collections.abc import Callable, Iterator
from typing import Any

from legmocap.capture.kinect2 import protocol as P
from legmocap.capture.kinect2.decoder import DepthDecoder
from legmocap.capture.kinect2.replay import (
    decoder_from_blobs,
    decoder_params_from_config,
    sensor_info_from_blobs,
)
from legmocap.capture.kinect2.stream import TIMESTAMP_TICK_S, StreamStats
from legmocap.capture.kinect2.transport import Transport, UsbError
from legmocap.config import Config
from legmocap.errors import CaptureError
from legmocap.sensor import DepthFrame, SensorInfo

__all__ = ["Kinect2Device", "Kinect2Source", "open_kinect2_source"]

log = logging.getLogger(__name__)


class Kinect2Device:
    """Protocol-level control of one sensor over a :class:`Transport`.

    ``blobs`` holds the raw responses read by :meth:`start` (names of
    :data:`legmocap.capture.kinect2.replay.BLOB_FILES`).
    """

    def __init__(
        self,
        transport: Transport,
        *,
        sleep: Callable[[float], None] = time.sleep,
        status_polls: int = 50,
    ) -> None:
        self.transport = transport
        self.channel = P.CommandChannel(transport)
        self.sleep = sleep
        self.status_polls = status_polls
        self.blobs: dict[str, bytes] = {}
        self.serial = ""
        self.firmware = ""
        self.state = "closed"

    # ------------------------------------------------------------------ open / close

    def open(self) -> None:
        """USB 3 link set-up: isoch delay, IR off, U1/U2, SEL (may fail), suspend."""
        t = self.transport
        t.control_out(P.set_isoch_delay())
        t.set_alt(P.IR_INTERFACE, 0)
        t.control_out(P.set_u1_enable())
        t.control_out(P.set_u2_enable())
        try:
            t.control_out(P.set_sel())
        except UsbError as exc:  # libfreenect2: "always fails ... TRANSFER_OVERFLOW"
            log.info("SET_SEL failed (expected on some hosts): %s", exc)
        t.control_out(P.set_function_suspend(True))
        self.state = "open"

    def close(self) -> None:
        if self.state == "closed":
            return
        try:
            if self.state in ("streaming", "starting"):
                self.stop()
            self.channel.execute(P.set_mode, True, 0x00640064)
            self.channel.execute(P.set_mode, False)
        except CaptureError as exc:
            log.warning("close: %s", exc)
        finally:
            self.state = "closed"
            self.transport.close()

    # ------------------------------------------------------------------ start / stop

    def start(self) -> None:
        """Read firmware, serial, parameters and P0 tables, then start the depth stream."""
        if self.state != "open":
            raise CaptureError(f"cannot start a Kinect v2 that is {self.state}")
        ex = self.channel.execute
        self.transport.control_out(P.set_function_suspend(False))
        self.blobs["kinect2_firmware"] = ex(P.read_firmware_versions)
        self.firmware = P.parse_firmware_versions(self.blobs["kinect2_firmware"]).main
        self.blobs["kinect2_hardware_info"] = ex(P.read_hardware_info)
        self.blobs["kinect2_serial"] = ex(P.read_serial)
        self.serial = P.parse_serial(self.blobs["kinect2_serial"])
        self.blobs["kinect2_depth_params"] = ex(P.read_depth_params)
        P.parse_depth_params(self.blobs["kinect2_depth_params"])  # fail early
        self.blobs["kinect2_p0_tables"] = ex(P.read_p0_tables)
        P.parse_p0_tables(self.blobs["kinect2_p0_tables"])
        self.blobs["kinect2_color_params"] = ex(P.read_color_params)
        ex(P.set_mode, True, 0x00640064)
        ex(P.set_mode, False)
        for i in range(self.status_polls):
            status = P.parse_status(ex(P.read_status))
            if status & 1:
                break
            if i == self.status_polls - 1:
                log.warning("status 0x090000 never became ready (last 0x%08x)", status)
            else:
                self.sleep(0.1)
        ex(P.init_streams)
        self.state = "starting"
        try:
            self.transport.set_alt(P.IR_INTERFACE, 1)
        except UsbError as exc:
            raise CaptureError(
                f"the sensor refused the isochronous depth interface ({exc}): the USB 3 host "
                "controller cannot reserve ~270 MB/s (try another port or controller)"
            ) from None
        ex(P.read_status)
        ex(P.set_streaming, True)
        self.state = "streaming"

    def stop(self) -> None:
        """The full stop sequence; every step is attempted, the first failure re-raised."""
        if self.state not in ("streaming", "starting"):
            return
        errors: list[Exception] = []

        def attempt(fn, *args) -> None:
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - keep stopping, report the first
                log.warning("stop: %s", exc)
                errors.append(exc)

        ex = self.channel.execute
        attempt(self.transport.set_alt, P.IR_INTERFACE, 0)
        attempt(ex, P.set_mode, True, 0x00640064)
        attempt(ex, P.set_mode, False)
        attempt(ex, P.stop_command)
        attempt(ex, P.set_streaming, False)
        for _ in range(2):
            attempt(ex, P.set_mode, True)
            attempt(ex, P.set_mode, False)
        attempt(self.transport.control_out, P.set_function_suspend(True))
        self.state = "open"
        if errors and not isinstance(errors[0], KeyboardInterrupt):
            raise CaptureError(f"Kinect v2 stop sequence: {errors[0]}")


_LIVE: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _stop_all() -> None:  # pragma: no cover - interpreter exit
    for src in list(_LIVE):
        src.close()


class Kinect2Source:
    """A :class:`~legmocap.sensor.DepthSource` streaming and decoding a live sensor.

    ``sensor.extra`` holds the raw responses (``kinect2_p0_tables``,
    ``kinect2_depth_params``, ... : store them with ``add_sensor_blob``); frames carry
    ``raw`` bytes when ``raw=True``.
    """

    def __init__(
        self,
        transport_factory: Callable[[], Transport],
        config: Config,
        *,
        raw: bool = False,
        with_ir: bool = True,
        frame_timeout_s: float = 2.0,
        backend: str = "auto",
        device_options: dict | None = None,
        **options: Any,
    ) -> None:
        self._factory = transport_factory
        self.config = config
        self.raw = raw
        self.with_ir = with_ir
        self.frame_timeout_s = frame_timeout_s
        self.backend = backend
        self.device_options = device_options or {}
        self.decoder_params = decoder_params_from_config(config.capture, **options)
        self.device: Kinect2Device | None = None
        self.decoder: DepthDecoder | None = None
        self.sensor: SensorInfo | None = None  # type: ignore[assignment]
        self._stats = StreamStats()
        self._stats_time = -1e9
        self.stop_error: Exception | None = None

    def __enter__(self) -> Kinect2Source:
        self.device = Kinect2Device(self._factory(), **self.device_options)
        _LIVE.add(self)
        try:
            self.device.open()
            self.device.start()
            self.decoder = decoder_from_blobs(
                self.device.blobs, self.decoder_params, backend=self.backend
            )
            self.sensor = sensor_info_from_blobs(self.device.blobs, self.decoder)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        device, self.device = self.device, None
        _LIVE.discard(self)
        if device is None:
            return
        try:
            self._stats = device.transport.stream_stats()
        except Exception:  # noqa: BLE001 - statistics are best effort
            pass
        try:
            device.stop()
        except CaptureError as exc:
            self.stop_error = exc
            log.warning("%s", exc)
        finally:
            device.close()

    @property
    def provides_raw(self) -> bool:
        """Frames carry ``raw`` bytes (``raw=True``)."""
        return self.raw

    @property
    def dropped_frames(self) -> int:
        """Frames the sensor sent that were lost (refreshed at most twice a second)."""
        now = time.monotonic()
        if self.device is not None and now - self._stats_time > 0.5:
            self._stats = self.device.transport.stream_stats()
            self._stats_time = now
        return self._stats.dropped_frames

    def frames(self) -> Iterator[DepthFrame]:
        if self.device is None or self.decoder is None:
            raise CaptureError("use the Kinect v2 source inside a `with` block")
        t0 = None
        transport = self.device.transport
        while self.device is not None:
            raw = transport.read_frame(self.frame_timeout_s)
            if raw is None:
                raise CaptureError(
                    f"no depth frame from the Kinect v2 for {self.frame_timeout_s:.0f} s "
                    "(USB bandwidth or usbfs memory; run `legmocap devices`)"
                )
            if t0 is None:
                t0 = raw.timestamp
            depth, ir = self.decoder.decode_u16(raw.data)
            yield DepthFrame(
                depth=depth,
                timestamp_s=(raw.timestamp - t0) * TIMESTAMP_TICK_S,
                sequence=raw.sequence,
                ir=ir if self.with_ir else None,
                raw=raw.data if self.raw else None,
            )


def open_kinect2_source(argument: str | None, config: Config, **options: Any) -> Kinect2Source:
    """``--source kinect2[:SERIAL]``. Options: ``raw`` (keep undecoded frames),
    ``with_ir``, ``table_rows``, ``mirror``, ``backend``, ``transport_factory`` (tests)."""
    factory = options.pop("transport_factory", None)
    if factory is None:
        from legmocap.capture.kinect2.transport import open_usb_transport

        serial = argument or None

        def factory() -> Transport:
            return open_usb_transport(serial)

    return Kinect2Source(factory, config, **options)
