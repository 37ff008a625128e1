"""Export a tracking result for OpenSim and AnyBody (``legmocap export``).

Everything is computed from one source per trial, the filtered coordinates ``q_filtered``
moved into the lab frame ``T_lab_camera`` (OpenSim ground: X forward, Y up, Z right):

=====================================  =====================================================
file                                   content
=====================================  =====================================================
``<trial>.trc``                        virtual markers (landmarks + RHJC, RKJC, RAJC), mm
``<trial>_angles.csv``                 the five angles of conventions.md, degrees
``model.osim`` + ``Geometry/*.obj``    the subject-specific single-leg model
``<trial>.mot``                        model.osim's coordinates (degrees, metres)
``<trial>_ik_setup.xml``               OpenSim IK on the TRC with model.osim
``opensim_workflow.md``                how to rerun IK (one command), no scaling step
``<trial>_gait2392.mot``               the motion in gait2392's coordinates and signs
``anybody/``                           per-marker ``t x y z`` files, C3D, AMMR angle files,
                                       an AnyScript include (SI units, radians)
``export.json``                        what was written, frames left out, lab frame, mass
=====================================  =====================================================

Frames that were not tracked, and tracked frames whose foot the sensor did not see (no
ankle angle: ``TrialResult.measured``), are left out of every table, never written as NaN
and never interpolated. In the TRC, ``Frame#`` keeps the original frame numbers, so the
gaps show; ``[export] trc_untracked = "empty"`` keeps those rows with empty cells instead
(OpenSim reads them as missing markers, but its IK fails on a frame without any marker).
The whole export is staged in a temporary folder and moved into place only when complete.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from legmocap import __version__
from legmocap.errors import ExportError
from legmocap.formats.angles_csv import write_angles_csv
from legmocap.formats.anybody import (
    AMMR_RIGHT_LEG,
    ammr_right_leg_angles,
    write_angle_table,
    write_anymocap_angles,
    write_anyscript_include,
    write_point_file,
)
from legmocap.formats.atomic import atomic_write_text
from legmocap.formats.c3d import write_c3d
from legmocap.formats.mot import write_mot
from legmocap.formats.osim import (
    COORDINATES,
    GAIT2392_COORDINATES,
    body_poses,
    gait2392_coordinates,
    opensim_coordinates,
    osim_leg,
    to_mot_units,
    write_osim,
)
from legmocap.formats.trc import write_trc
from legmocap.geometry.rotations import euler_zxy
from legmocap.kinematics.angles import angles_from_landmarks, segment_frames
from legmocap.kinematics.lab_frame import lab_frame_from_tracking
from legmocap.kinematics.landmarks import JOINT_CENTRES
from legmocap.models.articulated import ArticulatedModel, forward_kinematics, marker_positions

__all__ = [
    "EXPORT_KINDS",
    "TrialExport",
    "ExportSummary",
    "export",
    "export_result",
    "export_result_summary",
    "select_kinds",
]

_log = logging.getLogger(__name__)

#: What ``only=`` may pick (default: all of them).
EXPORT_KINDS: tuple[str, ...] = (
    "trc", "angles", "osim", "mot", "ik", "gait2392", "anybody",
)  # fmt: skip
_JOINT_CENTRE_WEIGHT = 10.0


@dataclass(frozen=True)
class TrialExport:
    """What was exported of one trial: frame counts and the lab frame used."""

    name: str
    n_frames: int
    n_exported: int
    n_left_out: int
    T_lab_camera: np.ndarray
    start_s: float
    end_s: float


@dataclass(frozen=True)
class ExportSummary:
    """The files written (final paths), per-trial counts, and the body mass used."""

    out_dir: Path
    paths: tuple[Path, ...]
    trials: tuple[TrialExport, ...]
    body_mass_kg: float
    body_mass_source: str
    kinds: tuple[str, ...]
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_left_out(self) -> int:
        """Frames left out over all trials (not tracked)."""
        return sum(t.n_left_out for t in self.trials)


@dataclass(frozen=True)
class _Trial:
    name: str
    file_stem: str
    times_s: np.ndarray  # (T,) all frames
    tracked: np.ndarray  # (T,) bool
    T_lab_camera: np.ndarray
    marker_names: tuple[str, ...]
    markers_lab_m: np.ndarray  # (T, M, 3), NaN where not tracked
    angles_rad: np.ndarray  # (T, 5)
    inversion_rad: np.ndarray  # (T,)
    coords: np.ndarray  # (T, 11) model.osim, rad / m
    gait2392: np.ndarray  # (T, 11) rad / m


def _safe_stem(name: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._")
    return stem or "trial"


def select_kinds(only: Iterable[str] | str | None) -> tuple[str, ...]:
    """The export kinds picked by ``only`` ("trc,mot" or a list), in ``EXPORT_KINDS`` order."""
    if only is None:
        return EXPORT_KINDS
    items = only.split(",") if isinstance(only, str) else list(only)
    kinds = [k.strip().lower() for k in items if k.strip()]
    bad = [k for k in kinds if k not in EXPORT_KINDS]
    if bad:
        raise ExportError(f"unknown export kind(s) {', '.join(bad)}; choose from "
                          f"{', '.join(EXPORT_KINDS)}")  # fmt: skip
    if not kinds:
        raise ExportError("nothing to export (empty --only)")
    return tuple(k for k in EXPORT_KINDS if k in kinds)


def _prepare_trial(model: ArticulatedModel, floor_plane, trial, n_lab_frames: int) -> _Trial:
    q = np.asarray(trial.q_filtered, float)
    n = len(q)
    # frames tracked with all five angles: a frame whose foot was not seen has no ankle
    tracked = np.asarray(trial.measured, bool) & np.all(np.isfinite(q), axis=1)
    T_lab = np.asarray(getattr(trial, "T_lab_camera", np.full((4, 4), np.nan)), float)
    poses_cam = np.full((n, 4, 4, 4), np.nan)
    if tracked.any():
        poses_cam[tracked] = forward_kinematics(model, q[tracked])
    if not np.all(np.isfinite(T_lab)) or np.array_equal(T_lab, np.eye(4)):
        # NaN or the identity default: the result has no lab frame, so make it here.
        if not tracked.any():
            raise ExportError(f"trial {trial.name!r}: no tracked frame to export")
        T_lab = lab_frame_from_tracking(floor_plane, poses_cam, tracked, n_lab_frames)
    if abs(np.linalg.det(T_lab[:3, :3]) - 1.0) > 1e-6:
        raise ExportError(f"trial {trial.name!r}: T_lab_camera is not a proper rotation")
    poses_lab = T_lab @ poses_cam
    names, markers = marker_positions(model, poses_lab)
    lm = {k: markers[:, i] for i, k in enumerate(names)}
    angles = np.full((n, 5), np.nan)
    inversion = np.full(n, np.nan)
    if tracked.any():
        sub = {k: v[tracked] for k, v in lm.items()}
        angles[tracked] = angles_from_landmarks(sub)
        fr = segment_frames(sub)
        inversion[tracked] = euler_zxy(np.swapaxes(fr["shank"], -1, -2) @ fr["foot"])[1]
        given = np.asarray(getattr(trial, "angles_rad", np.full((n, 5), np.nan)), float)
        both = tracked & np.all(np.isfinite(given), axis=1)
        if both.any():
            diff = np.degrees(np.abs(given[both] - angles[both])).max()
            _log.debug("trial %s: exported angles differ from the result's by %.3g deg max",
                       trial.name, diff)  # fmt: skip
    leg = osim_leg(model)
    coords = opensim_coordinates(model, leg, np.where(tracked[:, None], q, np.nan), T_lab)
    pelvis = body_poses(leg, poses_lab)[:, 0]
    g2392 = gait2392_coordinates(pelvis, angles)
    return _Trial(
        name=trial.name,
        file_stem=_safe_stem(trial.name),
        times_s=np.asarray(trial.times_s, float),
        tracked=tracked,
        T_lab_camera=T_lab,
        marker_names=tuple(names),
        markers_lab_m=markers,
        angles_rad=angles,
        inversion_rad=inversion,
        coords=coords,
        gait2392=g2392,
    )


def _rate_hz(times_s: np.ndarray) -> float:
    dt = np.diff(times_s)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    return float(1.0 / np.median(dt)) if len(dt) else 30.0


def _ik_setup_xml(stem: str, marker_names: tuple[str, ...], start_s: float, end_s: float) -> str:
    tasks = "\n".join(
        f'\t\t\t\t<IKMarkerTask name="{m}">\n\t\t\t\t\t<apply>true</apply>\n'
        f"\t\t\t\t\t<weight>{_JOINT_CENTRE_WEIGHT if m in JOINT_CENTRES else 1.0:g}</weight>\n"
        "\t\t\t\t</IKMarkerTask>"
        for m in marker_names
    )
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40600">
\t<InverseKinematicsTool name="{stem}">
\t\t<!--Written by legmocap {__version__}: IK of {stem}.trc with model.osim (no scaling).-->
\t\t<results_directory>.</results_directory>
\t\t<model_file>model.osim</model_file>
\t\t<accuracy>1e-07</accuracy>
\t\t<time_range>{start_s!r} {end_s!r}</time_range>
\t\t<output_motion_file>{stem}_ik.mot</output_motion_file>
\t\t<report_errors>true</report_errors>
\t\t<report_marker_locations>false</report_marker_locations>
\t\t<IKTaskSet>
\t\t\t<objects>
{tasks}
\t\t\t</objects>
\t\t\t<groups />
\t\t</IKTaskSet>
\t\t<marker_file>{stem}.trc</marker_file>
\t</InverseKinematicsTool>
</OpenSimDocument>
"""


