"""``legmocap demo``: the whole pipeline on simulated data, as a sequence of small steps.

Each step takes the demo's state (output folder, configuration, what earlier steps wrote)
and returns the paths it wants shown; it may add summary lines (``state.lines``) that the
CLI prints under the step. :func:`run_demo` times every step (wall and CPU seconds).

Output folder layout::

    OUT/simulated/        session.h5, scan.ply + scan.pp, truth/<trial>.npz, simulation.json
    OUT/depth.toml        the configuration with the sensor's depth offset (calibrate-depth)
    OUT/model.h5          the subject's articulated model, built from the scan
    OUT/model.png         its picture (front and side)
    OUT/result.h5         the tracked trial
    OUT/accuracy.json     the tracked trial against the simulator's truth
    OUT/export/           <trial>.trc, <trial>.mot, model.osim, <trial>_angles.csv, anybody/, ...
    OUT/compare/          compare.json, compare.csv, <trial>_compare_samples.csv
    OUT/report.html       the report (its PNG figures beside it)
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legmocap.config import Config
from legmocap.errors import AnalysisError, ExportError, SimulationError
from legmocap.kinematics.landmarks import ANGLES, JOINT_CENTRES, LANDMARKS

__all__ = [
    "DEMO_TRIAL",
    "DemoState",
    "DemoStep",
    "StepRecord",
    "TrialAccuracy",
    "STEPS",
    "run_demo",
    "trial_accuracy",
    "accuracy_lines",
    "step_simulate",
    "step_build_model",
    "step_model_picture",
    "step_track",
    "step_accuracy",
    "step_export",
    "step_compare",
    "step_report",
]

#: the simulated trial (the thesis movement: hip and knee to 90 deg and back, 4 s)
DEMO_TRIAL = "flex90"

#: progress(stage, done, total)
Progress = Callable[[str, int, int], None]


@dataclass
class DemoState:
    """What the demo steps share: the output folder, the configuration, the simulated
    rate, named outputs (e.g. ``files["session"]``, ``files["model"]``), the lines the
    current step wants printed and an optional progress callback."""

    out_dir: Path
    config: Config
    seed: int = 0
    fps: float = 30.0
    files: dict[str, Path] = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)
    progress: Progress | None = None
    records: list[StepRecord] = field(default_factory=list)

    def rel(self, path: str | Path) -> str:
        """``path`` relative to the output folder (as printed)."""
        try:
            return str(Path(path).relative_to(self.out_dir))
        except ValueError:
            return str(path)


@dataclass(frozen=True)
class DemoStep:
    """One step: a title and a function state -> list of paths written (to show)."""

    title: str
    run: Callable[[DemoState], list[Path]]


@dataclass(frozen=True)
class StepRecord:
    """What one step did: paths written (to show), summary lines, wall and CPU seconds
    (CPU of this process, all threads)."""

    title: str
    written: tuple[Path, ...]
    lines: tuple[str, ...]
    wall_s: float
    cpu_s: float


# ----------------------------------------------------------------------------- accuracy
@dataclass(frozen=True)
class TrialAccuracy:
    """A tracked trial against the simulator's truth.

    rms_deg, mean_diff_deg, r : angle name -> RMS / mean of (legmocap - truth) in degrees
    and Pearson r, over the movement cycle (``cycle_s``, ``samples``; the filtered angles
    of the result, as exported); landmark_rmse_mm : RMS distance of the 11 tracked
    landmarks to their true positions (camera frame, every tracked frame);
    landmark_offset_mm : (3,) their mean error (camera x, y, z), the part of the error
    that is a constant offset (the simulated sensor's depth error left after calibration);
    landmark_rmse_without_offset_mm : the RMSE once that offset is removed;
    joint_centre_rmse_mm : the same per joint centre (RHJC, RKJC, RAJC); frames : frames
    in the recording; simulated : frames simulated (the simulated sensor drops some);
    tracked : frames tracked or re-initialised; scored : tracked frames matched to a
    truth time.
    """

    trial: str
    rms_deg: dict[str, float]
    mean_diff_deg: dict[str, float]
    r: dict[str, float]
    cycle_s: tuple[float, float]
    samples: int
    landmark_rmse_mm: float
    landmark_offset_mm: tuple[float, float, float]
    landmark_rmse_without_offset_mm: float
    joint_centre_rmse_mm: dict[str, float]
    frames: int
    simulated: int
    tracked: int
    scored: int

    def to_dict(self) -> dict:
        """JSON-ready (NaN as None)."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "trial": self.trial,
            "angles_deg": {
                a: {
                    "rms": num(self.rms_deg[a]),
                    "mean_diff": num(self.mean_diff_deg[a]),
                    "r": num(self.r[a]),
                }
                for a in self.rms_deg
            },
            "cycle_s": [float(self.cycle_s[0]), float(self.cycle_s[1])],
            "samples": self.samples,
            "landmark_rmse_mm": num(self.landmark_rmse_mm),
            "landmark_offset_mm": [num(x) for x in self.landmark_offset_mm],
            "landmark_rmse_without_offset_mm": num(self.landmark_rmse_without_offset_mm),
            "joint_centre_rmse_mm": {k: num(v) for k, v in self.joint_centre_rmse_mm.items()},
            "frames": self.frames,
            "simulated": self.simulated,
            "tracked": self.tracked,
            "scored": self.scored,
            "what": (
                "angles: filtered result vs truth angles (from the true landmarks) over the "
                "movement cycle (truth knee flexion > 10 deg); markers: camera frame, every "
                "tracked frame matched to a truth time"
            ),
        }


