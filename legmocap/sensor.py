"""What a depth source is and what it yields: sensor description and depth frames."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from legmocap.geometry.camera import CameraIntrinsics

__all__ = ["SensorInfo", "DepthFrame", "DepthSource"]


@dataclass(frozen=True)
class SensorInfo:
    """A depth sensor: model (e.g. "Kinect v2", "simulated Kinect v2"), serial, firmware,
    depth intrinsics (with distortion and depth scale)."""

    model: str
    serial: str
    intrinsics: CameraIntrinsics
    firmware: str = ""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DepthFrame:
    """One depth frame: depth (height, width) uint16 in depth units (0 = no reading),
    time in seconds since the recording started, sequence number, optional IR amplitude
    (height, width) float32 and optional undecoded sensor bytes (Kinect v2 ``--raw``)."""

    depth: np.ndarray
    timestamp_s: float
    sequence: int
    ir: np.ndarray | None = None
    raw: bytes | None = None


@runtime_checkable
class DepthSource(Protocol):
    """A source of depth frames (Kinect v2, raw replay, simulator).

    Use as a context manager; ``frames()`` yields until the source ends or the caller stops.
    ``dropped_frames`` counts frames the source knows it lost.
    """

    sensor: SensorInfo

    def __enter__(self) -> DepthSource: ...

    def __exit__(self, *exc: object) -> None: ...

    def frames(self) -> Iterator[DepthFrame]: ...

    @property
    def dropped_frames(self) -> int: ...
