"""Ground truth of simulated recordings and scans (``.npz``), written atomically.

A trial truth file holds one entry per *nominal* frame (dropped frames included, listed in
``dropped_frames``), in the camera frame of the recording. Keys shared with
``../shared/data/truth/sample.npz``::

    times (T,) s            angles (T, 5) deg (from the truth landmarks, conventions.md)
    landmarks (T, 11, 3) m  names (11,) order legmocap.kinematics.landmarks.LANDMARKS
    joint_centres (T, 3, 3) jc_names (3,) RHJC, RKJC, RAJC
    angle_names (5,)        commanded_angles (T, 5) deg (the simulator's joint coordinates)
    camera_centre (3,)      camera_rotation (3, 3): the camera in the lab frame

and the extras: ``q`` (T, 11) (legmocap.models.articulated layout), ``segment_poses``
(T, 4, 4, 4) ``T_camera_segment`` (pelvis, thigh, shank, foot; origins as the model's),
``T_lab_camera`` (4, 4) (lab = OpenSim convention, origin on the floor between the feet at
rest), ``floor_plane`` (4,) camera frame, ``extra_landmarks`` (T, k, 3) with
``extra_names`` (RPER, NAVEL), ``dropped_frames`` / ``zero_frames`` (indices into times),
``meta`` (JSON: motion, body, fps, effects, seed, legmocap version).

A scan truth file holds the scan's per-point true segment ids (``segment_ids`` (n,) int8,
``segment_names``), the true landmarks (``landmarks`` (11, 3) and extras), the placed
landmarks written to the ``.pp`` file (``placed_landmarks``), ``T_scan_body`` (4, 4), the
true surface of the scan pose (``surface_vertices`` (n, 3), ``surface_triangles`` (m, 3):
closed parts that may overlap; distances to it measure a fused surface) and, for scan
recordings, ``camera_poses`` (k, 4, 4) ``T_scan_camera`` per frame and ``camera_times``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_path

__all__ = [
    "TrialTruth",
    "ScanTruth",
    "write_trial_truth",
    "read_trial_truth",
    "write_scan_truth",
    "read_scan_truth",
]


@dataclass(frozen=True)
class TrialTruth:
    """Ground truth of one simulated trial (see module docstring for shapes)."""

    times_s: np.ndarray
    angles_deg: np.ndarray
    commanded_angles_deg: np.ndarray
    angle_names: tuple[str, ...]
    landmarks_m: np.ndarray
    names: tuple[str, ...]
    joint_centres_m: np.ndarray
    jc_names: tuple[str, ...]
    q: np.ndarray
    segment_poses: np.ndarray
    T_lab_camera: np.ndarray
    floor_plane: np.ndarray
    extra_landmarks_m: np.ndarray
    extra_names: tuple[str, ...]
    dropped_frames: np.ndarray
    zero_frames: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def landmark_dict(self) -> dict[str, np.ndarray]:
        """name -> (T, 3) for landmarks, extras and joint centres."""
        out = {n: self.landmarks_m[:, k] for k, n in enumerate(self.names)}
        out.update({n: self.extra_landmarks_m[:, k] for k, n in enumerate(self.extra_names)})
        out.update({n: self.joint_centres_m[:, k] for k, n in enumerate(self.jc_names)})
        return out


@dataclass(frozen=True)
class ScanTruth:
    """Ground truth of a simulated scan."""

    segment_ids: np.ndarray
    segment_names: tuple[str, ...]
    landmarks_m: dict[str, np.ndarray]
    placed_landmarks_m: dict[str, np.ndarray]
    joint_centres_m: dict[str, np.ndarray]
    T_scan_body: np.ndarray
    camera_poses: np.ndarray | None = None
    camera_times_s: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    surface_vertices_m: np.ndarray | None = None
    surface_triangles: np.ndarray | None = None


def _save(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def write_trial_truth(path: str | Path, truth: TrialTruth) -> Path:
    """Write a trial truth ``.npz`` (atomically)."""
    path = Path(path)
    t = truth
    return _save(
        path,
        {
            "kind": np.array("legmocap-sim-trial-truth"),
            "times": t.times_s,
            "angles": t.angles_deg,
            "commanded_angles": t.commanded_angles_deg,
            "angle_names": np.array(t.angle_names),
            "landmarks": t.landmarks_m,
            "names": np.array(t.names),
            "joint_centres": t.joint_centres_m,
            "jc_names": np.array(t.jc_names),
            "q": t.q,
            "segment_poses": t.segment_poses,
            "segment_names": np.array(("pelvis", "thigh", "shank", "foot")),
            "T_lab_camera": t.T_lab_camera,
            "camera_centre": t.T_lab_camera[:3, 3],
            "camera_rotation": t.T_lab_camera[:3, :3],
            "floor_plane": t.floor_plane,
            "extra_landmarks": t.extra_landmarks_m,
            "extra_names": np.array(t.extra_names),
            "dropped_frames": np.asarray(t.dropped_frames, np.int64),
            "zero_frames": np.asarray(t.zero_frames, np.int64),
            "meta": np.array(json.dumps(t.meta, sort_keys=True)),
        },
    )


def _load(path: Path, kind: str, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (OSError, ValueError) as exc:
        raise FormatError(f"{path}: not a readable .npz file ({exc})") from None
    if str(data.get("kind", "")) != kind:
        raise FormatError(f"{path}: not a legmocap {kind.split('-', 2)[-1]} file")
    missing = [k for k in keys if k not in data]
    if missing:
        raise FormatError(f"{path}: missing array {missing[0]!r}")
    return data


def read_trial_truth(path: str | Path) -> TrialTruth:
    """Read a trial truth ``.npz`` written by :func:`write_trial_truth`."""
    path = Path(path)
    keys = (
        "times", "angles", "commanded_angles", "angle_names", "landmarks", "names",
        "joint_centres", "jc_names", "q", "segment_poses", "T_lab_camera", "floor_plane",
        "extra_landmarks", "extra_names", "dropped_frames", "zero_frames", "meta",
    )  # fmt: skip
    d = _load(path, "legmocap-sim-trial-truth", keys)
    n = len(d["times"])
    for k in ("angles", "landmarks", "joint_centres", "q", "segment_poses"):
        if len(d[k]) != n:
            raise FormatError(f"{path}: {k} has {len(d[k])} frames, times has {n}")
    return TrialTruth(
        times_s=d["times"],
        angles_deg=d["angles"],
        commanded_angles_deg=d["commanded_angles"],
        angle_names=tuple(str(x) for x in d["angle_names"]),
        landmarks_m=d["landmarks"],
        names=tuple(str(x) for x in d["names"]),
        joint_centres_m=d["joint_centres"],
        jc_names=tuple(str(x) for x in d["jc_names"]),
        q=d["q"],
        segment_poses=d["segment_poses"],
        T_lab_camera=d["T_lab_camera"],
        floor_plane=d["floor_plane"],
        extra_landmarks_m=d["extra_landmarks"],
        extra_names=tuple(str(x) for x in d["extra_names"]),
        dropped_frames=d["dropped_frames"],
        zero_frames=d["zero_frames"],
        meta=json.loads(str(d["meta"])),
    )


def _dict_arrays(prefix: str, d: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    names = list(d)
    return {
        f"{prefix}_names": np.array(names),
        prefix: np.stack([np.asarray(d[n], float) for n in names]) if names else np.zeros((0, 3)),
    }


def write_scan_truth(path: str | Path, truth: ScanTruth) -> Path:
    """Write a scan truth ``.npz`` (atomically)."""
    arrays = {
        "kind": np.array("legmocap-sim-scan-truth"),
        "segment_ids": np.asarray(truth.segment_ids, np.int8),
        "segment_names": np.array(truth.segment_names),
        "T_scan_body": truth.T_scan_body,
        "meta": np.array(json.dumps(truth.meta, sort_keys=True)),
        **_dict_arrays("landmarks", truth.landmarks_m),
        **_dict_arrays("placed_landmarks", truth.placed_landmarks_m),
        **_dict_arrays("joint_centres", truth.joint_centres_m),
    }
    if truth.camera_poses is not None:
        arrays["camera_poses"] = truth.camera_poses
        arrays["camera_times"] = truth.camera_times_s
    if truth.surface_vertices_m is not None:
        arrays["surface_vertices"] = truth.surface_vertices_m
        arrays["surface_triangles"] = np.asarray(truth.surface_triangles, np.int32)
    return _save(Path(path), arrays)


def read_scan_truth(path: str | Path) -> ScanTruth:
    """Read a scan truth ``.npz`` written by :func:`write_scan_truth`."""
    path = Path(path)
    keys = ("segment_ids", "segment_names", "landmarks", "placed_landmarks", "T_scan_body")
    d = _load(path, "legmocap-sim-scan-truth", keys)

    def as_dict(prefix: str) -> dict[str, np.ndarray]:
        return {str(n): d[prefix][k] for k, n in enumerate(d[f"{prefix}_names"])}

    return ScanTruth(
        segment_ids=d["segment_ids"],
        segment_names=tuple(str(x) for x in d["segment_names"]),
        landmarks_m=as_dict("landmarks"),
        placed_landmarks_m=as_dict("placed_landmarks"),
        joint_centres_m=as_dict("joint_centres"),
        T_scan_body=d["T_scan_body"],
        camera_poses=d.get("camera_poses"),
        camera_times_s=d.get("camera_times"),
        meta=json.loads(str(d["meta"])) if "meta" in d else {},
        surface_vertices_m=d.get("surface_vertices"),
        surface_triangles=d.get("surface_triangles"),
    )