def _rms_mm(errors_m: np.ndarray) -> float:
    """RMS length (mm) of error vectors (n, 3) in metres."""
    if not len(errors_m):
        return float("nan")
    return float(1000.0 * np.sqrt(np.mean(np.sum(errors_m**2, axis=1))))


def trial_accuracy(
    result_path: str | Path, truth_path: str | Path, trial: str | None = None
) -> TrialAccuracy:
    """Compare a trial of a result file with a simulated trial's truth ``.npz``.

    The angles go through :func:`legmocap.pipeline.compare.compare_trial` (cycle
    ``knee10``, clocks as recorded); the markers are matched to the truth by nearest time
    (within half a frame) and compared in the camera frame, where both live.
    """
    from legmocap.analysis.references import read_reference
    from legmocap.formats.result_file import read_result
    from legmocap.formats.sim_truth import read_trial_truth
    from legmocap.pipeline.compare import compare_trial, select_trial

    result_path, truth_path = Path(result_path), Path(truth_path)
    result = read_result(result_path)
    name = select_trial(result.trials, trial, truth_path, result_path)
    tr = result.trials[name]
    tracked = np.asarray(tr.tracked, bool)
    if not tracked.any():
        raise AnalysisError(f"{result_path}: trial {name!r} has no tracked frame")
    comp = compare_trial(tr.times_s, tr.angles_rad, read_reference(truth_path))

    truth = read_trial_truth(truth_path)
    t_true = np.asarray(truth.times_s, float)
    if t_true.size < 2:
        raise AnalysisError(f"{truth_path}: the truth needs at least 2 frames")
    half = 0.5 * float(np.median(np.diff(t_true)))
    j = np.clip(np.searchsorted(t_true, tr.times_s), 1, t_true.size - 1)
    j = np.where(np.abs(t_true[j - 1] - tr.times_s) <= np.abs(t_true[j] - tr.times_s), j - 1, j)
    matched = np.abs(t_true[j] - tr.times_s) <= half + 1e-9
    use = tracked & matched
    true_pos = truth.landmark_dict
    index = {n: k for k, n in enumerate(tr.marker_names)}

    def errors(names: tuple[str, ...]) -> np.ndarray:
        """(n, 3) tracked minus true positions (m) of ``names`` over the scored frames."""
        cols = [n for n in names if n in index and n in true_pos]
        if not cols or not use.any():
            return np.zeros((0, 3))
        est = np.stack([tr.markers_camera_m[use, index[n]] for n in cols], axis=1)
        ref = np.stack([true_pos[n][j[use]] for n in cols], axis=1)
        e = (est - ref).reshape(-1, 3)
        return e[np.all(np.isfinite(e), axis=1)]

    e_lm = errors(LANDMARKS)
    bias = e_lm.mean(axis=0) if len(e_lm) else np.full(3, np.nan)
    return TrialAccuracy(
        trial=name,
        rms_deg={a: comp.stats[a].rms for a in comp.angles},
        mean_diff_deg={a: comp.stats[a].mean_diff for a in comp.angles},
        r={a: comp.stats[a].r for a in comp.angles},
        cycle_s=comp.cycle_s,
        samples=comp.samples,
        landmark_rmse_mm=_rms_mm(e_lm),
        landmark_offset_mm=tuple(float(1000.0 * b) for b in bias),
        landmark_rmse_without_offset_mm=_rms_mm(e_lm - bias),
        joint_centre_rmse_mm={n: _rms_mm(errors((n,))) for n in JOINT_CENTRES},
        frames=len(tr.times_s),
        simulated=len(t_true),
        tracked=int(tracked.sum()),
        scored=int(use.sum()),
    )


