"""``make_report``: one self-contained HTML page about a result file, PNGs beside it.

For each reported trial the page holds:

- the five angles over 0-100 % of the movement cycle against the reference (when one is
  given; the thesis's Figures 5 and 6), with the statistics table of ``compare``;
- the fit quality per frame: RMS residual, inlier fraction, tracked / re-initialised /
  failed frames;
- the model over the observed point cloud at a few frames, front and side, in the lab
  frame (the cloud comes from the session named in the result's provenance when that file
  exists; otherwise the model is drawn alone);

then the configuration and provenance of the result. The figures are also written as
``<stem>_<trial>_angles.png``, ``..._fit.png`` and ``..._model.png`` beside the page.
"""

from __future__ import annotations

import html
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from legmocap.analysis.compare import STATISTICS, Comparison, find_cycle, normalise_cycle, resample
from legmocap.analysis.plots import (
    ModelView,
    figure_png,
    plot_angle_curves,
    plot_fit_quality,
    plot_model_views,
)
from legmocap.analysis.references import ReferenceMapping, read_reference
from legmocap.analysis.report import (
    Section,
    image_html,
    mapping_table_html,
    render_html,
    table_html,
)
from legmocap.errors import AnalysisError, FormatError, LegmocapError
from legmocap.formats.atomic import atomic_path, atomic_write_text
from legmocap.formats.result_file import segment_fit_text
from legmocap.geometry.rotations import transform_points
from legmocap.kinematics.landmarks import ANGLES
from legmocap.models.symmetry import symmetry_warning
from legmocap.pipeline.compare import compare_trial, select_trial
from legmocap.pipeline.filter_check import advice_text, configured_cutoff_advice
from legmocap.pipeline.model_fit import advice, poorly_fitted
from legmocap.pipeline.placement_check import placement_text, placement_warnings, trial_placement

__all__ = ["make_report", "model_views", "STATUS_NAMES"]

log = logging.getLogger(__name__)

#: status code of the result file -> name
STATUS_NAMES: dict[int, str] = {0: "tracked", 1: "reinitialised", 2: "failed", 3: "no_data"}
_MAX_MODEL_POINTS = 2500
_MAX_CLOUD_POINTS = 6000


