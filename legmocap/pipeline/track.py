"""``track``: a session and a model in, a result file out (resumable).

For every requested trial: frames are read in chunks, processed
(:class:`legmocap.preprocess.processor.FrameProcessor`, with the session's background),
fitted (:class:`legmocap.tracking.tracker.Tracker`), then the coordinates are low-pass
filtered (:mod:`legmocap.kinematics.filtering`) and turned into segment poses, markers and
angles (:func:`kinematics_from_q`), and the lab frame of the exports is found
(:func:`legmocap.kinematics.lab_frame.lab_frame_from_tracking`).

All-zero frames and frames with no subject point left are ``no_data`` and are not given to
the tracker. The result is written atomically at the end.

Resuming: every ``checkpoint_every`` frames (and at the end of each trial) the frames done
so far and the tracker's state are saved in a sidecar ``<out>.partial`` (written
atomically). A later run with the same session (sha256), model (sha256), configuration,
trials and initial pose continues where the last checkpoint stopped, and gives the same
result as an uninterrupted run; any mismatch discards the sidecar. The tracker's state is
taken with its ``get_state()`` / ``set_state()`` methods when it has them, otherwise as its
attributes except those its constructor rebuilds (model, config, intrinsics, index,
initial_q); a tracker whose state cannot be saved restarts an interrupted trial.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from legmocap import __version__
from legmocap.config import Config, config_hash, config_to_dict
from legmocap.errors import FormatError, LegmocapError, TrackingError
from legmocap.formats.atomic import atomic_path
from legmocap.formats.hashing import file_sha256
from legmocap.formats.result_file import STATUS_CODES, Result, TrialResult, write_result
from legmocap.kinematics.angles import angles_from_landmarks
from legmocap.kinematics.cutoff import CutoffAdvice
from legmocap.kinematics.filtering import filter_coordinates, sampling_rate_hz
from legmocap.kinematics.placement import SensorPlacement
from legmocap.models.articulated import (
    COORDINATE_NAMES,
    N_COORDINATES,
    ArticulatedModel,
    forward_kinematics,
    marker_positions,
    unmeasured_angles,
    unmeasured_coordinates,
)
from legmocap.models.symmetry import symmetry_warning
from legmocap.pipeline.filter_check import trial_cutoff_advice
from legmocap.pipeline.model_fit import poorly_fitted
from legmocap.pipeline.placement_check import placement_warnings, trial_placement

__all__ = [
    "track_session",
    "kinematics_from_q",
    "read_initial_pose",
    "partial_path",
    "TrialSummary",
]

log = logging.getLogger(__name__)

#: progress(trial_name, frames_done, n_frames)
ProgressFn = Callable[[str, int, int], None]
#: tracker_factory(model, track_config, intrinsics, initial_q) -> object with .step(cloud)
TrackerFactory = Callable[..., Any]

_CHUNK_FRAMES = 16


@dataclass(frozen=True)
class TrialSummary:
    """Frames per status of one trial (what the CLI prints)."""

    name: str
    n_frames: int
    tracked: int
    reinitialised: int
    failed: int
    no_data: int
    fps: float  # frames processed per second of wall time (this run)
    no_ankle: int = 0  # tracked frames whose foot was not seen (no ankle angle)
    no_pelvis: int = 0  # tracked frames whose pelvis was not seen (held orientation)
    no_shank: int = 0  # tracked frames whose shank was not seen (no hip rotation, knee)
    #: (4,) each segment's median RMS residual over its seen frames (m), and the leg
    #: segments that fit far worse than the others (``model_fit.poorly_fitted``)
    segment_fit_m: tuple[float, ...] = ()
    poor_fit: tuple[str, ...] = ()
    #: the angles the low-pass distorts (``filter_check.trial_cutoff_advice``) and its cut-off
    cutoff_advice: tuple[CutoffAdvice, ...] = ()
    cutoff_hz: float = float("nan")
    #: where the sensor stood (``placement_check.trial_placement``) and what that costs
    placement: SensorPlacement | None = None
    placement_warnings: tuple[str, ...] = ()
    #: what the model's build warned about (``models.symmetry.symmetry_warning``)
    model_warnings: tuple[str, ...] = ()


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


_sha256 = file_sha256


def partial_path(out_path: str | Path) -> Path:
    """The checkpoint sidecar of an output file."""
    out_path = Path(out_path)
    return out_path.with_name(out_path.name + ".partial")


# -- kinematics ---------------------------------------------------------------------------
def kinematics_from_q(
    model: ArticulatedModel, q: np.ndarray
) -> tuple[np.ndarray, tuple[str, ...], np.ndarray, np.ndarray]:
    """Segment poses, markers and the five angles of coordinates q (T, 11).

    Returns (poses_camera (T, 4, 4, 4), marker_names (M,), markers_camera_m (T, M, 3),
    angles_rad (T, 5)); rows where q has a NaN are NaN. The angles are those of
    ``docs/conventions.md`` from the landmarks and joint centres carried by the segments
    (:func:`legmocap.kinematics.angles.angles_from_landmarks`).
    """
    q = np.asarray(q, float).reshape(-1, N_COORDINATES)
    n = len(q)
    names = model.marker_names
    poses = np.full((n, 4, 4, 4), np.nan)
    markers = np.full((n, len(names), 3), np.nan)
    angles = np.full((n, 5), np.nan)
    ok = np.all(np.isfinite(q), axis=1)
    if ok.any():
        p = forward_kinematics(model, q[ok])
        got, m = marker_positions(model, p)
        assert got == names
        poses[ok] = p
        markers[ok] = m
        lm = {name: m[:, i] for i, name in enumerate(names)}
        angles[ok] = angles_from_landmarks(lm, use_given_centres=True)
    return poses, names, markers, angles


def read_initial_pose(path: str | Path) -> np.ndarray:
    """An initial pose q (11,) from a file: ``.npy``; ``.json`` with a list ``"q"`` or a
    mapping coordinate name -> value (``COORDINATE_NAMES``); or text with 11 numbers.
    Radians and metres, camera frame."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: initial pose file not found")
    try:
        if path.suffix.lower() == ".npy":
            q = np.load(path, allow_pickle=False)
        elif path.suffix.lower() == ".json":
            data = json.loads(path.read_text(encoding="utf-8"))
            data = data.get("q", data) if isinstance(data, dict) else data
            if isinstance(data, dict):
                missing = [c for c in COORDINATE_NAMES if c not in data]
                if missing:
                    raise FormatError(f"{path}: initial pose lacks {', '.join(missing)}")
                data = [data[c] for c in COORDINATE_NAMES]
            q = np.asarray(data, float)
        else:
            q = np.asarray(path.read_text(encoding="utf-8").replace(",", " ").split(), float)
    except FormatError:
        raise
    except (ValueError, TypeError, OSError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: cannot read the initial pose ({exc})") from None
    q = np.asarray(q, float).reshape(-1)
    if q.shape != (N_COORDINATES,) or not np.all(np.isfinite(q)):
        raise FormatError(f"{path}: initial pose must be {N_COORDINATES} finite numbers")
    return q


# -- checkpoints --------------------------------------------------------------------------
_PER_FRAME = {
    "q": ((N_COORDINATES,), np.float64, np.nan),
    "status": ((), np.int8, STATUS_CODES["no_data"]),
    "converged": ((), np.bool_, False),
    "iterations": ((), np.int32, 0),
    "rmse_m": ((), np.float64, np.nan),
    "inlier_ratio": ((), np.float64, np.nan),  # NaN: no fit (no data)
    "segment_rmse_m": ((4,), np.float64, np.nan),
    "segment_inliers": ((4,), np.int32, 0),
    "segment_coverage": ((4,), np.float64, np.nan),  # NaN: too few points to test
    "segment_observed": ((4,), np.bool_, False),  # False: the depth image did not see it
}


def _empty_arrays(n: int) -> dict[str, np.ndarray]:
    return {k: np.full((n, *shape), fill, dtype) for k, (shape, dtype, fill) in _PER_FRAME.items()}


#: tracker attributes rebuilt by its constructor from (model, config, intrinsics,
#: initial_q): left out of the checkpointed state
_CONSTRUCTOR_ATTRS = frozenset({"model", "config", "intrinsics", "index", "initial_q"})
_MAX_STATE_BYTES = 16 << 20


def _tracker_state(tracker: Any) -> bytes | None:
    """The tracker's mutable state as bytes (``get_state()``, else its attributes but
    those its constructor rebuilds), or None when it cannot be saved."""
    try:
        if hasattr(tracker, "get_state") and hasattr(tracker, "set_state"):
            state = tracker.get_state()
        else:
            state = {k: v for k, v in vars(tracker).items() if k not in _CONSTRUCTOR_ATTRS}
        data = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001 - any failure means "no state"
        log.debug("tracker state cannot be saved (%s): checkpoints at trial ends only", exc)
        return None
    if len(data) > _MAX_STATE_BYTES:
        log.debug("tracker state is %d bytes: checkpoints at trial ends only", len(data))
        return None
    return data


def _restore_tracker(tracker: Any, state: bytes) -> Any:
    """A freshly constructed tracker with the saved state put back."""
    obj = pickle.loads(state)  # noqa: S301 - our own sidecar, validated by hashes
    if hasattr(tracker, "get_state") and hasattr(tracker, "set_state"):
        tracker.set_state(obj)
    else:
        vars(tracker).update(obj)
    return tracker


def _write_partial(path: Path, key: str, done: dict[str, dict]) -> None:
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["legmocap_kind"] = "track_partial"
            f.attrs["key"] = key
            for name, d in done.items():
                g = f.create_group(name)
                g.attrs["n_done"] = d["n_done"]
                g.attrs["complete"] = d["complete"]
                g.attrs["elapsed_s"] = d.get("elapsed_s", 0.0)
                for k in _PER_FRAME:
                    g.create_dataset(k, data=d["arrays"][k][: d["n_done"]])
                if d.get("state") is not None:
                    g.create_dataset("tracker_state", data=np.void(d["state"]))


def _read_partial(path: Path, key: str) -> dict[str, dict]:
    if not path.exists():
        return {}
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("legmocap_kind") != "track_partial" or f.attrs.get("key") != key:
                log.warning("%s: checkpoint of another run; starting afresh", path)
                return {}
            out = {}
            for name, g in f.items():
                state = g["tracker_state"][()].tobytes() if "tracker_state" in g else None
                out[name] = {
                    "n_done": int(g.attrs["n_done"]),
                    "complete": bool(g.attrs["complete"]),
                    "elapsed_s": float(g.attrs.get("elapsed_s", 0.0)),
                    "arrays": {k: g[k][()] for k in _PER_FRAME},
                    "state": state,
                }
            return out
    except (OSError, KeyError, ValueError) as exc:
        log.warning("%s: unreadable checkpoint (%s); starting afresh", path, exc)
        return {}


# -- the pipeline -------------------------------------------------------------------------
def _record(arrays: dict[str, np.ndarray], i: int, fit: Any) -> None:
    status = STATUS_CODES.get(str(fit.status))
    if status is None:
        raise TrackingError(f"tracker returned unknown status {fit.status!r}")
    arrays["status"][i] = status
    tracked = status in (STATUS_CODES["tracked"], STATUS_CODES["reinitialised"])
    arrays["q"][i] = np.asarray(fit.q, float) if tracked else np.nan
    arrays["converged"][i] = bool(fit.converged)
    arrays["iterations"][i] = int(fit.iterations)
    arrays["rmse_m"][i] = float(fit.rmse_m)
    arrays["inlier_ratio"][i] = float(fit.inlier_ratio)
    arrays["segment_rmse_m"][i] = np.asarray(fit.segment_rmse_m, float)
    arrays["segment_inliers"][i] = np.asarray(getattr(fit, "segment_inliers", np.zeros(4)), int)
    arrays["segment_coverage"][i] = np.asarray(
        getattr(fit, "segment_coverage", np.full(4, np.nan)), float
    )
    arrays["segment_observed"][i] = np.asarray(
        getattr(fit, "segment_observed", np.full(4, tracked)), bool
    )


def _default_tracker_factory() -> TrackerFactory:
    try:
        from legmocap.tracking.tracker import Tracker
    except ImportError as exc:  # pragma: no cover - until the tracker exists
        raise TrackingError(f"the tracker is not available ({exc})") from None
    return Tracker


def _finish_trial(
    name: str,
    times_s: np.ndarray,
    fps: float,
    arrays: dict[str, np.ndarray],
    model: ArticulatedModel,
    config: Config,
    floor_plane: np.ndarray,
    notes: dict,
) -> TrialResult:
    q = arrays["q"]
    raw = TrialResult(  # what follows from q is filled in by filter_trial
        name=name,
        times_s=np.asarray(times_s, float),
        status=arrays["status"].astype(np.int8),
        q=q,
        q_filtered=np.full(q.shape, np.nan),
        poses_camera=np.full((len(q), 4, 4, 4), np.nan),
        marker_names=model.marker_names,
        markers_camera_m=np.full((len(q), len(model.marker_names), 3), np.nan),
        angles_rad_raw=np.full((len(q), 5), np.nan),
        angles_rad=np.full((len(q), 5), np.nan),
        rmse_m=arrays["rmse_m"],
        inlier_ratio=arrays["inlier_ratio"],
        iterations=arrays["iterations"],
        converged=arrays["converged"],
        segment_rmse_m=arrays["segment_rmse_m"],
        segment_inliers=arrays["segment_inliers"],
        segment_coverage=arrays["segment_coverage"],
        segment_observed=arrays["segment_observed"],
    )
    tc = config.track
    out = filter_trial(raw, model, tc.filter_cutoff_hz, tc.filter_order, floor_plane,
                       config.export.lab_frame_frames, notes, fps=fps)  # fmt: skip
    foot_unseen = out.tracked & ~out.measured & ~out.shank_unseen
    if foot_unseen.any():
        notes["ankle"] = (f"{int(foot_unseen.sum())} tracked frames without the ankle "
                          "(foot not seen)")  # fmt: skip
    if out.shank_unseen.any():
        notes["shank"] = (f"{int(out.shank_unseen.sum())} tracked frames without hip "
                          "rotation, knee and ankle (shank not seen)")  # fmt: skip
    return out


def filter_trial(
    trial: TrialResult,
    model: ArticulatedModel,
    cutoff_hz: float,
    order: int,
    floor_plane: np.ndarray,
    lab_frame_frames: int,
    notes: dict | None = None,
    fps: float | None = None,
) -> TrialResult:
    """The trial with everything that follows from its raw q recomputed: q low-passed
    (``filter_coordinates`` at ``cutoff_hz``, ``order`` per pass; the ankle, hip rotation
    and knee in runs of their own where the foot or shank was not seen), the segment poses,
    markers and angles (raw and filtered, NaN where not measured) and the lab frame
    (``lab_frame_from_tracking`` over the first ``lab_frame_frames`` tracked frames).

    ``legmocap track`` calls it once per trial, ``legmocap refilter`` again with another
    cut-off. notes : filled with "filter" (when not filtered) and "lab_frame"; fps : the
    rate when the times have fewer than two frames."""
    notes = {} if notes is None else notes
    q, times_s = trial.q, np.asarray(trial.times_s, float)
    fs = sampling_rate_hz(times_s) or fps
    tracked = trial.tracked
    observed = trial.segment_observed
    if observed is None:
        observed = np.ones((len(q), 4), bool)
    # a tracked frame whose foot (shank) the depth image did not see: no ankle (no hip
    # rotation, knee and ankle); the chain's prediction carries them, not a measurement
    gaps = {c: tracked & g for c, g in unmeasured_coordinates(observed).items()}
    q_f = q.copy()
    if np.isfinite(q).all(axis=1).any() and fs is not None and cutoff_hz < fs / 2:
        q_f = filter_coordinates(q, fs, cutoff_hz, order, times_s=times_s, column_gaps=gaps)
    elif np.isfinite(q).any():
        notes["filter"] = f"not filtered: cut-off {cutoff_hz} Hz >= Nyquist {(fs or 0) / 2}"
    _, _, _, angles_raw = kinematics_from_q(model, q)
    poses, names, markers, angles = kinematics_from_q(model, q_f)
    no_angle = tracked[:, None] & unmeasured_angles(observed)
    angles_raw[no_angle] = np.nan
    angles[no_angle] = np.nan
    T_lab_camera = np.eye(4)
    try:
        from legmocap.kinematics.lab_frame import lab_frame_from_tracking

        T_lab_camera = lab_frame_from_tracking(
            floor_plane, poses, tracked, n_frames=lab_frame_frames
        )
        notes["lab_frame"] = "lab_frame_from_tracking"
    except ImportError:  # pragma: no cover - until the lab frame module exists
        notes["lab_frame"] = "identity (legmocap.kinematics.lab_frame not available)"
    except LegmocapError as exc:
        notes["lab_frame"] = f"identity ({exc})"
        log.warning("trial %s: %s", trial.name, exc)
    return dataclasses.replace(
        trial,
        q_filtered=q_f,
        poses_camera=poses,
        marker_names=names,
        markers_camera_m=markers,
        angles_rad_raw=angles_raw,
        angles_rad=angles,
        T_lab_camera=T_lab_camera,
    )


def track_session(
    session_path: str | Path,
    model_path: str | Path,
    out_path: str | Path,
    config: Config | None = None,
    trials: list[str] | tuple[str, ...] | None = None,
    progress: ProgressFn | None = None,
    initial_pose: str | Path | np.ndarray | None = None,
    *,
    tracker_factory: TrackerFactory | None = None,
    checkpoint_every: int = 150,
    summaries: list[TrialSummary] | None = None,
) -> Path:
    """Track the trials of a session with a model and write the result file.

    Parameters
    ----------
    session_path, model_path : the inputs (read-only); out_path : the result ``.h5``.
    config : the resolved configuration (``preprocess``, ``track``, ``export`` are used).
    trials : names of the trials to track (default: every trial of the session).
    progress : called as ``progress(trial, frames_done, n_frames)`` after every chunk.
    initial_pose : a q (11,) or a file (:func:`read_initial_pose`) for the first frame.
    tracker_factory : ``factory(model, track_config, intrinsics, initial_q)`` making the
        per-trial tracker (default :class:`legmocap.tracking.tracker.Tracker`).
    checkpoint_every : frames between checkpoints of the ``.partial`` sidecar.
    summaries : if given, a :class:`TrialSummary` per trial is appended to it.

    Returns the result path. Raises FormatError for unreadable inputs and TrackingError
    when a trial is unknown or the session has none; no output is written then.
    """
    from legmocap.formats.model_file import read_model
    from legmocap.formats.session import open_session
    from legmocap.preprocess.processor import FrameProcessor

    config = config or Config()
    session_path, model_path, out_path = Path(session_path), Path(model_path), Path(out_path)
    started = _utc_now()
    model = read_model(model_path)
    if isinstance(initial_pose, str | Path):
        q0 = read_initial_pose(initial_pose)
    elif initial_pose is not None:
        q0 = np.asarray(initial_pose, float).reshape(-1)
        if q0.shape != (N_COORDINATES,) or not np.all(np.isfinite(q0)):
            raise TrackingError(f"initial pose must be {N_COORDINATES} finite numbers")
    else:
        q0 = None
    factory = tracker_factory or _default_tracker_factory()
    if not out_path.parent.is_dir():
        raise FormatError(f"{out_path.parent}: output folder does not exist")
    with open_session(session_path) as session:
        available = session.trials
        if not available:
            raise TrackingError(f"{session_path}: the session has no trial to track")
        names = list(dict.fromkeys(trials)) if trials else list(available)
        unknown = [n for n in names if n not in available]
        if unknown:
            raise TrackingError(
                f"{session_path}: no trial {unknown[0]!r} (trials: {', '.join(available)})"
            )
        session_sha = _sha256(session_path)
        model_sha = _sha256(model_path)
        cfg_hash = config_hash(config, ("preprocess", "track", "export"))
        key = json.dumps(
            {
                "session": session_sha,
                "model": model_sha,
                "config": cfg_hash,
                "trials": names,
                "initial_pose": None if q0 is None else q0.tolist(),
                "version": __version__,
            },
            sort_keys=True,
        )
        partial = partial_path(out_path)
        done = _read_partial(partial, key)
        background = session.background
        bg_depth = background.read_depth() if background is not None else None
        notes: dict[str, Any] = {}
        if background is None:
            notes["background"] = "none in the session: no background subtraction, no floor"
            log.warning("%s: no background recording", session_path)
        intr = session.intrinsics
        processor = FrameProcessor(intr, bg_depth, config.preprocess)
        floor = processor.floor_plane
        results: dict[str, TrialResult] = {}
        trial_notes: dict[str, dict] = {}
        model_warnings = tuple(w for w in [symmetry_warning(model.provenance)] if w)
        for name in names:
            rec = available[name]
            n = rec.n_frames
            arrays = _empty_arrays(n)
            # the floor normal tells the first-frame search which way is up: without it the
            # search also tries the leg upside down (and is ~3x slower)
            tracker = (
                factory(model, config.track, intr, q0, floor_plane=floor)
                if tracker_factory is None
                else factory(model, config.track, intr, q0)
            )
            start = 0
            elapsed = 0.0
            prev = done.get(name)
            tnotes: dict[str, Any] = {}
            if prev is not None and (prev["complete"] or prev["state"] is not None):
                k = prev["n_done"]
                for a in _PER_FRAME:
                    arrays[a][:k] = prev["arrays"][a][:k]
                if not prev["complete"]:
                    tracker = _restore_tracker(tracker, prev["state"])
                start = k
                elapsed = prev["elapsed_s"]
                tnotes["resumed_at_frame"] = k
                log.info("trial %s: resuming at frame %d of %d", name, k, n)
            times = rec.times_s
            t_run = time.perf_counter()
            since = 0
            state = None
            if progress is not None:
                progress(name, start, n)
            for c0 in range(start, n, _CHUNK_FRAMES):
                c1 = min(n, c0 + _CHUNK_FRAMES)
                block = rec.read_depth(c0, c1)
                for j in range(c1 - c0):
                    i = c0 + j
                    depth = block[j]
                    if not depth.any():
                        arrays["status"][i] = STATUS_CODES["no_data"]
                        continue
                    cloud = processor.process(depth, float(times[i]))
                    if cloud.is_empty:
                        arrays["status"][i] = STATUS_CODES["no_data"]
                        continue
                    _record(arrays, i, tracker.step(cloud))
                since += c1 - c0
                if since >= checkpoint_every and c1 < n:
                    since = 0
                    state = _tracker_state(tracker)
                    if state is not None:
                        done[name] = {
                            "n_done": c1,
                            "complete": False,
                            "arrays": arrays,
                            "state": state,
                            "elapsed_s": elapsed + time.perf_counter() - t_run,
                        }
                        _write_partial(partial, key, done)
                if progress is not None:
                    progress(name, c1, n)
            run_s = time.perf_counter() - t_run
            done[name] = {
                "n_done": n,
                "complete": True,
                "arrays": arrays,
                "state": None,
                "elapsed_s": elapsed + run_s,
            }
            _write_partial(partial, key, done)
            tnotes["tracking_wall_s"] = round(elapsed + run_s, 3)
            offsets = getattr(tracker, "tissue_offsets_m", None)
            if offsets is not None:  # the soft tissue against the scan's ({}: not measured)
                tnotes["tissue_offsets_mm"] = {k: round(1e3 * v, 2) for k, v in offsets.items()}
            results[name] = _finish_trial(
                name, times, rec.fps, arrays, model, config, floor, tnotes
            )
            trial_notes[name] = tnotes
            if summaries is not None:
                c, tc = results[name].status_counts(), config.track
                summaries.append(
                    TrialSummary(
                        name=name,
                        n_frames=n,
                        tracked=c["tracked"],
                        reinitialised=c["reinitialised"],
                        failed=c["failed"],
                        no_data=c["no_data"],
                        fps=(n - start) / run_s if run_s > 0 else float("nan"),
                        no_ankle=int(np.sum(results[name].tracked & ~results[name].measured)),
                        no_pelvis=int(np.sum(results[name].pelvis_unseen)),
                        no_shank=int(np.sum(results[name].shank_unseen)),
                        segment_fit_m=tuple(float(v) for v in results[name].segment_fit_m),
                        poor_fit=poorly_fitted(results[name].segment_fit_m),
                        cutoff_advice=trial_cutoff_advice(
                            results[name], tc.filter_cutoff_hz, tc.filter_order
                        ),  # fmt: skip
                        cutoff_hz=tc.filter_cutoff_hz,
                        placement=(placed := trial_placement(results[name])),
                        placement_warnings=placement_warnings(placed),
                        model_warnings=model_warnings,
                    )
                )
        provenance = {
            "legmocap_version": __version__,
            "created_utc": _utc_now(),
            "started_utc": started,
            "session_path": str(session_path.resolve()),
            "session_sha256": session_sha,
            "model_path": str(model_path.resolve()),
            "model_sha256": model_sha,
            "config_hash": cfg_hash,
            "solver": config.track.solver,
            "initial_pose": None if q0 is None else q0.tolist(),
            "notes": notes,
            "trials": trial_notes,
        }
        result = Result(
            model=model,
            intrinsics=intr,
            floor_plane=floor,
            trials=results,
            config=config_to_dict(config),
            provenance=provenance,
            subject_id=session.subject_id or model.subject_id,
            body_mass_kg=session.body_mass_kg,
        )
    write_result(out_path, result)
    partial.unlink(missing_ok=True)
    return out_path
