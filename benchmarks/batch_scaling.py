"""Scaling of ``legmocap batch``: wall time of a study on 1 and 2 workers, and Dask overhead.

A simulated subject (one trial) is copied to ``--subjects`` subjects, so every subject is the
same amount of work; the study runs on a local cluster of 1 worker, then of 2 workers (each
one process, one thread), each time into a fresh output folder. Worker start-up is excluded
and reported separately: each worker first processes one subject into a scratch folder
(imports, numba compilation). Then the scheduler overhead per task is measured with many
no-op tasks (``abs``), in one batch (throughput) and one at a time (round trip).

    .venv/bin/python benchmarks/batch_scaling.py [--subjects 4] [--frames 30] [--tasks 2000]

Target on a 2-core machine: speed-up >= 1.7x from 1 to 2 workers. Uses ~2-3 minutes of CPU.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from legmocap.config import Config  # noqa: E402
from legmocap.pipeline.batch import close_client, make_client, run_study  # noqa: E402
from legmocap.pipeline.manifest import read_manifest  # noqa: E402

#: cheap tracking, as in tests/test_batch_study.py
STUDY_CONFIG = """\
[config]
model = { max_landmark_distance_m = 0.035, voxel_size_m = 0.003 }
preprocess = { outlier_neighbours = 30 }
track = { max_rmse_m = 0.03, init_hypotheses = 2, max_data_points = 400, max_iterations = 10, \
model_samples = 100 }
"""


def make_study(folder: Path, subjects: int, frames: int) -> Path:
    """Simulate one subject and copy it ``subjects`` times; returns the manifest."""
    from legmocap.pipeline.simulate import SimulationRequest, simulate_session

    sim = folder / "sim"
    request = SimulationRequest(
        motions=("flex90",), fps=15.0, seconds=frames / 15, seed=5, level="clean",
        background_frames=8,
    )  # fmt: skip
    simulate_session(sim, request, Config())
    lines = ['[study]\nname = "scaling"\n', STUDY_CONFIG]
    for k in range(subjects):
        sid = f"S{k + 1:02d}"
        (folder / sid).mkdir()
        for name in ("session.h5", "scan.ply", "scan.pp"):
            shutil.copy2(sim / name, folder / sid / name)
        lines.append(
            f'[[subjects]]\nid = "{sid}"\nsession = "{sid}/session.h5"\n'
            f'scans = ["{sid}/scan.ply"]\nlandmarks = ["{sid}/scan.pp"]\nbody_mass_kg = 70.0\n'
        )
    manifest = folder / "study.toml"
    manifest.write_text("\n".join(lines))
    return manifest


def _warm_up(manifest: str, scratch: str) -> None:
    """On a worker: process the first subject once into a scratch folder, so that imports
    and numba's compilation (cached on disk, but invalidated by every code change) are not
    timed."""
    from legmocap.pipeline.batch import _model_or_error, process_trial

    subject = read_manifest(manifest).subjects[0]
    out = Path(scratch) / str(os.getpid())
    model, error = _model_or_error(subject, str(out))
    process_trial(subject.trials[0], model, out, model_error=error)


def time_study(manifest: Path, out: Path, workers: int) -> tuple[float, float, float, list]:
    """(start-up s, study wall s, worker CPU s, outcomes) on a fresh local cluster."""
    t0 = time.perf_counter()
    client = make_client(workers=workers)
    try:
        client.wait_for_workers(workers)
        client.run(_warm_up, str(manifest), str(out.parent / f"warm_{workers}w"))
        startup = time.perf_counter() - t0
        cpu0 = client.run(time.process_time)
        t1 = time.perf_counter()
        outcomes = run_study(read_manifest(manifest), out, client=client)
        wall = time.perf_counter() - t1
        cpu1 = client.run(time.process_time)
        if set(cpu1) != set(cpu0):
            print(f"note: a worker restarted during the {workers}-worker run", file=sys.stderr)
        cpu = sum(cpu1[w] - cpu0[w] for w in cpu1 if w in cpu0)
        return startup, wall, cpu, outcomes
    finally:
        close_client(client)


def task_overhead(n_tasks: int, n_round_trips: int = 50) -> tuple[float, float]:
    """(throughput ms per no-op task over a batch, round-trip ms of one task) on 2 workers."""
    client = make_client(workers=2)
    try:
        client.wait_for_workers(2)
        client.gather(client.map(abs, range(100), pure=False))  # warm the connections
        t0 = time.perf_counter()
        client.gather(client.map(abs, range(n_tasks), pure=False))
        batch_ms = (time.perf_counter() - t0) / n_tasks * 1000
        t0 = time.perf_counter()
        for i in range(n_round_trips):
            client.submit(abs, -i, pure=False).result()
        trip_ms = (time.perf_counter() - t0) / n_round_trips * 1000
        return batch_ms, trip_ms
    finally:
        close_client(client)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=4, help="subjects (one trial each)")
    ap.add_argument("--frames", type=int, default=30, help="frames per trial (15 Hz)")
    ap.add_argument("--tasks", type=int, default=2000, help="no-op tasks for the overhead")
    ap.add_argument("--keep", type=Path, help="work in this (empty) folder and keep it")
    args = ap.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="legmocap-batch-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        manifest = make_study(work, args.subjects, args.frames)
        sim_s = time.perf_counter() - t0
        rows = []
        for workers in (1, 2):
            startup, wall, cpu, outcomes = time_study(manifest, work / f"out_{workers}w", workers)
            bad = [o for o in outcomes if o.status != "done"]
            if bad:
                print(f"trial failed: {bad[0].trial}: {bad[0].error}", file=sys.stderr)
                return 1
            rows.append((workers, startup, wall, cpu))
        batch_ms, trip_ms = task_overhead(args.tasks)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    n = args.subjects
    base = rows[0][2]
    print(f"study: {n} subjects x 1 trial x {args.frames} frames "
          f"(simulated in {sim_s:.1f} s); load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")  # fmt: skip
    print(f"{'workers':>7}  {'start-up (s)':>12}  {'study wall (s)':>14}  {'s / trial':>9}  "
          f"{'worker CPU (s)':>14}  {'CPU share':>9}  {'speed-up':>8}")  # fmt: skip
    for workers, startup, wall, cpu in rows:
        print(f"{workers:>7}  {startup:>12.1f}  {wall:>14.1f}  {wall / n:>9.1f}  {cpu:>14.1f}  "
              f"{cpu / (workers * wall):>9.0%}  {base / wall:>7.2f}x")  # fmt: skip
    print(
        "(CPU share: worker CPU time / (workers x wall); below 100% the workers waited for a "
        "core taken by other processes)"
    )
    print(f"scheduler overhead: {batch_ms:.2f} ms per no-op task ({args.tasks} tasks, "
          f"2 workers); {trip_ms:.1f} ms round trip of one task")  # fmt: skip
    speedup = base / rows[1][2]
    cpu_1, cpu_2 = rows[0][3], rows[1][3]
    if cpu_1 > 0 and cpu_2 > 0:  # the parallel run's extra work (scheduling, contention)
        print(f"worker CPU on 2 workers / on 1 worker: {cpu_2 / cpu_1:.2f}")
    busy = os.getloadavg()[0] > (os.cpu_count() or 2) + 1.5  # our 2 workers count too
    print(f"target speed-up >= 1.7x (wall): {'met' if speedup >= 1.7 else 'NOT met'}"
          f"{' (machine busy: wall times are not reliable)' if busy else ''}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
