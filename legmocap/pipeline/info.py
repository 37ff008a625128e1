"""``legmocap info``: a text summary of any file legmocap reads or writes.

Sessions, recording folders, MATLAB recordings, PLY scans and landmark files are
described here; model and result files (root attribute ``legmocap_kind``) by the
``describe`` function of their format module.
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.geometry.camera import CameraIntrinsics

__all__ = ["describe_file", "describe_intrinsics", "KIND_DESCRIBERS"]

#: legmocap_kind -> module whose describe(path) -> str summarises the file
KIND_DESCRIBERS: dict[str, str] = {
    "model": "legmocap.formats.model_file",
    "result": "legmocap.formats.result_file",
}


def describe_intrinsics(k: CameraIntrinsics) -> str:
    d = k.distortion
    return (
        f"{k.width}x{k.height} px, fx {k.fx:.3f} fy {k.fy:.3f} cx {k.cx:.3f} cy {k.cy:.3f} px; "
        f"distortion k1 {d[0]:.6g} k2 {d[1]:.6g} p1 {d[2]:.6g} p2 {d[3]:.6g} k3 {d[4]:.6g}; "
        f"depth scale {k.depth_scale:g} units/m"
    )


def _rate(times_s: np.ndarray) -> str:
    if len(times_s) < 2:
        return "rate n/a"
    return f"{1.0 / float(np.median(np.diff(times_s))):.2f} Hz"


def _result_checks(path: Path) -> str:
    """Per trial of a result: where the sensor stood and the warnings of ``legmocap track``
    about it and about the low-pass cut-off (``placement_check``, ``filter_check``); first
    the model build's warning (``models.symmetry.symmetry_warning``)."""
    from legmocap.formats.result_file import read_result
    from legmocap.models.symmetry import symmetry_warning
    from legmocap.pipeline.filter_check import advice_text, configured_cutoff_advice
    from legmocap.pipeline.placement_check import (
        placement_text,
        placement_warnings,
        trial_placement,
    )

    result = read_result(path)
    track = result.config.get("track", {}) if isinstance(result.config, dict) else {}
    model_warning = symmetry_warning(result.model.provenance)
    lines = [f"  warning: model: {model_warning}"] if model_warning else []
    for name, trial in result.trials.items():
        placed = trial_placement(trial)
        if placed is not None:
            lines.append(f"  trial {name}: sensor {placement_text(placed)}")
        warnings = list(placement_warnings(placed))
        found, cutoff = configured_cutoff_advice(trial, track)
        if found:
            warnings.append(advice_text(found, cutoff))
        lines += [f"    warning: {w}" for w in warnings]
    if not lines:
        return ""
    return "\n  checks (as legmocap track prints them):" + "".join("\n  " + ln for ln in lines)


