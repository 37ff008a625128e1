"""Tracking accuracy on simulated trials against the simulator's ground truth.

Runs the simulated cases (thesis movement flex90, abduction, rotation, fast kick, gait-like
stepping; two body sizes) at the ``clean`` level (Kinect noise only) and the ``realistic``
level (every effect on), and prints per angle: RMS, mean difference, SD of difference, peak
difference, Pearson r (degrees, raw per-frame angles of the tracked q), the landmark RMSE in
mm and the fraction of frames tracked. ``--effects`` adds one line per realism effect
(switched on alone on one case) saying what it costs.

The chain is the real one: ``simulate_scan`` -> ``build_model`` (D) -> ``TrialSimulator`` (B)
-> ``FrameProcessor`` (E1) -> ``Tracker`` (E2). Angles are computed from the tracked
landmarks and joint centres with ``legmocap.kinematics.angles`` exactly as the result file
does (truth: camera frame, as the simulator writes it); dropped frames (absent from the recording) are not scored; the all-zero frame must be
marked ``no_data``.

Usage::

    .venv/bin/python benchmarks/track_accuracy.py [--quick] [--effects] [--solver lm|complex]
        [--cases flex90,kick] [--sizes medium,small] [--levels clean,realistic]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from legmocap.config import ModelConfig, PreprocessConfig, TrackConfig
from legmocap.kinematics.angles import angles_from_landmarks
from legmocap.kinematics.landmarks import ANGLES
from legmocap.models.articulated import forward_kinematics, marker_positions
from legmocap.models.build import build_model
from legmocap.preprocess.processor import FrameProcessor
from legmocap.simulate.body import build_body
from legmocap.simulate.effects import effects_preset
from legmocap.simulate.scan import simulate_scan
from legmocap.simulate.simulator import TrialSimulator
from legmocap.tracking import Tracker

CASES = ("flex90", "abduction", "rotation", "kick", "gait")
SIZES = ("medium", "small")
REALISM = (
    "muscle_bulging", "wobbling_mass", "skin_sliding", "scan_tissue_mismatch",
    "scan_fusion_smoothing", "landmark_error", "arm_occlusion", "multipath", "motion_smear",
    "depth_offset", "dropped_frames", "zero_frame",
)  # fmt: skip
#: the simulated scan loses the sole (points below 1 cm), so RHEE can sit ~3 cm from it
MODEL_CONFIG = ModelConfig(max_landmark_distance_m=0.04)
TARGETS = {"clean_rms": 1.0, "real_sd": 2.0, "real_rms": 3.0, "lm_mm": 10.0, "tracked": 0.99}


@dataclasses.dataclass
class CaseResult:
    name: str
    diff_deg: np.ndarray  # (T, 5) tracked - truth (NaN where not tracked)
    est_deg: np.ndarray
    truth_deg: np.ndarray
    landmark_rmse_mm: float
    tracked_fraction: float
    ms_per_frame: float
    statuses: dict


def run_case(motion: str, size: str, level: str, *, solver: str = "lm", fps: float = 30.0,
             duration_s: float | None = None, seed: int = 0,
             overrides: dict | None = None) -> CaseResult:  # fmt: skip
    """Simulate, build the model, process and track one trial; compare with the truth."""
    effects = effects_preset(level, **(overrides or {}))
    body = build_body(size)
    scan = simulate_scan(body, effects, seed=seed)
    model = build_model(scan.points_m, scan.normals, scan.placed_landmarks, MODEL_CONFIG,
                        subject_id=f"sim-{size}")  # fmt: skip
    sim = TrialSimulator(body, motion, fps=fps, duration_s=duration_s, effects=effects, seed=seed)
    bg = TrialSimulator(body, None, fps=fps, effects=effects, seed=seed + 1)
    background = np.stack([bg.render(i) for i in range(len(bg))])
    proc = FrameProcessor(sim.intrinsics, background, PreprocessConfig())
    truth = sim.truth()
    tracker = Tracker(model, dataclasses.replace(TrackConfig(), solver=solver), sim.intrinsics)
    T = len(sim)
    dropped = set(int(i) for i in sim.dropped)
    est = np.full((T, 5), np.nan)
    lm_err = []
    statuses: dict[str, int] = {}
    scored = 0
    n_tracked = 0
    t_total = 0.0
    truth_lm = truth.landmark_dict
    for i in range(T):
        if i in dropped:
            continue
        depth = sim.render(i)
        t0 = time.perf_counter()
        cloud = proc.process(depth, float(sim.times_s[i]))
        fit = tracker.step(cloud)
        t_total += time.perf_counter() - t0
        statuses[fit.status] = statuses.get(fit.status, 0) + 1
        if i in set(int(z) for z in sim.zero):
            continue  # an all-zero frame must be no_data, it is not scored
        scored += 1
        if not fit.tracked:
            continue
        n_tracked += 1
        names, pos = marker_positions(model, forward_kinematics(model, fit.q))
        m = dict(zip(names, pos))
        est[i] = np.degrees(angles_from_landmarks(m))
        common = [n for n in names if n in truth_lm]
        lm_err.append(np.array([np.linalg.norm(m[n] - truth_lm[n][i])
                                for n in common]))  # fmt: skip
    diff = est - truth.angles_deg
    keep = np.array([i not in dropped for i in range(T)])
    lm_rmse = float(np.sqrt(np.mean(np.concatenate(lm_err) ** 2)) * 1e3) if lm_err else np.nan
    return CaseResult(
        name=f"{motion}/{size}/{level}",
        diff_deg=diff[keep],
        est_deg=est[keep],
        truth_deg=truth.angles_deg[keep],
        landmark_rmse_mm=lm_rmse,
        tracked_fraction=n_tracked / max(scored, 1),
        ms_per_frame=1e3 * t_total / max(T - len(dropped), 1),
        statuses=statuses,
    )


def angle_stats(r: CaseResult) -> np.ndarray:
    """(5, 5): per angle RMS, mean, SD, peak |diff|, Pearson r over tracked frames."""
    out = np.full((5, 5), np.nan)
    for k in range(5):
        d = r.diff_deg[:, k]
        ok = np.isfinite(d)
        if ok.sum() < 3:
            continue
        d = d[ok]
        e, t = r.est_deg[ok, k], r.truth_deg[ok, k]
        pr = np.corrcoef(e, t)[0, 1] if np.std(t) > 1e-6 and np.std(e) > 1e-9 else np.nan
        out[k] = [np.sqrt(np.mean(d**2)), d.mean(), d.std(), np.abs(d).max(), pr]
    return out


def print_case(r: CaseResult, level: str) -> bool:
    s = angle_stats(r)
    print(f"\n{r.name}: landmark RMSE {r.landmark_rmse_mm:.1f} mm, tracked "
          f"{100 * r.tracked_fraction:.1f} %, {r.ms_per_frame:.1f} ms/frame, {r.statuses}")  # fmt: skip
    print(f"  {'angle':<24}{'RMS':>7}{'mean':>7}{'SD':>7}{'peak':>7}{'r':>7}")
    for k, name in enumerate(ANGLES):
        print(f"  {name:<24}" + "".join(f"{v:7.2f}" for v in s[k]))
    if level == "clean":
        ok = bool(np.all(s[:, 0] <= TARGETS["clean_rms"]))
    else:
        ok = bool(
            np.all(s[:, 2] <= TARGETS["real_sd"]) and np.all(s[:, 0] <= TARGETS["real_rms"])
            and r.landmark_rmse_mm <= TARGETS["lm_mm"]
        )  # fmt: skip
    ok = ok and r.tracked_fraction >= TARGETS["tracked"]
    print(f"  targets met: {'yes' if ok else 'NO'}")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--sizes", default=",".join(SIZES))
    ap.add_argument("--levels", default="clean,realistic")
    ap.add_argument("--solver", default="lm", choices=("lm", "complex"))
    ap.add_argument("--quick", action="store_true", help="1.5 s of each trial")
    ap.add_argument("--effects", action="store_true", help="cost of each realism effect alone")
    ap.add_argument("--effect-case", default="flex90/medium")
    args = ap.parse_args(argv)
    dur = 1.5 if args.quick else None
    summary = []
    for level in args.levels.split(","):
        for size in args.sizes.split(","):
            for case in args.cases.split(","):
                r = run_case(case, size, level, solver=args.solver, duration_s=dur)
                summary.append((r.name, print_case(r, level)))
    if args.effects:
        case, size = args.effect_case.split("/")
        base = run_case(case, size, "clean", solver=args.solver, duration_s=dur)
        b = angle_stats(base)
        print(f"\nper-effect cost on {case}/{size} (each effect alone on top of clean; "
              "change of RMS per angle in deg, landmark RMSE, tracked):")  # fmt: skip
        print(f"  {'clean':<22}" + "".join(f"{v:7.2f}" for v in b[:, 0])
              + f"  {base.landmark_rmse_mm:6.1f} mm {100 * base.tracked_fraction:5.1f} %")  # fmt: skip
        for eff in REALISM:
            r = run_case(case, size, "clean", solver=args.solver, duration_s=dur,
                         overrides={eff: True})  # fmt: skip
            s = angle_stats(r)
            print(f"  {eff:<22}" + "".join(f"{v:+7.2f}" for v in s[:, 0] - b[:, 0])
                  + f"  {r.landmark_rmse_mm:6.1f} mm {100 * r.tracked_fraction:5.1f} %")  # fmt: skip
    print("\nsummary: " + ", ".join(f"{n} {'ok' if ok else 'MISSED'}" for n, ok in summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