def accuracy_lines(acc: TrialAccuracy) -> list[str]:
    """The accuracy as printed by the demo (one line per angle, then the markers)."""
    t0, t1 = acc.cycle_s
    lines = [
        f"accuracy of {acc.trial} against the simulator's truth, movement cycle "
        f"{t0:.2f}-{t1:.2f} s (knee flexion > 10 deg, {acc.samples} samples):"
    ]
    for a in ANGLES:
        if a in acc.rms_deg:
            lines.append(
                f"  {a:<22} RMS {acc.rms_deg[a]:5.2f} deg   mean diff "
                f"{acc.mean_diff_deg[a]:+5.2f} deg   r {acc.r[a]:.3f}"
            )
    jc = ", ".join(f"{n} {v:.1f}" for n, v in acc.joint_centre_rmse_mm.items())
    off = acc.landmark_offset_mm
    lines.append(
        f"  landmark RMSE {acc.landmark_rmse_mm:.1f} mm over {len(LANDMARKS)} landmarks and "
        f"{acc.scored} tracked frames, camera frame (joint centres {jc} mm)"
    )
    lines.append(
        f"  mean offset {math.hypot(*off):.1f} mm (camera x y z "
        f"{off[0]:+.1f} {off[1]:+.1f} {off[2]:+.1f} mm: the simulated sensor's depth error "
        f"left after calibration, and the landmark placement); RMSE "
        f"{acc.landmark_rmse_without_offset_mm:.1f} mm without it"
    )
    lost = acc.simulated - acc.frames
    lines.append(
        f"  frames tracked: {acc.tracked} of {acc.frames} recorded ({acc.simulated} simulated, "
        f"{lost} dropped by the sensor)"
    )
    return lines


# ----------------------------------------------------------------------------- steps
def step_simulate(state: DemoState) -> list[Path]:
    """Simulate a session (thesis movement, 4 s, realistic effects), its scan and truth."""
    from legmocap.pipeline.simulate import SimulationRequest, simulate_session

    out = simulate_session(
        state.out_dir / "simulated",
        SimulationRequest(motions=(DEMO_TRIAL,), level="realistic", fps=state.fps, seed=state.seed),
        state.config,
        progress=state.progress,
    )
    state.files.update(
        {
            "session": out.session,
            "scan_ply": out.scan_ply,
            "scan_pp": out.scan_pp,
            "truth": out.out_dir / "truth" / f"{DEMO_TRIAL}.npz",
            "truth_scan": out.out_dir / "truth" / "scan.npz",
        }
    )
    with np.load(state.files["truth"], allow_pickle=False) as z:
        n = len(z["times"])
        dropped = len(z["dropped_frames"])
    state.lines.append(
        f"trial {DEMO_TRIAL}: {n} frames at {state.fps:g} Hz ({n / state.fps:.1f} s), "
        f"{dropped} dropped by the simulated sensor; Kinect v2 noise and realism effects"
    )
    return [p for p in (out.session, out.scan_ply, out.scan_pp, state.files["truth"]) if p]