def _workflow_note(trials: list[_Trial], body_mass_kg: float) -> str:
    lines = [
        "# OpenSim workflow for this export (no scaling step)",
        "",
        "`model.osim` is already subject-specific: its segment lengths, joint centres and",
        "hinge axes are the tracked model's, so **do not scale it**. Markers are virtual",
        "(landmarks and joint centres, moved rigidly with their segments), in millimetres,",
        "in the lab frame (X forward, Y up, Z right).",
        "",
        f"Segment masses: de Leva (1996) fractions of {body_mass_kg:g} kg (approximate).",
        "",
        "## Rerun inverse kinematics (one command per trial, from this folder)",
        "",
    ]
    for t in trials:
        lines += [
            f"- `{t.file_stem}`:",
            '  `python -c "import opensim; '
            f"opensim.InverseKinematicsTool('{t.file_stem}_ik_setup.xml').run()\"`",
            f"  (or `opensim-cmd run-tool {t.file_stem}_ik_setup.xml` with the desktop OpenSim);",
            f"  it writes `{t.file_stem}_ik.mot`, which should equal `{t.file_stem}.mot`.",
        ]
    lines += [
        "",
        "## Files",
        "",
        "- `<trial>.mot`: model.osim's coordinates, degrees (inDegrees=yes) and metres.",
        "  `knee_angle_r` > 0 is flexion here (gait2392: < 0).",
        "- `<trial>_gait2392.mot`: the same motion in gait2392's names and signs",
        "  (knee_angle_r = -flexion; pelvis origin 2 cm posterior, 3 cm inferior of mid-ASIS).",
        "- In the GUI: File > Open Model `model.osim`, then File > Load Motion `<trial>.mot`.",
        "",
        "Frames that were not tracked, or whose foot the sensor did not see (no ankle",
        "angle), are left out (the .trc's Frame# shows the gaps).",
        "",
    ]
    return "\n".join(lines)


