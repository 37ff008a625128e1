"""The result file (HDF5): tracked kinematics of a session's trials (docs/result-format.md).

Layout::

    /                 attrs legmocap_kind="result", format_version, legmocap_version,
                      created_utc, subject_id, body_mass_kg (NaN = not given),
                      config_json, provenance_json, status_codes_json
    /model            the tracked model (legmocap.formats.model_file.write_model_group)
    /camera           attrs intrinsics_json; dataset floor_plane (4,)
    /trials/<name>    attrs n_frames, n_tracked; datasets times_s (T,), status (T,) int8,
                      q (T, 11), q_filtered (T, 11), poses_camera (T, 4, 4, 4),
                      marker_names (M,) str, markers_camera_m (T, M, 3),
                      markers_lab_m (T, M, 3) (derived: T_lab_camera applied),
                      angles_rad_raw (T, 5), angles_rad (T, 5), rmse_m (T,),
                      inlier_ratio (T,), iterations (T,) int32, converged (T,) bool,
                      segment_rmse_m (T, 4), segment_inliers (T, 4) int32,
                      segment_coverage (T, 4), segment_observed (T, 4) bool,
                      T_lab_camera (4, 4)

Every array has time as its first axis; NaN where a frame was not tracked (the ankle angle
also where the foot was not seen: ``segment_observed``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from legmocap import __version__
from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_path
from legmocap.formats.h5attrs import open_checked, plain, to_json, utc_now
from legmocap.formats.model_file import read_model_group, write_model_group
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import transform_points
from legmocap.kinematics.landmarks import ANGLES
from legmocap.models.articulated import N_COORDINATES, SEGMENTS, ArticulatedModel

__all__ = [
    "FORMAT_VERSION",
    "SUPPORTED_VERSIONS",
    "STATUS_CODES",
    "STATUS_NAMES",
    "TrialResult",
    "Result",
    "write_result",
    "read_result",
    "describe",
    "segment_fit_text",
]

FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
STATUS_CODES: dict[str, int] = {"tracked": 0, "reinitialised": 1, "failed": 2, "no_data": 3}
STATUS_NAMES: dict[int, str] = {v: k for k, v in STATUS_CODES.items()}
_STR = h5py.string_dtype()

#: dataset name -> (shape after T with M = markers, dtype)
_TRIAL_ARRAYS: dict[str, tuple[tuple, Any]] = {
    "times_s": ((), np.float64),
    "status": ((), np.int8),
    "q": ((N_COORDINATES,), np.float64),
    "q_filtered": ((N_COORDINATES,), np.float64),
    "poses_camera": ((len(SEGMENTS), 4, 4), np.float64),
    "markers_camera_m": (("M", 3), np.float64),
    "angles_rad_raw": ((len(ANGLES),), np.float64),
    "angles_rad": ((len(ANGLES),), np.float64),
    "rmse_m": ((), np.float64),
    "inlier_ratio": ((), np.float64),
    "iterations": ((), np.int32),
    "converged": ((), np.bool_),
    "segment_rmse_m": ((len(SEGMENTS),), np.float64),
}
#: per-frame datasets added in format 1 files by later versions: optional on reading
#: (absent: None), written with their fill value when a trial has none
_OPTIONAL_ARRAYS: dict[str, tuple[tuple, Any, Any]] = {
    "segment_inliers": ((len(SEGMENTS),), np.int32, 0),
    "segment_coverage": ((len(SEGMENTS),), np.float64, np.nan),
    "segment_observed": ((len(SEGMENTS),), np.bool_, True),
}


@dataclass(frozen=True)
class TrialResult:
    """The tracked kinematics of one trial (T frames, M markers); see module docstring.

    status : (T,) int8 codes of :data:`STATUS_CODES`; q : (T, 11) raw (NaN where not
    tracked); q_filtered, poses_camera (T, 4, 4, 4), markers_camera_m (T, M, 3), angles_rad
    (T, 5) from the filtered q; angles_rad_raw from the raw q (order ``ANGLES``);
    T_lab_camera (4, 4) maps camera to the lab frame of the exports.
    """

    name: str
    times_s: np.ndarray
    status: np.ndarray
    q: np.ndarray
    q_filtered: np.ndarray
    poses_camera: np.ndarray
    marker_names: tuple[str, ...]
    markers_camera_m: np.ndarray
    angles_rad_raw: np.ndarray
    angles_rad: np.ndarray
    rmse_m: np.ndarray
    inlier_ratio: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    segment_rmse_m: np.ndarray
    T_lab_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    #: (T, 4) data inliers and model-side coverage per segment (None in older files)
    segment_inliers: np.ndarray | None = None
    segment_coverage: np.ndarray | None = None
    #: (T, 4) bool, False where the depth image did not see the segment (None in older
    #: files: all seen); a tracked frame whose foot was not seen has no ankle angle
    segment_observed: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(len(self.times_s))

    @property
    def tracked(self) -> np.ndarray:
        """(T,) bool: status tracked or reinitialised."""
        s = np.asarray(self.status)
        return (s == STATUS_CODES["tracked"]) | (s == STATUS_CODES["reinitialised"])

    @property
    def measured(self) -> np.ndarray:
        """(T,) bool: tracked with all five angles measured (the foot seen): the frames
        the exports carry."""
        if self.segment_observed is None:
            return self.tracked
        return self.tracked & np.asarray(self.segment_observed, bool)[:, 3]

    @property
    def shank_unseen(self) -> np.ndarray:
        """(T,) bool: tracked with the shank not seen (blurred by a fast swing): the hip
        flexion and adduction are measured there, the hip rotation, knee and ankle are not
        (not ``measured``)."""
        if self.segment_observed is None:
            return np.zeros(len(self.tracked), bool)
        return self.tracked & ~np.asarray(self.segment_observed, bool)[:, 2]

    @property
    def pelvis_unseen(self) -> np.ndarray:
        """(T,) bool: tracked with the pelvis not seen (hidden behind the arm or the flexed
        thigh): its orientation there is the tracker's held prediction, which the hip
        angles rest on."""
        if self.segment_observed is None:
            return np.zeros(len(self.tracked), bool)
        return self.tracked & ~np.asarray(self.segment_observed, bool)[:, 0]

    @property
    def segment_fit_m(self) -> np.ndarray:
        """(4,) each segment's median RMS residual (m) over the tracked frames where the
        depth image saw it (NaN: never): how well the model's surface fits this trial."""
        rms = np.asarray(self.segment_rmse_m, float)
        seen = np.broadcast_to(self.tracked[:, None], rms.shape).copy()
        if self.segment_observed is not None:
            seen &= np.asarray(self.segment_observed, bool)
        out = np.full(rms.shape[1], np.nan)
        for k in range(rms.shape[1]):
            v = rms[seen[:, k], k]
            v = v[np.isfinite(v)]
            if len(v):
                out[k] = float(np.median(v))
        return out

    @property
    def markers_lab_m(self) -> np.ndarray:
        """(T, M, 3) markers in the lab frame."""
        return transform_points(np.asarray(self.T_lab_camera), self.markers_camera_m)

    def status_counts(self) -> dict[str, int]:
        """Frames per status name."""
        s = np.asarray(self.status)
        return {name: int(np.sum(s == code)) for name, code in STATUS_CODES.items()}