def step_calibrate_depth(state: DemoState) -> list[Path]:
    """Measure the sensor's depth offset from the background's wall (as ``legmocap
    calibrate-depth``), with the wall distance a lab would measure (the simulator's, to the
    millimetre); tracking then uses it."""
    from legmocap.pipeline.calibrate import calibrate_depth

    meta = json.loads((state.out_dir / "simulated" / "simulation.json").read_text())
    distance_m = round(float(meta["wall_distance_m"]), 3)
    path = state.out_dir / "depth.toml"
    cal, config = calibrate_depth(state.files["session"], distance_m, path)
    state.config = dataclasses.replace(state.config, preprocess=config.preprocess)
    state.files["depth_config"] = path
    state.lines.append(
        f"wall {distance_m:.3f} m away reads {cal.fitted_distance_m:.4f} m: depth offset "
        f"{cal.offset_m * 1e3:+.1f} mm, corrected from here on"
    )
    return [path]


def step_build_model(state: DemoState) -> list[Path]:
    """Build the articulated model from the simulated scan and its landmarks."""
    from legmocap.formats.model_file import read_model
    from legmocap.formats.session import open_session
    from legmocap.models.symmetry import symmetry_entry, symmetry_warning
    from legmocap.pipeline.model_build import build_model_file

    with open_session(state.files["session"]) as s:
        subject = s.subject_id
    path = build_model_file(
        state.files["scan_ply"],
        state.files["scan_pp"],
        state.out_dir / "model.h5",
        state.config,
        subject_id=subject,
    )
    state.files["model"] = path
    model = read_model(path)
    counts = ", ".join(f"{s.name} {len(s.points_m)}" for s in model.segments)
    state.lines.append(f"segments (scan points): {counts}")
    sym = symmetry_entry(model.provenance)
    if sym is not None:
        state.lines.append(
            f"pelvis landmarks: list {sym['list_deg']:+.1f} deg, yaw {sym['yaw_deg']:+.1f} deg "
            "out of the scan's midsagittal plane (a warning beyond "
            f"{state.config.model.max_pelvis_frame_asymmetry_deg:g} deg)"
        )
    warning = symmetry_warning(model.provenance)
    if warning:
        state.lines.append(f"warning: {warning}")
    return [path]


def step_model_picture(state: DemoState) -> list[Path]:
    """Picture the model (as ``legmocap model show``)."""
    from legmocap.analysis.model_plot import plot_model
    from legmocap.formats.model_file import read_model

    path = plot_model(read_model(state.files["model"]), state.out_dir / "model.png")
    state.files["model_png"] = path
    return [path]


def step_track(state: DemoState) -> list[Path]:
    """Track the simulated trial with the model."""
    from legmocap.pipeline.track import TrialSummary, track_session

    summaries: list[TrialSummary] = []
    path = track_session(
        state.files["session"],
        state.files["model"],
        state.out_dir / "result.h5",
        state.config,
        progress=state.progress,
        summaries=summaries,
    )
    state.files["result"] = path
    for s in summaries:
        state.lines.append(
            f"{s.name}: {s.tracked} tracked, {s.reinitialised} re-initialised, {s.failed} "
            f"failed, {s.no_data} without data, of {s.n_frames} frames ({s.fps:.1f} frames/s)"
        )
    return [path]


def step_accuracy(state: DemoState) -> list[Path]:
    """Measure the tracked trial against the simulator's truth."""
    from legmocap.formats.atomic import atomic_write_text

    acc = trial_accuracy(state.files["result"], state.files["truth"], DEMO_TRIAL)
    path = state.out_dir / "accuracy.json"
    atomic_write_text(path, json.dumps(acc.to_dict(), indent=2) + "\n")
    state.files["accuracy"] = path
    state.lines.extend(accuracy_lines(acc))
    return [path]