def _write_trial(tr: _Trial, stage: Path, kinds: tuple[str, ...], ecfg: Any) -> None:
    ok = tr.tracked
    t_ok = tr.times_s[ok]
    stem = tr.file_stem
    if "trc" in kinds:
        first, last = np.flatnonzero(ok)[[0, -1]]
        if getattr(ecfg, "trc_untracked", "omit") == "empty":
            rows = np.arange(first, last + 1)  # untracked rows inside: empty cells
        else:
            rows = np.flatnonzero(ok)  # Frame# keeps the original numbering
        write_trc(
            stage / f"{stem}.trc",
            tr.times_s[rows],
            tr.marker_names,
            tr.markers_lab_m[rows],
            units="mm",
            decimals=ecfg.trc_decimals,
            frame_numbers=rows + 1,
            data_rate_hz=_rate_hz(tr.times_s),
        )
    if "angles" in kinds:
        write_angles_csv(stage / f"{stem}_angles.csv", t_ok, np.degrees(tr.angles_rad[ok]))
    if "mot" in kinds:
        write_mot(stage / f"{stem}.mot", t_ok, COORDINATES, to_mot_units(tr.coords[ok]),
                  name=f"{stem} (legmocap, model.osim coordinates)")  # fmt: skip
    if "gait2392" in kinds:
        write_mot(stage / f"{stem}_gait2392.mot", t_ok, GAIT2392_COORDINATES,
                  to_mot_units(tr.gait2392[ok], GAIT2392_COORDINATES),
                  name=f"{stem} (legmocap, gait2392 coordinates)")  # fmt: skip
    if "ik" in kinds:
        atomic_write_text(
            stage / f"{stem}_ik_setup.xml",
            # the TRC's times as written (6 decimals), so IK keeps the first and last frames
            _ik_setup_xml(stem, tr.marker_names, float(f"{t_ok[0]:.6f}"), float(f"{t_ok[-1]:.6f}")),
        )
    if "anybody" in kinds:
        ab = stage / "anybody"
        ab.mkdir(exist_ok=True)
        point_files = {}
        for i, m in enumerate(tr.marker_names):
            fname = f"{stem}_{m}.txt"
            write_point_file(ab / fname, t_ok, tr.markers_lab_m[ok, i])
            point_files[m] = fname
        first, last = np.flatnonzero(ok)[[0, -1]]
        write_c3d(ab / f"{stem}.c3d", tr.marker_names, tr.markers_lab_m[first : last + 1],
                  _rate_hz(tr.times_s), first_frame=int(first) + 1)  # fmt: skip
        ammr = ammr_right_leg_angles(tr.angles_rad[ok], tr.inversion_rad[ok])
        anymocap = f"{stem}-euler-right_leg_tlem.txt"
        table = f"{stem}-right_leg_angles_rad.txt"
        write_anymocap_angles(ab / anymocap, t_ok, ammr)
        write_angle_table(ab / table, t_ok, ammr)
        write_anyscript_include(ab / f"{stem}_drivers.any", tr.name, point_files, table,
                                anymocap, f"{stem}.c3d")  # fmt: skip