@dataclass(frozen=True)
class Result:
    """A result file in memory: the model, camera, floor, trials, config and provenance."""

    model: ArticulatedModel
    intrinsics: CameraIntrinsics
    floor_plane: np.ndarray
    trials: dict[str, TrialResult]
    config: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    subject_id: str = ""
    body_mass_kg: float | None = None


def _shape(spec: tuple, m: int) -> tuple:
    return tuple(m if s == "M" else s for s in spec)


def _validate_trial(trial: TrialResult) -> None:
    t = len(np.asarray(trial.times_s))
    m = len(trial.marker_names)
    for name, (spec, _) in _TRIAL_ARRAYS.items():
        arr = np.asarray(getattr(trial, name))
        want = (t, *_shape(spec, m))
        if arr.shape != want:
            raise FormatError(f"trial {trial.name!r}: {name} has shape {arr.shape}, not {want}")
    for name, (spec, _, _) in _OPTIONAL_ARRAYS.items():
        value = getattr(trial, name)
        if value is not None and np.asarray(value).shape != (t, *spec):
            raise FormatError(
                f"trial {trial.name!r}: {name} has shape {np.asarray(value).shape}, "
                f"not {(t, *spec)}"
            )
    if np.asarray(trial.T_lab_camera).shape != (4, 4):
        raise FormatError(f"trial {trial.name!r}: T_lab_camera must be (4, 4)")
    bad = set(np.unique(np.asarray(trial.status)).tolist()) - set(STATUS_NAMES)
    if bad:
        raise FormatError(f"trial {trial.name!r}: unknown status codes {sorted(bad)}")
    if not trial.name or "/" in trial.name:
        raise FormatError(f"trial name {trial.name!r} is not valid")


