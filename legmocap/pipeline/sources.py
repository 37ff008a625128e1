"""Open a depth source from its command-line spec.

``sim[:MOTION]`` the simulated Kinect v2 (``legmocap.simulate.stream``),
``kinect2[:SERIAL]`` a Kinect v2 over USB (``legmocap.capture.kinect2``),
``kinect2-raw:DIR`` a folder of raw Kinect v2 frames in libfreenect2's replay layout.
"""

from __future__ import annotations

import importlib
from typing import Any

from legmocap.config import Config
from legmocap.errors import CaptureError
from legmocap.sensor import DepthSource

__all__ = ["open_source", "SOURCES"]

#: prefix -> "module:factory"; factory(argument: str | None, config: Config, **options)
SOURCES: dict[str, str] = {
    "sim": "legmocap.simulate.stream:open_simulated_source",
    "kinect2": "legmocap.capture.kinect2.device:open_kinect2_source",
    "kinect2-raw": "legmocap.capture.kinect2.replay:open_raw_replay_source",
}


def open_source(spec: str, config: Config, **options: Any) -> DepthSource:
    """The depth source named by ``spec`` (see module docstring); not yet entered."""
    prefix, _, argument = spec.partition(":")
    if prefix not in SOURCES:
        raise CaptureError(f"unknown source {spec!r} (use one of: {', '.join(SOURCES)})")
    module, attr = SOURCES[prefix].split(":")
    factory = getattr(importlib.import_module(module), attr)
    return factory(argument or None, config, **options)