def step_export(state: DemoState) -> list[Path]:
    """Export for OpenSim (TRC, MOT, model.osim) and AnyBody, and the angle CSV."""
    from legmocap.pipeline.export import export_result

    out = state.out_dir / "export"
    paths = export_result(state.files["result"], out, state.config)
    stem = DEMO_TRIAL
    shown = {
        "trc": out / f"{stem}.trc",
        "mot": out / f"{stem}.mot",
        "osim": out / "model.osim",
        "angles_csv": out / f"{stem}_angles.csv",
        "anybody": out / "anybody",
    }
    missing = [k for k, p in shown.items() if not p.exists()]
    if missing:
        raise ExportError(f"{out}: the export lacks {', '.join(missing)}")
    state.files.update(shown)
    n_any = sum(1 for p in paths if shown["anybody"] in Path(p).parents)
    state.lines.append(
        f"{len(paths)} files in {state.rel(out)}/ ({n_any} in anybody/; "
        "see export/opensim_workflow.md to run OpenSim's IK)"
    )
    return list(shown.values())


def step_compare(state: DemoState) -> list[Path]:
    """Compare the result with the truth as ``legmocap compare`` does (compare.json)."""
    from legmocap.pipeline.compare import compare_result

    out = state.out_dir / "compare"
    run = compare_result(state.files["result"], state.files["truth"], out)
    state.files["compare_json"] = out / "compare.json"
    knee = run.comparison.stats.get("knee_flexion")
    if knee is not None:
        state.lines.append(
            f"knee flexion: RMS {knee.rms:.2f} deg, peak difference {knee.peak_diff:+.2f} deg, "
            f"range-of-motion error {knee.rom_error:+.2f} deg"
        )
    return [out / "compare.json", out / "compare.csv"]


def step_report(state: DemoState) -> list[Path]:
    """Write the HTML report (angles against the truth, fit quality, model over the cloud)."""
    from legmocap.pipeline.report import make_report

    path = make_report(
        state.files["result"], state.out_dir / "report.html", reference_path=state.files["truth"]
    )
    state.files["report"] = Path(path)
    pngs = sorted(state.out_dir.glob("report_*.png"))
    if pngs:
        state.lines.append(f"figures beside it: {', '.join(p.name for p in pngs)}")
    return [Path(path)]


#: the demo's steps, in order
STEPS: list[DemoStep] = [
    DemoStep("simulate a session, scan and truth", step_simulate),
    DemoStep("calibrate the sensor's depth offset", step_calibrate_depth),
    DemoStep("build the model from the scan", step_build_model),
    DemoStep("picture the model", step_model_picture),
    DemoStep("track the trial", step_track),
    DemoStep("accuracy against the simulator's truth", step_accuracy),
    DemoStep("export for OpenSim and AnyBody", step_export),
    DemoStep("compare with the truth", step_compare),
    DemoStep("write the report", step_report),
]


def run_demo(
    out_dir: str | Path,
    config: Config,
    *,
    seed: int = 0,
    fps: float = 30.0,
    steps: list[DemoStep] | None = None,
    on_step: Callable[[int, int, DemoStep], None] | None = None,
    on_done: Callable[[int, int, StepRecord], None] | None = None,
    progress: Progress | None = None,
) -> DemoState:
    """Run the demo steps into a fresh ``out_dir`` (must not exist or be empty).

    on_step(k, n, step) is called before step k of n, on_done(k, n, record) after it;
    progress(stage, done, total) is passed to the long stages (simulation, tracking).
    Returns the state, whose ``records`` hold each step's outputs and times.
    """
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SimulationError(f"{out}: demo output folder exists and is not empty")
    if fps not in (15.0, 30.0):
        raise SimulationError(f"fps must be 15 or 30 (Kinect v2), got {fps:g}")
    out.mkdir(parents=True, exist_ok=True)
    state = DemoState(out_dir=out, config=config, seed=seed, fps=fps, progress=progress)
    todo = STEPS if steps is None else steps
    for k, step in enumerate(todo):
        if on_step:
            on_step(k + 1, len(todo), step)
        state.lines = []
        wall0, cpu0 = time.perf_counter(), time.process_time()
        written = step.run(state)
        record = StepRecord(
            title=step.title,
            written=tuple(Path(p) for p in written),
            lines=tuple(state.lines),
            wall_s=time.perf_counter() - wall0,
            cpu_s=time.process_time() - cpu0,
        )
        state.records.append(record)
        if on_done:
            on_done(k + 1, len(todo), record)
    state.lines = []
    return state
