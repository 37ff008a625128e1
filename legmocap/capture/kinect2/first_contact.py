"""First contact with a real sensor: record raw frames, then check them against a flat wall.

:func:`record_raw` keeps the undecoded frames and the sensor's responses in a raw folder
(libfreenect2's replay layout, :mod:`.replay`). :func:`check_flat_wall` decodes such a
folder with both x/z-table row orientations, fits a plane to the wall and reports which
orientation leaves the flatter wall, the distance and the residuals: the measurements that
settle the open questions listed in ``docs/kinect2-first-contact.md``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.capture.kinect2.replay import RawReplaySource, write_raw_folder, write_raw_frame
from legmocap.config import Config
from legmocap.errors import CaptureError

__all__ = ["RecordSummary", "record_raw", "WallFit", "WallReport", "check_flat_wall"]


@dataclass(frozen=True)
class RecordSummary:
    folder: Path
    frames: int
    dropped_frames: int
    seconds: float
    serial: str
    firmware: str


def record_raw(
    folder: str | Path,
    *,
    seconds: float = 5.0,
    frames: int | None = None,
    serial: str | None = None,
    progress: Callable[[int], None] | None = None,
    transport_factory: Callable[[], object] | None = None,
    device_options: dict | None = None,
) -> RecordSummary:
    """Record ``seconds`` (or ``frames``) of raw frames, not decoded, into ``folder``.

    The stop sequence runs however the recording ends (including Ctrl-C).
    """
    from legmocap.capture.kinect2.device import Kinect2Device

    if transport_factory is None:
        from legmocap.capture.kinect2.transport import open_usb_transport

        def transport_factory():
            return open_usb_transport(serial)

    folder = Path(folder)
    device = Kinect2Device(transport_factory(), **(device_options or {}))
    n = 0
    t_start = time.monotonic()
    try:
        device.open()
        device.start()
        write_raw_folder(folder, device.blobs)
        t_start = time.monotonic()
        while (n < frames) if frames is not None else (time.monotonic() - t_start < seconds):
            frame = device.transport.read_frame(2.0)
            if frame is None:
                raise CaptureError("no depth frame for 2 s (run `legmocap devices`)")
            write_raw_frame(folder, frame)
            n += 1
            if progress:
                progress(n)
        dropped = device.transport.stream_stats().dropped_frames
    finally:
        device.close()
    return RecordSummary(
        folder, n, dropped, time.monotonic() - t_start, device.serial, device.firmware
    )


@dataclass(frozen=True)
class WallFit:
    """Plane fit of the mean depth image of a wall under one decoder setting."""

    table_rows: str
    distance_mm: float  # distance of the plane from the camera centre
    normal: tuple[float, float, float]
    rms_mm: float
    p95_mm: float
    top_minus_bottom_mm: float  # mean residual of the top 40 rows minus the bottom 40
    valid_fraction: float

    @property
    def pitch_deg(self) -> float:
        """Tilt of the wall normal up/down (camera y); 0 for a levelled sensor at a plumb wall."""
        return float(np.degrees(np.arcsin(np.clip(self.normal[1], -1, 1))))

    @property
    def yaw_deg(self) -> float:
        return float(np.degrees(np.arcsin(np.clip(self.normal[0], -1, 1))))


@dataclass(frozen=True)
class WallReport:
    folder: Path
    frames: int
    fits: tuple[WallFit, ...]
    temporal_std_mm: float  # median per-pixel std over the frames

    @property
    def flattest(self) -> WallFit:
        """Smallest plane residual (a weak criterion: a wrong row orientation mostly tilts)."""
        return min(self.fits, key=lambda f: f.rms_mm)

    @property
    def most_level(self) -> WallFit:
        """Smallest pitch: the right orientation when the sensor was levelled (spirit level)
        in front of a plumb wall. A wrong orientation tilts the wall by 0.5-2 degrees."""
        return min(self.fits, key=lambda f: abs(f.pitch_deg))


def _fit(points: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares plane with two rounds of 3-sigma rejection: (n, d, residuals)."""
    keep = np.ones(len(points), bool)
    for _ in range(3):
        c = points[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(points[keep] - c, full_matrices=False)
        n = vt[2] if vt[2, 2] > 0 else -vt[2]
        d = float(n @ c)
        res = points @ n - d
        keep = np.abs(res) <= 3 * max(np.std(res[keep]), 1e-6)
    return n, d, res


def check_flat_wall(
    folder: str | Path, config: Config | None = None, *, max_frames: int = 150, roi: float = 0.8
) -> WallReport:
    """Decode a raw folder of a flat wall with both x/z-table orientations and fit planes.

    roi : central fraction of the image (each axis) used for the fit.
    """
    config = config or Config()
    fits = []
    temporal = float("nan")
    n_frames = 0
    for rows in ("output", "processing"):
        src = RawReplaySource(folder, config, with_ir=False, table_rows=rows)
        stack = []
        with src:
            for i, frame in enumerate(src.frames()):
                if i >= max_frames:
                    break
                stack.append(frame.depth.astype(np.float32))
        if not stack:
            raise CaptureError(f"{folder}: no frames to check")
        depth = np.stack(stack)
        n_frames = len(stack)
        valid_all = np.all(depth > 0, axis=0)
        mean = np.where(valid_all, depth.mean(axis=0), 0.0)
        if rows == "output":
            temporal = float(np.median(depth.std(axis=0)[valid_all])) if valid_all.any() else 0.0
        h, w = mean.shape
        mh, mw = int(h * (1 - roi) / 2), int(w * (1 - roi) / 2)
        region = np.zeros_like(valid_all)
        region[mh : h - mh, mw : w - mw] = True
        use = region & valid_all
        if use.sum() < 1000:
            raise CaptureError(f"{folder}: fewer than 1000 valid wall pixels; is a wall in view?")
        cam = src.sensor.intrinsics
        rays = cam.pixel_rays()
        z = mean[use] / 1000.0
        pts = np.column_stack([rays[use][:, 0] * z, rays[use][:, 1] * z, z]) * 1000.0
        n, d, res = _fit(pts, np.nonzero(use)[0])
        rr = np.nonzero(use)[0]
        top = res[rr < mh + 40].mean() if np.any(rr < mh + 40) else np.nan
        bottom = res[rr >= h - mh - 40].mean() if np.any(rr >= h - mh - 40) else np.nan
        inl = np.abs(res) <= 3 * np.std(res) + 1e-9
        fits.append(
            WallFit(
                rows,
                abs(d),
                tuple(float(x) for x in n),
                float(np.sqrt(np.mean(res[inl] ** 2))),
                float(np.percentile(np.abs(res), 95)),
                float(top - bottom),
                float(use.sum() / region.sum()),
            )
        )
    return WallReport(Path(folder), n_frames, tuple(fits), temporal)