def _check_no_nan(stage: Path) -> None:
    for p in stage.rglob("*"):
        if p.is_file() and p.suffix in (".trc", ".mot", ".csv", ".txt", ".osim", ".xml", ".any"):
            text = p.read_text(encoding="utf-8")
            if re.search(r"(?i)(?<![a-z])(nan|inf)(?![a-z])", text):
                raise ExportError(f"{p.name}: NaN or infinity in an export (a bug)")


def _move_into_place(stage: Path, out_dir: Path) -> list[Path]:
    final = []
    for p in sorted(stage.rglob("*")):
        if p.is_dir():
            continue
        rel = p.relative_to(stage)
        dest = out_dir / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(p, dest)
        final.append(dest)
    return final


def export(
    result: Any,
    out_dir: str | Path,
    config: Any = None,
    only: Iterable[str] | str | None = None,
    body_mass_kg: float | None = None,
    trials: Iterable[str] | None = None,
) -> ExportSummary:
    """Export a Result (``legmocap.formats.result_file.Result``) into ``out_dir``.

    config : a :class:`~legmocap.config.Config` or :class:`~legmocap.config.ExportConfig`
    (defaults when None); only : kinds of ``EXPORT_KINDS`` (all by default);
    body_mass_kg : overrides the result's (session's) body mass; trials : names to export
    (all by default). Raises ExportError when nothing can be exported.
    """
    from legmocap.config import ExportConfig

    ecfg = getattr(config, "export", config) or ExportConfig()
    kinds = select_kinds(only)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if body_mass_kg is not None:
        mass, source = float(body_mass_kg), "command line"
    elif getattr(result, "body_mass_kg", None) is not None:
        mass, source = float(result.body_mass_kg), "session"
    else:
        mass, source = float(ecfg.body_mass_kg), "configuration default"
    if not (np.isfinite(mass) and 0 < mass <= 500):
        raise ExportError(f"body mass must be in (0, 500] kg, got {mass}")
    names = list(result.trials) if trials is None else list(trials)
    missing = [n for n in names if n not in result.trials]
    if missing:
        raise ExportError(f"no trial(s) {', '.join(missing)} in the result")
    if not names:
        raise ExportError("the result holds no trial")
    prepared: list[_Trial] = []
    stems: set[str] = set()
    for n in names:
        tr = _prepare_trial(result.model, result.floor_plane, result.trials[n],
                            ecfg.lab_frame_frames)  # fmt: skip
        if not tr.tracked.any():
            raise ExportError(f"trial {n!r}: no tracked frame to export")
        if tr.file_stem in stems:
            raise ExportError(f"trials map to the same file name {tr.file_stem!r}")
        stems.add(tr.file_stem)
        prepared.append(tr)

    stage = Path(tempfile.mkdtemp(prefix=".legmocap-export-", dir=out_dir))
    try:
        if "osim" in kinds:
            first = prepared[0]
            i0 = int(np.flatnonzero(first.tracked)[0])
            defaults = dict(zip(COORDINATES, first.coords[i0], strict=True))
            write_osim(stage / "model.osim", result.model, mass, default_values=defaults)
        for tr in prepared:
            _write_trial(tr, stage, kinds, ecfg)
        if "ik" in kinds or "osim" in kinds:
            atomic_write_text(stage / "opensim_workflow.md", _workflow_note(prepared, mass))
        summaries = tuple(
            TrialExport(
                name=t.name,
                n_frames=len(t.tracked),
                n_exported=int(t.tracked.sum()),
                n_left_out=int((~t.tracked).sum()),
                T_lab_camera=t.T_lab_camera,
                start_s=float(t.times_s[t.tracked][0]),
                end_s=float(t.times_s[t.tracked][-1]),
            )
            for t in prepared
        )
        notes = []
        if any(t.n_left_out for t in summaries):
            notes.append("frames that were not tracked are left out of every file")
        info = {
            "legmocap_version": __version__,
            "kinds": list(kinds),
            "body_mass_kg": mass,
            "body_mass_source": source,
            "subject_id": getattr(result, "subject_id", ""),
            "lab_frame": "OpenSim ground: X forward, Y up, Z right; metres",
            "coordinates": list(COORDINATES),
            "anybody_dofs": list(AMMR_RIGHT_LEG),
            "trials": [
                {
                    "name": s.name,
                    "n_frames": s.n_frames,
                    "n_exported": s.n_exported,
                    "n_left_out": s.n_left_out,
                    "start_s": s.start_s,
                    "end_s": s.end_s,
                    "T_lab_camera": s.T_lab_camera.tolist(),
                }
                for s in summaries
            ],
        }
        atomic_write_text(stage / "export.json", json.dumps(info, indent=2) + "\n")
        _check_no_nan(stage)
        paths = _move_into_place(stage, out_dir)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    for s in summaries:
        if s.n_left_out:
            _log.info("trial %s: %d of %d frames were not tracked and are left out",
                      s.name, s.n_left_out, s.n_frames)  # fmt: skip
    return ExportSummary(
        out_dir=out_dir,
        paths=tuple(paths),
        trials=summaries,
        body_mass_kg=mass,
        body_mass_source=source,
        kinds=kinds,
        notes=tuple(notes),
    )


def export_result_summary(
    result_path: str | Path,
    out_dir: str | Path,
    config: Any = None,
    only: Iterable[str] | str | None = None,
    body_mass_kg: float | None = None,
) -> ExportSummary:
    """Read a result file and :func:`export` it; returns the summary."""
    from legmocap.formats.result_file import read_result

    return export(read_result(result_path), out_dir, config, only, body_mass_kg)


def export_result(
    result_path: str | Path,
    out_dir: str | Path,
    config: Any = None,
    only: Iterable[str] | str | None = None,
    body_mass_kg: float | None = None,
) -> list[Path]:
    """Export a result file (contracts.md); returns the paths written."""
    return list(export_result_summary(result_path, out_dir, config, only, body_mass_kg).paths)
