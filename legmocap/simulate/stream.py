"""The simulated Kinect v2 as a live depth source (``--source sim[:MOTION]``).

It streams like a real sensor: frames at the frame rate in real time (``realtime=True``),
timestamps from the start of streaming, the chosen motion looped for as long as the caller
reads, the simulated glitches (dropped frames, the all-zero frame) included and counted in
``dropped_frames``. The renderer is slower than 30 Hz with every effect on, so one loop of
the motion is pre-rendered when the source is entered (at most ``max_frames`` frames).
``sim:background`` streams the empty room, ``sim:scan`` a depth camera circling the standing
subject (300 deg in ``max_frames`` frames, default 2 s), as a scan recording is made.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from legmocap.config import Config
from legmocap.errors import CaptureError, LegmocapError
from legmocap.sensor import DepthFrame, SensorInfo
from legmocap.simulate.effects import effects_preset
from legmocap.simulate.motions import MOTIONS
from legmocap.simulate.simulator import TrialSimulator

__all__ = ["SimulatedSource", "open_simulated_source"]

log = logging.getLogger(__name__)


class SimulatedSource:
    """A DepthSource over a pre-rendered loop of a simulated recording."""

    def __init__(
        self,
        simulator: TrialSimulator,
        *,
        realtime: bool = True,
        max_frames: int | None = None,
        progress: Callable[[int, int], None] | None = None,
    ):
        self.simulator = simulator
        self.sensor: SensorInfo = simulator.sensor
        self.realtime = realtime
        self.max_frames = max_frames
        self.progress = progress
        self._loop: list[np.ndarray | None] = []
        self._dropped = 0
        self._entered = False

    def __enter__(self) -> SimulatedSource:
        sim = self.simulator
        n = len(sim) if self.max_frames is None else min(len(sim), max(1, self.max_frames))
        dropped = set(sim.dropped.tolist())
        log.info("pre-rendering %d simulated frames", n)
        self._loop = []
        for i in range(n):
            self._loop.append(None if i in dropped else sim.render(i))
            if self.progress:
                self.progress(i + 1, n)
        self._entered = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._loop = []
        self._entered = False

    @property
    def dropped_frames(self) -> int:
        return self._dropped

    @property
    def fps(self) -> float:
        return self.simulator.fps

    def frames(self) -> Iterator[DepthFrame]:
        """Frames until the caller stops (the loop repeats forever)."""
        if not self._entered:
            raise CaptureError("simulated source: use it as a context manager (with ...:)")
        period = 1.0 / self.simulator.fps
        start = time.monotonic()
        k = 0
        n = len(self._loop)
        while True:
            depth = self._loop[k % n]
            due = start + k * period
            if self.realtime:
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if depth is None:
                self._dropped += 1
            else:
                yield DepthFrame(depth=depth, timestamp_s=k * period, sequence=k)
            k += 1


class _ScanPath:
    """The frames of a depth camera circling the standing subject (``sim:scan``)."""

    def __init__(self, body: str, n_frames: int, fps: float, effects, seed: int):
        import dataclasses

        from legmocap.simulate.body import build_body
        from legmocap.simulate.scan import scan_camera_path

        self.body = build_body(body)
        self.fps = fps
        self.poses = scan_camera_path(self.body, n_frames)
        self.effects = dataclasses.replace(
            effects, dropped_frames=False, zero_frame=False, arm_occlusion=False
        )
        self.seed = seed
        self.dropped = np.zeros(0, np.int64)
        self.sensor = TrialSimulator(self.body, None, duration_s=0.1).sensor

    def __len__(self) -> int:
        return len(self.poses)

    def render(self, i: int) -> np.ndarray:
        sim = TrialSimulator(
            self.body, "still", fps=self.fps, duration_s=0.1, effects=self.effects,
            seed=self.seed * 1000 + i, T_body_camera=self.poses[i],
        )  # fmt: skip
        return sim.render(0)


def open_simulated_source(argument: str | None, config: Config, **options: Any) -> SimulatedSource:
    """The simulated Kinect v2 (see module docstring).

    argument : a motion of ``legmocap.simulate.motions.MOTIONS`` (default ``flex90``),
    ``background`` (the empty room) or ``scan`` (a camera circling the standing subject).
    options : body ("medium"), level ("realistic"), seed (0), fps (config.capture.fps),
    realtime (True), max_frames (None: one loop), progress (callback(done, total)).
    """
    motion = argument or "flex90"
    known = {"body", "level", "seed", "fps", "realtime", "max_frames", "progress"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise CaptureError(f"simulated source: unknown option {unknown[0]!r}")
    if motion not in ("background", "scan") and motion not in MOTIONS:
        raise CaptureError(
            f"unknown simulated motion {motion!r} "
            f"(use one of: {', '.join(MOTIONS)}, background, scan)"
        )
    fps = float(options.get("fps") or config.capture.fps)
    try:
        effects = effects_preset(
            options.get("level", "realistic"),
            min_depth_m=config.capture.min_depth_m,
            max_depth_m=config.capture.max_depth_m,
            edge_filter=config.capture.edge_aware_filter,
        )
        if motion == "scan":
            n = int(options.get("max_frames") or 2 * fps)
            sim = _ScanPath(
                options.get("body", "medium"), n, fps, effects, int(options.get("seed", 0))
            )
            return SimulatedSource(
                sim,  # type: ignore[arg-type]
                realtime=bool(options.get("realtime", True)),
                progress=options.get("progress"),
            )
        sim = TrialSimulator(
            options.get("body", "medium"),
            None if motion == "background" else motion,
            fps=fps,
            effects=effects,
            seed=int(options.get("seed", 0)),
            duration_s=1.0 if motion == "background" else None,
        )
    except LegmocapError as exc:
        raise CaptureError(f"simulated source: {exc}") from None
    return SimulatedSource(
        sim,
        realtime=bool(options.get("realtime", True)),
        max_frames=options.get("max_frames"),
        progress=options.get("progress"),
    )