def _write_png(path: Path, png: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(png)


def _session_path(provenance: Mapping[str, Any], result_path: Path) -> Path | None:
    """The session file the result was tracked from, if the provenance names one that exists."""
    candidates = []
    for key in ("session", "session_path", "session_file"):
        v = provenance.get(key)
        if isinstance(v, Mapping):
            v = v.get("path")
        if isinstance(v, str) and v:
            candidates.append(v)
    inputs = provenance.get("inputs")
    if isinstance(inputs, Mapping):
        v = inputs.get("session")
        if isinstance(v, Mapping):
            v = v.get("path")
        if isinstance(v, str):
            candidates.append(v)
    for c in candidates:
        p = Path(c)
        for q in (p, result_path.parent / p, result_path.parent / p.name):
            if q.is_file():
                return q
    return None


def _pick_frames(tr: Any, n: int) -> list[int]:
    """First tracked frame, the frame of largest knee flexion, the last tracked frame."""
    tracked = np.flatnonzero(np.asarray(tr.tracked) & np.all(np.isfinite(tr.q_filtered), axis=1))
    if tracked.size == 0:
        return []
    if n <= 1 or tracked.size == 1:
        return [int(tracked[0])]
    knee = np.asarray(tr.angles_rad, float)[tracked, ANGLES.index("knee_flexion")]
    picks = {int(tracked[0]), int(tracked[-1])}
    if np.isfinite(knee).any():
        picks.add(int(tracked[int(np.nanargmax(knee))]))
    extra = np.linspace(0, tracked.size - 1, n).round().astype(int)
    for i in extra:
        if len(picks) >= n:
            break
        picks.add(int(tracked[i]))
    return sorted(picks)[:n]


def model_views(
    model: Any,
    tr: Any,
    frames: list[int],
    intrinsics: Any = None,
    recording: Any = None,
    rng: np.random.Generator | None = None,
) -> list[ModelView]:
    """Model points (and the cropped observed cloud) in the lab frame at the given frames."""
    from legmocap.models.articulated import forward_kinematics

    rng = rng or np.random.default_rng(0)
    T_lab_camera = np.asarray(tr.T_lab_camera, float)
    if not np.all(np.isfinite(T_lab_camera)):
        T_lab_camera = np.eye(4)
    views = []
    for i in frames:
        poses = forward_kinematics(model, np.asarray(tr.q_filtered[i], float))
        segs: dict[str, np.ndarray] = {}
        for k, seg in enumerate(model.segments):
            pts = np.asarray(seg.points_m, float)
            if len(pts) > _MAX_MODEL_POINTS:
                pts = pts[rng.choice(len(pts), _MAX_MODEL_POINTS, replace=False)]
            segs[seg.name] = transform_points(T_lab_camera @ poses[k], pts)
        cloud = None
        if recording is not None and intrinsics is not None:
            try:
                cloud_cam = intrinsics.depth_to_points(recording.depth(i))
                model_cam = np.concatenate(
                    [
                        transform_points(poses[k], np.asarray(s.points_m, float)[::4])
                        for k, s in enumerate(model.segments)
                    ]
                )
                cloud = transform_points(T_lab_camera, _near(cloud_cam, model_cam, rng))
            except (LegmocapError, OSError, KeyError, IndexError, ValueError) as exc:
                log.warning("no point cloud for frame %d: %s", i, exc)
        t = float(tr.times_s[i])
        views.append(ModelView(label=f"frame {i} ({t:.2f} s)", segments=segs, cloud=cloud))
    return views


def _near(cloud: np.ndarray, model_pts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The cloud points within 6 cm of the model (the subject's leg), subsampled."""
    from scipy.spatial import cKDTree

    lo, hi = model_pts.min(0) - 0.1, model_pts.max(0) + 0.1
    box = np.all((cloud >= lo) & (cloud <= hi), axis=1)
    cloud = cloud[box]
    if len(cloud) == 0:
        return cloud
    d, _ = cKDTree(model_pts).query(cloud, distance_upper_bound=0.06)
    cloud = cloud[np.isfinite(d)]
    if len(cloud) > _MAX_CLOUD_POINTS:
        cloud = cloud[rng.choice(len(cloud), _MAX_CLOUD_POINTS, replace=False)]
    return cloud


def _stats_table(c: Comparison) -> str:
    header = ["angle", "RMS", "mean diff", "SD diff", "peak diff", "r", "MAE", "ROM error", "n"]
    rows = []
    for a in c.angles:
        s = c.stats[a]
        rows.append([a, *[float(getattr(s, k)) for k in STATISTICS], s.n])
    return table_html(header, rows)


def _own_cycle(times_s: np.ndarray, deg: dict[str, np.ndarray]) -> tuple[float, float, str]:
    try:
        t0, t1 = find_cycle(times_s, deg["knee_flexion"], 10.0)
        return t0, t1, "knee flexion above 10 deg"
    except AnalysisError:
        ok = np.isfinite(deg["knee_flexion"])
        t = times_s[ok] if ok.any() else times_s
        return float(t[0]), float(t[-1]), "whole trial"


def _model_fit_html(tr: Any) -> str:
    """The segments' median RMS residual, with the warning of ``model_fit.poorly_fitted``."""
    fit = tr.segment_fit_m
    if not np.any(np.isfinite(fit)):
        return ""
    out = f"<p>Model fit (median RMS residual where seen, mm): {segment_fit_text(fit)}.</p>"
    for seg in poorly_fitted(fit):
        out += (
            f"<p><strong>Warning:</strong> the {seg} fits far worse than the other leg "
            f"segments: {html.escape(advice(seg))}.</p>"
        )
    return out


def _cutoff_html(tr: Any, track_cfg: Mapping[str, Any]) -> str:
    """The warning of ``filter_check`` when the trial's low-pass distorts an angle."""
    found, cutoff = configured_cutoff_advice(tr, track_cfg)
    if not found:
        return ""
    return f"<p><strong>Warning:</strong> {html.escape(advice_text(found, cutoff))}.</p>"


def _placement_html(tr: Any) -> str:
    """Where the sensor stood (``placement_check``), with its warnings."""
    placed = trial_placement(tr)
    if placed is None:
        return ""
    out = f"<p>Sensor: {html.escape(placement_text(placed))}.</p>"
    for text in placement_warnings(placed):
        out += f"<p><strong>Warning:</strong> {html.escape(text)}.</p>"
    return out


def _trial_sections(
    result: Any,
    names: list[str],
    reference: Any,
    session: Any,
    session_path: Path | None,
    out_html: Path,
    track_cfg: Mapping[str, Any],
    *,
    cycle: str,
    offset_s: float | None,
    align: str,
    n_views: int,
) -> tuple[list[Section], list[Path]]:
    """The per-trial sections; writes the PNGs beside ``out_html``."""
    sections: list[Section] = []
    stem = out_html.stem
    written: list[Path] = []
    for name in names:
        tr = result.trials[name]
        deg = {a: np.degrees(np.asarray(tr.angles_rad, float)[:, i]) for i, a in enumerate(ANGLES)}
        parts: list[Section] = []
        n_tracked = int(np.sum(tr.tracked))
        n_no_ankle = int(np.sum(tr.tracked & ~tr.measured))
        no_ankle = (
            f" (the ankle not measured in {n_no_ankle}: the sensor did not see the foot)"
            if n_no_ankle
            else ""
        )
        n_no_shank = int(np.sum(tr.shank_unseen))
        if n_no_shank:
            no_ankle += (
                f"; the hip rotation and knee not measured in {n_no_shank} (the sensor did "
                "not see the shank)"
            )
        n_no_pelvis = int(np.sum(tr.pelvis_unseen))
        if n_no_pelvis:
            no_ankle += (
                f"; the pelvis not seen in {n_no_pelvis} (hidden: the hip angles there rest "
                "on its held orientation)"
            )
        summary = (
            f"<p>{len(tr.times_s)} frames, {n_tracked} tracked or re-initialised{no_ankle}, "
            f"{float(tr.times_s[-1] - tr.times_s[0]) if len(tr.times_s) else 0:.2f} s.</p>"
        ) + _model_fit_html(tr)
        summary += _cutoff_html(tr, track_cfg) + _placement_html(tr)
        # ---- angles
        if n_tracked:
            if reference is not None:
                comp = compare_trial(
                    tr.times_s, tr.angles_rad, reference, cycle=cycle, offset_s=offset_s,
                    align=align,
                )  # fmt: skip
                pct, a, b = normalise_cycle(comp)
                r = {k: comp.stats[k].r for k in comp.angles}
                fig = plot_angle_curves(
                    pct, a, b, r,
                    title=f"{name}: legmocap vs {reference.source.name}",
                    reference_label=f"reference ({reference.kind})",
                )  # fmt: skip
                t0, t1 = comp.cycle_s
                body = (
                    f"<p>Reference: {html.escape(reference.description)}. Cycle "
                    f"{t0:.3f}–{t1:.3f} s ({html.escape(comp.cycle)}), {comp.samples} common "
                    f"samples, time offset {comp.offset_s:+.3f} s ({comp.align}). "
                    "Differences are legmocap minus reference, in degrees.</p>" + _stats_table(comp)
                )
            else:
                t = np.asarray(tr.times_s, float)
                t0, t1, what = _own_cycle(t, deg)
                pct = np.linspace(0, 100, 101)
                a = {k: resample(t, v, t0 + (t1 - t0) * pct / 100) for k, v in deg.items()}
                fig = plot_angle_curves(pct, a, None, None, title=f"{name}: legmocap angles")
                body = f"<p>No reference given; cycle: {what}, {t0:.3f}–{t1:.3f} s.</p>"
            png = figure_png(fig)
            p = out_html.with_name(f"{stem}_{name}_angles.png")
            _write_png(p, png)
            written.append(p)
            parts.append(
                Section(
                    "Joint angles over the movement cycle",
                    body + image_html(png, f"{name} joint angles"),
                    level=3,
                )
            )
        # ---- fit quality
        status = [STATUS_NAMES.get(int(s), "no_data") for s in np.asarray(tr.status)]
        fig = plot_fit_quality(
            tr.times_s, tr.rmse_m, tr.inlier_ratio, status,
            max_rmse_m=track_cfg.get("max_rmse_m"),
            min_inlier_ratio=track_cfg.get("min_inlier_ratio"),
            title=f"{name}: fit quality per frame", segment_coverage=tr.segment_coverage,
        )  # fmt: skip
        png = figure_png(fig)
        p = out_html.with_name(f"{stem}_{name}_fit.png")
        _write_png(p, png)
        written.append(p)
        counts = {s: status.count(s) for s in STATUS_NAMES.values()}
        rmse_mm = 1000 * np.asarray(tr.rmse_m, float)[np.asarray(tr.tracked, bool)]
        rows = [[k.replace("_", " "), v] for k, v in counts.items()]
        if rmse_mm.size and np.isfinite(rmse_mm).any():
            rows.append(["median RMS residual (mm), tracked frames", float(np.nanmedian(rmse_mm))])
        parts.append(
            Section(
                "Fit quality per frame",
                table_html(["frames", "count"], rows) + image_html(png, f"{name} fit quality"),
                level=3,
            )
        )
        # ---- model over the cloud
        frames = _pick_frames(tr, n_views)
        if frames:
            rec = None
            if session is not None:
                rec = session.recordings.get(name)
            views = model_views(result.model, tr, frames, result.intrinsics, rec)
            fig = plot_model_views(views, title=f"{name}: model over the point cloud (lab frame)")
            png = figure_png(fig, dpi=100)
            p = out_html.with_name(f"{stem}_{name}_model.png")
            _write_png(p, png)
            written.append(p)
            note = (
                f"<p>Point cloud from {html.escape(str(session_path))}.</p>"
                if rec is not None
                else '<p class="note">The session named in the provenance was not found: '
                "the model is drawn alone.</p>"
            )
            parts.append(
                Section(
                    "Model over the point cloud",
                    note + image_html(png, f"{name} model over the cloud"),
                    level=3,
                )
            )
        sections.append(Section(f"Trial {name}", summary, level=2, children=tuple(parts)))

    return sections, written


def make_report(
    result_path: str | Path,
    out_html: str | Path,
    reference_path: str | Path | None = None,
    *,
    trial: str | None = None,
    mapping: ReferenceMapping | str | Path | None = None,
    cycle: str = "knee10",
    offset_s: float | None = None,
    align: str = "timestamps",
    n_views: int = 3,
) -> Path:
    """Write the HTML report of a result file (and its PNG figures beside it).

    With ``reference_path`` the trial that matches the reference is reported (see
    :func:`legmocap.pipeline.compare.select_trial`) with its comparison; without, every
    trial (or ``trial``) is reported with its own angles over its knee-flexion cycle.
    Returns the HTML path.
    """
    from legmocap.formats.result_file import read_result

    result_path = Path(result_path)
    out_html = Path(out_html)
    if not out_html.parent.is_dir():
        raise FormatError(f"{out_html.parent}: output folder does not exist")
    result = read_result(result_path)
    reference = read_reference(reference_path, mapping) if reference_path is not None else None
    if reference is not None:
        names = [select_trial(result.trials, trial, Path(reference_path), result_path)]
    elif trial is not None:
        names = [select_trial(result.trials, trial, result_path, result_path)]
    else:
        names = list(result.trials)
        if not names:
            raise AnalysisError(f"{result_path}: the result holds no trial")

    session = None
    session_path = _session_path(result.provenance or {}, result_path)
    if session_path is not None:
        try:
            from legmocap.formats.session import open_session

            session = open_session(session_path)
        except (LegmocapError, OSError) as exc:
            log.warning("%s: cannot open the session for the point clouds: %s", session_path, exc)
    track_cfg = (result.config or {}).get("track", {}) if isinstance(result.config, Mapping) else {}

    try:
        sections, written = _trial_sections(
            result, names, reference, session, session_path, out_html, track_cfg,
            cycle=cycle, offset_s=offset_s, align=align, n_views=n_views,
        )  # fmt: skip
    finally:
        if session is not None:
            session.close()
    info = {
        "result": str(result_path),
        "subject_id": result.subject_id,
        "body_mass_kg": result.body_mass_kg,
        "trials": ", ".join(result.trials),
    }
    result_html = mapping_table_html(info)
    model_warning = symmetry_warning(result.model.provenance)
    if model_warning:
        result_html += f"<p><strong>Warning (model):</strong> {html.escape(model_warning)}.</p>"
    sections.insert(0, Section("Result", result_html))
    sections.append(Section("Configuration", mapping_table_html(result.config or {}, "setting")))
    sections.append(Section("Provenance", mapping_table_html(result.provenance or {})))
    page = render_html(f"legmocap report: {result_path.name}", sections)
    atomic_write_text(out_html, page)
    log.info("wrote %s and %d figures", out_html, len(written))
    return out_html