def describe_file(path: str | Path) -> str:
    """A multi-line human-readable summary of ``path`` (FormatError when unknown)."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: not found")
    if path.is_dir():
        return _describe_folder(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        return _describe_scan(path)
    if suffix in (".pp", ".csv"):
        return _describe_landmarks(path)
    if suffix == ".mat":
        return _describe_mat(path)
    import h5py

    if h5py.is_hdf5(path):
        kind = _kind(path)
        if kind == "session":
            return _describe_session(path)
        if kind in KIND_DESCRIBERS:
            name = KIND_DESCRIBERS[kind]
            try:
                module = importlib.import_module(name)
            except ModuleNotFoundError as exc:
                if exc.name != name:
                    raise
                return f"{path}: legmocap {kind} file (describing it is not supported yet)"
            text = str(module.describe(path))
            return text + _result_checks(path) if kind == "result" else text
        if kind is None:
            raise FormatError(f"{path}: HDF5 file but not a legmocap file (no legmocap_kind)")
        raise FormatError(f"{path}: unknown legmocap file kind {kind!r}")
    raise FormatError(
        f"{path}: unknown file type (legmocap reads .h5, .ply, .pp, .csv, .mat and "
        "recording folders)"
    )


def _kind(path: Path) -> str | None:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError:
        try:
            f = h5py.File(path, "r", libver="latest", swmr=True)
        except OSError as exc:
            raise FormatError(f"{path}: cannot open HDF5 file ({exc})") from None
    with f:
        kind = f.attrs.get("legmocap_kind")
    if isinstance(kind, bytes):
        kind = kind.decode()
    return None if kind is None else str(kind)


def _describe_session(path: Path) -> str:
    from legmocap.formats.session import open_session

    with open_session(path) as s:
        mass = f"{s.body_mass_kg:g} kg" if s.body_mass_kg is not None else "unknown"
        lines = [
            f"{path}: legmocap session (format {s.format_version}, written by legmocap "
            f"{s.legmocap_version}, created {s.created_utc})",
            f"  subject: {s.subject_id or '-'}; body mass: {mass}",
        ]
        if s.notes:
            lines.append(f"  notes: {s.notes}")
        sensor = s.sensor
        lines.append(
            f"  sensor: {sensor.model}"
            + (f", serial {sensor.serial}" if sensor.serial else "")
            + (f", firmware {sensor.firmware}" if sensor.firmware else "")
        )
        source = sensor.extra.get("intrinsics_source")
        lines.append(
            f"  depth intrinsics: {describe_intrinsics(sensor.intrinsics)}"
            + (f" ({source})" if source and source != "file" else "")
        )
        blobs = s.sensor_blobs
        if blobs:
            lines.append(
                "  sensor blobs: " + ", ".join(f"{n} ({len(b)} bytes)" for n, b in blobs.items())
            )
        bg = s.background
        lines.append(f"  background: {_rec_line(bg) if bg else 'none'}")
        for title, recs in (("trials", s.trials), ("scans", s.scans)):
            lines.append(f"  {title}: {len(recs)}")
            for rec in recs.values():
                lines.append(f"    {rec.name}: {_rec_line(rec)}")
        for w in s.warnings:
            lines.append(f"  warning: {w}")
    return "\n".join(lines)


def _rec_line(rec: object) -> str:
    n = rec.n_frames  # type: ignore[attr-defined]
    measured = rec.measured_fps  # type: ignore[attr-defined]
    rate = f"{rec.fps:g} Hz"  # type: ignore[attr-defined]
    if math.isfinite(measured) and abs(measured - rec.fps) > 0.01 * rec.fps:  # type: ignore[attr-defined]
        rate += f" (measured {measured:.2f} Hz)"
    extras = [x for x, on in (("IR", rec.has_ir), ("raw", rec.has_raw)) if on]  # type: ignore[attr-defined]
    state = "" if rec.complete else " INCOMPLETE"  # type: ignore[attr-defined]
    return (
        f"{n} frames, {rate}, {rec.duration_s:.2f} s"  # type: ignore[attr-defined]
        + (f", with {' and '.join(extras)}" if extras else "")
        + state
    )


def _describe_folder(path: Path) -> str:
    from legmocap.formats.recording_folder import open_recording_folder

    rec = open_recording_folder(path)
    t = rec.times_s
    return "\n".join(
        [
            f"{path}: depth recording folder",
            f"  {rec.n_frames} frames, {_rate(t)}, {float(t[-1] - t[0]):.2f} s",
            f"  depth intrinsics: {describe_intrinsics(rec.intrinsics)}",
        ]
    )


def _describe_mat(path: Path) -> str:
    from legmocap.formats.matlab import open_mat_recording

    rec = open_mat_recording(path)
    t = rec.times_s
    return "\n".join(
        [
            f"{path}: MATLAB recording ({rec.layout})",
            f"  {rec.n_frames} frames, {_rate(t)}, {float(t[-1] - t[0]):.2f} s",
            f"  depth intrinsics ({rec.intrinsics_source}): {describe_intrinsics(rec.intrinsics)}",
        ]
    )


def _describe_scan(path: Path) -> str:
    from legmocap.formats.ply import read_ply_header, read_scan

    header = read_ply_header(path)
    scan = read_scan(path)
    lo, hi = scan.points_m.min(axis=0), scan.points_m.max(axis=0)
    kind = f"mesh, {len(scan.triangles)} triangles" if scan.is_mesh else "point cloud"
    return "\n".join(
        [
            f"{path}: PLY scan ({header.format.replace('_', ' ')}, {kind})",
            f"  {len(scan.points_m)} points"
            + (", with normals" if scan.normals is not None else ""),
            "  bounding box (m): "
            + ", ".join(f"{a} {lo[i]:.3f}..{hi[i]:.3f}" for i, a in enumerate("xyz"))
            + f"; extent {np.linalg.norm(hi - lo):.3f} m",
        ]
    )


def _describe_landmarks(path: Path) -> str:
    from legmocap.formats.landmarks import read_landmarks
    from legmocap.kinematics.landmarks import LANDMARKS

    marks = read_landmarks(path, required=())
    missing = [n for n in LANDMARKS if n not in marks]
    lines = [f"{path}: {len(marks)} landmarks ({'.pp' if path.suffix == '.pp' else 'CSV'})"]
    for name, p in marks.items():
        lines.append(f"  {name:5s} {p[0]: .4f} {p[1]: .4f} {p[2]: .4f}")
    if "RASI" in marks and "LASI" in marks:
        lines.append(f"  ASIS distance {np.linalg.norm(marks['RASI'] - marks['LASI']):.3f} m")
    if missing:
        lines.append(f"  missing required: {', '.join(missing)}")
    return "\n".join(lines)
