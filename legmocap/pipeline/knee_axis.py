"""``legmocap model calibrate-knee``: a model with the functional knee axis of a tracked trial.

Reads a session and a result file tracked from it (the result holds the model it was
tracked with), picks frames of one trial spread over its knee range (tracked, every
segment seen), processes them again from the session's depth, estimates the knee's
hinge axis (``tracking.axis_calibration``) and writes the model with its epicondyles and
hinge turned to it (``models.functional_axes``), atomically. Track the trials again with
the new model: the thigh's mediolateral axis then follows the knee's motion instead of
the marked epicondyles. Nothing is written when the trial flexes the knee too little.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.config import Config, config_from_dict
from legmocap.errors import ConfigError, FormatError, TrackingError
from legmocap.formats.hashing import file_sha256
from legmocap.formats.model_file import write_model
from legmocap.formats.result_file import read_result
from legmocap.models.articulated import KNEE_COORDINATE
from legmocap.models.functional_axes import with_knee_axis
from legmocap.tracking.axis_calibration import (
    N_FRAMES,
    KneeAxisCalibration,
    calibrate_knee_axis,
    select_frames,
)
from legmocap.tracking.terms import frame_data

__all__ = ["KneeAxisOutcome", "calibrate_knee_model"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class KneeAxisOutcome:
    """What :func:`calibrate_knee_model` wrote: the model path, the trial used and the
    calibration (:class:`~legmocap.tracking.axis_calibration.KneeAxisCalibration`)."""

    path: Path
    trial: str
    calibration: KneeAxisCalibration


@dataclass(frozen=True)
class CalibrationFrames:
    """What :func:`calibration_frames` loads: the result file read, the trial chosen, its
    picked frame indices (k,), their FrameData, the session's intrinsics and the
    configuration they were processed with."""

    result: object
    trial: str
    picked: np.ndarray
    frames: list
    intrinsics: object
    config: Config


def calibrate_knee_model(
    session_path: str | Path,
    result_path: str | Path,
    out_path: str | Path,
    config: Config | None = None,
    trial: str | None = None,
    n_frames: int = N_FRAMES,
) -> KneeAxisOutcome:
    """Write ``out_path``, the result's model with the functional knee axis of ``trial``
    (default: the trial whose usable frames span the widest knee range). The frames are
    processed and fitted with the result's recorded frame processing and tracking
    configuration (``config`` for the rest, and where the result has none).

    Raises FormatError for unreadable inputs or a result tracked from another session,
    TrackingError for an unknown trial or one that flexes the knee too little; no output
    is written then."""
    loaded = calibration_frames(session_path, result_path, out_path, config, trial, n_frames)
    result, trial, picked = loaded.result, loaded.trial, loaded.picked
    calibration = calibrate_knee_axis(result.model, loaded.frames,
                                      list(result.trials[trial].q[picked]), loaded.config.track,
                                      loaded.intrinsics)  # fmt: skip
    log.info("trial %s: knee axis turned %.2f deg (%d frames)", trial, calibration.turned_deg,
             calibration.n_frames)  # fmt: skip
    model = with_knee_axis(
        result.model,
        calibration.axis_thigh,
        provenance={
            "result": str(result_path),
            "result_sha256": file_sha256(result_path),
            "trial": trial,
            "frames": [int(i) for i in picked],
            "knee_range_deg": [round(float(v), 1) for v in calibration.knee_range_deg],
            "placed_axis_thigh": [float(v) for v in calibration.placed_axis_thigh],
        },
    )
    path = write_model(out_path, model, model.provenance.get("config"))
    return KneeAxisOutcome(path, trial, calibration)


def calibration_frames(
    session_path: str | Path,
    result_path: str | Path,
    out_path: str | Path,
    config: Config | None,
    trial: str | None,
    n_frames: int,
) -> CalibrationFrames:
    """The frames the knee calibration fits (:class:`CalibrationFrames`). The trial is
    ``trial`` or the one whose usable frames span the widest knee range; :func:`select_frames`
    picks n_frames of its frames (usable: tracked, or the segments each frame saw), which
    are processed again from the session's depth with the result's recorded frame
    processing and tracking configuration (``config`` for the rest, and where the result
    has none).

    Raises FormatError for unreadable inputs, a missing output folder or a result tracked
    from another session, TrackingError for an unknown trial or one that flexes the knee
    too little."""
    from legmocap.formats.session import open_session
    from legmocap.preprocess.processor import FrameProcessor

    config = config or Config()
    session_path, result_path, out_path = Path(session_path), Path(result_path), Path(out_path)
    if not out_path.parent.is_dir():
        raise FormatError(f"{out_path.parent}: output folder does not exist")
    result = read_result(result_path)
    config = _as_tracked(result.config, config)
    tracked_from = result.provenance.get("session_sha256")
    if tracked_from and tracked_from != file_sha256(session_path):
        raise FormatError(f"{result_path} was not tracked from {session_path}")
    usable = {  # tracked q (NaN elsewhere) and the segments seen
        name: tr.tracked if tr.segment_observed is None else tr.segment_observed
        for name, tr in result.trials.items()
    }
    if trial is None:
        trial = max(usable, key=lambda n: _knee_span(result.trials[n].q, usable[n]), default=None)
    if trial is None or trial not in result.trials:
        raise TrackingError(
            f"{result_path}: no trial {trial!r} (trials: {', '.join(result.trials)})"
        )
    tr = result.trials[trial]
    picked = select_frames(tr.q, usable[trial], n_frames)
    with open_session(session_path) as session:
        if trial not in session.trials:
            raise FormatError(f"{session_path}: no trial {trial!r}")
        rec = session.trials[trial]
        if rec.n_frames != tr.n_frames:
            raise FormatError(f"{result_path} was not tracked from {session_path}")
        background = session.background
        bg_depth = background.read_depth() if background is not None else None
        processor = FrameProcessor(session.intrinsics, bg_depth, config.preprocess)
        rng = np.random.default_rng(0)
        frames = []
        for i in picked:
            cloud = processor.process(rec.read_depth(int(i), int(i) + 1)[0], float(tr.times_s[i]))
            frames.append(frame_data(cloud, config.track, rng))
        intrinsics = session.intrinsics
    return CalibrationFrames(result, trial, picked, frames, intrinsics, config)


def _as_tracked(recorded: dict, config: Config) -> Config:
    """``config`` with the frame processing and tracking the result was made with (its
    recorded configuration), so that the frames are processed and fitted as they were
    tracked; ``config`` itself when the record is missing or not readable."""
    stages = {k: recorded[k] for k in ("preprocess", "track") if isinstance(recorded.get(k), dict)}
    if not stages:
        return config
    try:
        return config_from_dict(stages, base=config)
    except ConfigError as exc:
        log.warning("the result's configuration is not readable (%s): using the current one", exc)
        return config


def _knee_span(q: np.ndarray, usable: np.ndarray) -> float:
    """The knee range (deg) of the frames :func:`select_frames` may use; -1 when it would
    refuse the trial."""
    try:
        picked = select_frames(q, usable, n_frames=len(q))
    except TrackingError:
        return -1.0
    return float(np.degrees(np.ptp(np.asarray(q, float)[picked, KNEE_COORDINATE])))