def write_result(path: str | Path, result: Result) -> Path:
    """Write a result file atomically (replacing ``path``); returns the path."""
    path = Path(path)
    for trial in result.trials.values():
        _validate_trial(trial)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            a = f.attrs
            a["legmocap_kind"] = "result"
            a["format_version"] = FORMAT_VERSION
            a["legmocap_version"] = __version__
            a["created_utc"] = str(result.provenance.get("created_utc", utc_now()))
            a["subject_id"] = str(result.subject_id)
            mass = result.body_mass_kg
            a["body_mass_kg"] = float("nan") if mass is None else float(mass)
            a["config_json"] = to_json(result.config)
            a["provenance_json"] = to_json(result.provenance)
            a["status_codes_json"] = to_json(STATUS_CODES)
            write_model_group(f.create_group("model"), result.model)
            cam = f.create_group("camera")
            cam.attrs["intrinsics_json"] = to_json(result.intrinsics.to_dict())
            cam.create_dataset("floor_plane", data=np.asarray(result.floor_plane, np.float64))
            trials = f.create_group("trials")
            for name, trial in result.trials.items():
                g = trials.create_group(name)
                g.attrs["n_frames"] = trial.n_frames
                g.attrs["n_tracked"] = int(trial.tracked.sum())
                for key, (_, dtype) in _TRIAL_ARRAYS.items():
                    data = np.asarray(getattr(trial, key)).astype(dtype)
                    opts = {"compression": "gzip", "compression_opts": 4} if data.size > 64 else {}
                    g.create_dataset(key, data=data, **opts)
                for key, (spec, dtype, fill) in _OPTIONAL_ARRAYS.items():
                    value = getattr(trial, key)
                    if value is None:
                        value = np.full((trial.n_frames, *spec), fill, dtype)
                    g.create_dataset(key, data=np.asarray(value).astype(dtype))
                g.create_dataset("marker_names", data=np.array(trial.marker_names, dtype=_STR))
                g.create_dataset("T_lab_camera", data=np.asarray(trial.T_lab_camera, np.float64))
                g.create_dataset("markers_lab_m", data=trial.markers_lab_m, compression="gzip")
    return path


def _open(path: Path) -> h5py.File:
    return open_checked(path, "result", SUPPORTED_VERSIONS, ("model", "camera", "trials"))


