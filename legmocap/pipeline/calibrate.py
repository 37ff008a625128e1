"""``legmocap calibrate-depth``: the sensor's depth offset from a session's background.

The background recording of the empty scene (``capture --background``) sees the wall straight
ahead of the sensor; with its perpendicular distance measured (laser distance meter), the
systematic depth offset of the sensor follows (:mod:`legmocap.preprocess.depth_calibration`).
The result can be written into a configuration file (``[preprocess] depth_offset_m``; the
other values of an existing file are kept) for ``legmocap --config FILE track ...``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from legmocap.config import Config, dump_toml, load_config
from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text
from legmocap.preprocess.depth_calibration import DepthCalibration, depth_offset_from_wall

__all__ = ["calibrate_depth", "MAX_BACKGROUND_FRAMES"]

#: background frames averaged (per-pixel median)
MAX_BACKGROUND_FRAMES = 30


def calibrate_depth(
    session_path: str | Path,
    wall_distance_m: float,
    config_out: str | Path | None = None,
    *,
    window_px: int = 61,
) -> tuple[DepthCalibration, Config | None]:
    """The depth offset of the session's sensor; with ``config_out``, that configuration file
    (created, or updated keeping its other values) gets ``[preprocess] depth_offset_m``.
    Returns the calibration and the configuration written (None without ``config_out``)."""
    from legmocap.formats.session import open_session

    with open_session(session_path) as session:
        background = session.background
        if background is None or background.n_frames == 0:
            raise FormatError(
                f"{session_path}: the session has no background recording (record the empty "
                "scene with `legmocap capture --background`)"
            )
        n = min(background.n_frames, MAX_BACKGROUND_FRAMES)
        frames = background.read_depth(0, n)
        intrinsics = session.intrinsics
    cal = depth_offset_from_wall(frames, intrinsics, wall_distance_m, window_px)
    if config_out is None:
        return cal, None
    out = Path(config_out)
    if not out.parent.is_dir():
        raise FormatError(f"{out.parent}: output folder does not exist")
    base = load_config(out) if out.exists() else Config()
    config = dataclasses.replace(
        base, preprocess=dataclasses.replace(base.preprocess, depth_offset_m=round(cal.offset_m, 5))
    )
    atomic_write_text(out, dump_toml(config))
    return cal, config
