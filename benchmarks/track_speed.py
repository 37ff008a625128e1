"""Tracking speed on one CPU core: the default solver and ``--solver complex`` on the same frames.

Simulates a trial (``legmocap.simulate``, engineer B), builds the subject's model from the
simulated scan (``legmocap.models.build``, engineer D), renders the frames once (not timed),
then for each solver processes every frame (``FrameProcessor``, timed) and tracks it
(``Tracker``, timed separately) and prints a table: frames per second with frame processing
included, the processing and tracking times per frame, and the ratio of the two solvers.

The process is pinned to one core (``os.sched_setaffinity``), BLAS / OpenMP / numba / Open3D
use one thread (environment variables set before numpy is imported, and threadpoolctl when
it is installed). Times are the process's CPU time (``time.process_time``: what one core
delivers, robust to other load on a shared machine), with the wall-clock rate beside them.
The first frame of each solver (initialisation, JIT warm-up) is timed apart from the
steady-state rate; "(all)" includes it.

Usage::

    .venv/bin/python benchmarks/track_speed.py [--motion flex90] [--seconds 3] [--fps 30]
        [--body medium] [--level clean] [--cpu 0] [--solvers lm,complex]

The target (30 frames/s for the default solver, processing included) is the sensor's rate
on clean frames. ``--level realistic`` runs the accuracy benchmark's realistic trial (15 Hz
unless ``--fps``: motion smear, failed frames and their recovery) and says whether the
default solver keeps up with that trial's own frame rate.
"""

from __future__ import annotations

import os

for _var in (
    "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
    "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS",
):  # fmt: skip
    os.environ[_var] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def _pin(cpu: int) -> str:
    note = []
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
        note.append(f"pinned to CPU {cpu}")
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
        note.append("threadpoolctl 1 thread")
    except ImportError:
        note.append("BLAS/OpenMP 1 thread by environment")
    with contextlib.suppress(Exception):
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return ", ".join(note)


def _simulate(motion: str, body_name: str, level: str, seconds: float, fps: float, seed: int):
    from legmocap.config import ModelConfig
    from legmocap.models.build import build_model
    from legmocap.simulate.body import build_body
    from legmocap.simulate.effects import effects_preset
    from legmocap.simulate.scan import simulate_scan
    from legmocap.simulate.simulator import TrialSimulator

    effects = effects_preset(level)
    body = build_body(body_name)
    scan = simulate_scan(body, effects, seed=seed)
    model = build_model(
        scan.points_m, scan.normals, scan.placed_landmarks,
        ModelConfig(max_landmark_distance_m=0.04), subject_id=f"sim-{body_name}",
    )  # fmt: skip
    sim = TrialSimulator(body, motion, fps=fps, duration_s=seconds, effects=effects, seed=seed)
    bg = TrialSimulator(body, None, fps=fps, effects=effects, seed=seed + 1)
    background = np.stack([bg.render(i) for i in range(len(bg))])
    dropped = {int(i) for i in sim.dropped}
    frames = [(sim.render(i), float(sim.times_s[i])) for i in range(len(sim)) if i not in dropped]
    return model, sim.intrinsics, background, frames


def _run(solver: str, model, intrinsics, background, frames) -> dict:
    from legmocap.config import PreprocessConfig, TrackConfig
    from legmocap.preprocess.processor import FrameProcessor
    from legmocap.tracking.tracker import Tracker

    proc = FrameProcessor(intrinsics, background, PreprocessConfig())
    tracker = Tracker(model, dataclasses.replace(TrackConfig(), solver=solver), intrinsics,
                      floor_plane=proc.floor_plane)  # as `legmocap track` does  # fmt: skip
    t_proc, t_track, statuses, n_points, wall = [], [], {}, [], []
    for depth, t in frames:
        w0 = time.perf_counter()
        t0 = time.process_time()
        cloud = proc.process(depth, t)
        t1 = time.process_time()
        fit = tracker.step(cloud)
        t2 = time.process_time()
        wall.append(time.perf_counter() - w0)
        t_proc.append(t1 - t0)
        t_track.append(t2 - t1)
        n_points.append(cloud.n_points)
        statuses[fit.status] = statuses.get(fit.status, 0) + 1
    p, k, w = np.array(t_proc), np.array(t_track), np.array(wall)
    steady = slice(1, None) if len(frames) > 1 else slice(None)
    return {
        "solver": solver,
        "frames": len(frames),
        "first_ms": 1e3 * (p[0] + k[0]),
        "proc_ms": 1e3 * p[steady].mean(),
        "track_ms": 1e3 * k[steady].mean(),
        "fps": 1.0 / (p[steady] + k[steady]).mean(),
        "fps_all": len(frames) / (p.sum() + k.sum()),
        "fps_wall": 1.0 / w[steady].mean(),
        "points": float(np.mean(n_points)),
        "statuses": statuses,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", default="flex90")
    ap.add_argument("--body", default="medium")
    ap.add_argument("--level", default="clean", choices=("clean", "realistic"))
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--fps", type=float, default=None, help="30 (clean) or 15 (realistic)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cpu", type=int, default=0)
    ap.add_argument("--solvers", default="lm,complex")
    args = ap.parse_args(argv)
    if args.fps is None:
        args.fps = 15.0 if args.level == "realistic" else 30.0  # track_accuracy.LEVEL_FPS
    note = _pin(args.cpu)
    print(f"track speed: {args.motion}/{args.body}/{args.level}, {args.seconds:g} s at "
          f"{args.fps:g} Hz; {note}")  # fmt: skip
    t0 = time.perf_counter()
    model, intr, background, frames = _simulate(
        args.motion, args.body, args.level, args.seconds, args.fps, args.seed
    )
    print(f"simulated {len(frames)} frames in {time.perf_counter() - t0:.1f} s (not timed)")
    rows = [_run(s, model, intr, background, frames) for s in args.solvers.split(",")]
    print(
        "\nCPU time of this process (one thread; wall-clock frames/s too, which other load on"
        " the core slows)"
    )
    print(
        f"{'solver':<9}{'frames':>7}{'points':>8}{'first ms':>10}{'proc ms':>9}"
        f"{'track ms':>10}{'frames/s':>10}{'(all)':>8}{'wall f/s':>10}  statuses"
    )
    for r in rows:
        print(
            f"{r['solver']:<9}{r['frames']:>7}{r['points']:>8.0f}{r['first_ms']:>10.0f}"
            f"{r['proc_ms']:>9.1f}{r['track_ms']:>10.1f}{r['fps']:>10.1f}{r['fps_all']:>8.1f}"
            f"{r['fps_wall']:>10.1f}  {r['statuses']}"
        )
    if len(rows) >= 2:
        a, b = rows[0], rows[1]
        print(
            f"\nratio {a['solver']} / {b['solver']}: {a['fps'] / b['fps']:.1f} x frames/s "
            f"(tracking alone {b['track_ms'] / a['track_ms']:.1f} x)"
        )
    target = rows[0]["fps"] >= 30.0
    print(f"target >= 30 frames/s for {rows[0]['solver']} (processing included): "
          f"{'met' if target else 'NOT met'}")  # fmt: skip
    live = rows[0]["fps"] >= args.fps
    print(f"keeps up with this trial's {args.fps:g} frames/s: {'yes' if live else 'no'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