def _read_trial(g: h5py.Group, path: Path) -> TrialResult:
    name = g.name.rsplit("/", 1)[-1]
    values: dict[str, Any] = {}
    for key in (*_TRIAL_ARRAYS, "marker_names", "T_lab_camera"):
        if key not in g or not isinstance(g[key], h5py.Dataset):
            raise FormatError(f"{path}: missing dataset {g.name}/{key}")
        values[key] = g[key][()]
    names = tuple(plain(n) for n in values.pop("marker_names").tolist())
    optional = {
        k: np.asarray(g[k][()], dtype=dtype)
        for k, (_, dtype, _) in _OPTIONAL_ARRAYS.items()
        if k in g and isinstance(g[k], h5py.Dataset)
    }
    trial = TrialResult(
        name=name,
        marker_names=names,
        **{
            k: np.asarray(v, dtype=_TRIAL_ARRAYS[k][1])
            for k, v in values.items()
            if k in _TRIAL_ARRAYS
        },
        T_lab_camera=np.asarray(values["T_lab_camera"], np.float64),
        **optional,
    )
    try:
        _validate_trial(trial)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from None
    return trial


def read_result(path: str | Path) -> Result:
    """The result file at ``path`` (validated)."""
    path = Path(path)
    with _open(path) as f:
        try:
            a = f.attrs
            model = read_model_group(f["model"], path)
            intr = CameraIntrinsics.from_dict(
                json.loads(plain(f["camera"].attrs["intrinsics_json"]))
            )
            floor = np.asarray(f["camera"]["floor_plane"][()], np.float64)
            trials = {name: _read_trial(g, path) for name, g in f["trials"].items()}
            mass = float(a.get("body_mass_kg", float("nan")))
            return Result(
                model=model,
                intrinsics=intr,
                floor_plane=floor,
                trials=trials,
                config=json.loads(plain(a.get("config_json", "{}"))),
                provenance=json.loads(plain(a.get("provenance_json", "{}"))),
                subject_id=str(plain(a.get("subject_id", ""))),
                body_mass_kg=mass if math.isfinite(mass) else None,
            )
        except FormatError:
            raise
        except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
            raise FormatError(f"{path}: malformed result file ({exc})") from None


def segment_fit_text(segment_fit_m: np.ndarray) -> str:
    """``"pelvis 3.2, thigh 2.9, ..."``: ``TrialResult.segment_fit_m`` in mm, the segments
    never seen left out."""
    return ", ".join(
        f"{seg} {1e3 * v:.1f}"
        for seg, v in zip(SEGMENTS, segment_fit_m, strict=True)
        if np.isfinite(v)
    )


def describe(path: str | Path) -> str:
    """A human-readable summary of a result file (several lines)."""
    path = Path(path)
    result = read_result(path)
    prov = result.provenance
    lines = [
        f"{path}: legmocap result (format {FORMAT_VERSION}), made by legmocap "
        f"{prov.get('legmocap_version', '?')} on {prov.get('created_utc', '?')}",
        f"  subject: {result.subject_id or '(not given)'}; session: "
        f"{prov.get('session_path', '?')}; solver: {prov.get('solver', '?')}",
    ]
    floor = result.floor_plane
    if np.all(np.isfinite(floor)):
        lines.append(f"  floor: camera {floor[3]:.3f} m above it")
    else:
        lines.append("  floor: not found (lab frame from the pelvis)")
    for name, t in result.trials.items():
        c = t.status_counts()
        dur = float(t.times_s[-1] - t.times_s[0]) if t.n_frames > 1 else 0.0
        tr = t.tracked
        rmse = float(np.nanmedian(t.rmse_m[tr])) * 1000 if tr.any() else float("nan")
        lines.append(
            f"  trial {name}: {t.n_frames} frames ({dur:.2f} s), tracked {c['tracked']}, "
            f"re-initialised {c['reinitialised']}, failed {c['failed']}, no data "
            f"{c['no_data']}; median RMS residual {rmse:.1f} mm"
        )
        if tr.any():
            deg = np.degrees(t.angles_rad[tr])
            rng = ", ".join(
                f"{a} {np.nanmin(deg[:, i]):.0f}..{np.nanmax(deg[:, i]):.0f}"
                for i, a in enumerate(ANGLES)
            )
            lines.append(f"    angles (deg): {rng}")
            lines.append(
                f"    model fit (median RMS residual where seen, mm): "
                f"{segment_fit_text(t.segment_fit_m)}"
            )
    return "\n".join(lines)
