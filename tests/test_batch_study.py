"""A 3-subject simulated study, end to end, serially and on a local Dask cluster of 2 workers.

One short simulated session (20 frames at 15 Hz) is copied to three subjects; the study
config makes tracking cheap (few iterations, few data points). The serial reference is run
through the real CLI in a subprocess (``legmocap batch --serial``); the parallel runs must
match it bit for bit (arrays of the HDF5 files, bytes of every exported file). The serial
run is interrupted with SIGINT (Ctrl-C) after its first trial and resumed, so the reference
also checks that an interrupted and resumed study gives the same files.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.pipeline.batch import close_client, make_client, run_study
from legmocap.pipeline.manifest import read_manifest

SUBJECTS = ("S01", "S02", "S03")
MASSES = (61.0, 72.5, 80.0)
TRIAL = "flex90"
#: cheap tracking for a test (the simulated scan's RHEE sits ~25 mm off its surface)
FAST_CONFIG = """\
[config]
model = { max_landmark_distance_m = 0.035, voxel_size_m = 0.003 }
preprocess = { outlier_neighbours = 30 }
track = { max_rmse_m = 0.03, init_hypotheses = 2, max_data_points = 400, max_iterations = 10, \
model_samples = 100 }
[compare]
cycle = "whole"
"""
#: S01 lists its trial and has a reference (the simulation's ground truth) to compare with
S01_EXTRA = f'trials = ["{TRIAL}"]\n[subjects.references]\n{TRIAL} = "S01/truth.npz"\n'
#: files whose content legitimately differs between two runs (times, paths)
RUN_RECORDS = {"provenance.json", "model.provenance.json", "summary.csv"}
#: outputs known not to be reproducible yet, and why (reported, the test xfails on them)
KNOWN_NONDETERMINISTIC: dict[str, str] = {}


STAGES = (
    "legmocap.pipeline.simulate:simulate_session",
    "legmocap.pipeline.model_build:build_model_file",
    "legmocap.pipeline.track:track_session",
    "legmocap.pipeline.export:export_result",
    "legmocap.pipeline.compare:compare_result",
)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> Path:
    """One simulated subject: session.h5 (background + 20-frame trial), scan.ply, scan.pp."""
    import importlib

    for stage in STAGES:  # written by other engineers: skip (never pass) while missing
        module, name = stage.split(":")
        try:
            getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as exc:  # pragma: no cover
            pytest.skip(f"pipeline stage {stage} is missing: {exc}")
    from legmocap.pipeline.simulate import SimulationRequest, simulate_session

    out = tmp_path_factory.mktemp("sim") / "subject"
    request = SimulationRequest(
        motions=(TRIAL,), fps=15.0, seconds=20 / 15, seed=3, level="clean", background_frames=8
    )
    simulate_session(out, request, Config())
    return out


def _subject_entry(sid: str, mass: float, extra: str = "") -> str:
    return (
        f'[[subjects]]\nid = "{sid}"\nsession = "{sid}/session.h5"\nscans = ["{sid}/scan.ply"]\n'
        f'landmarks = ["{sid}/scan.pp"]\nbody_mass_kg = {mass}\n{extra}'
    )


def _write_manifest(folder: Path, name: str, entries: list[str]) -> Path:
    path = folder / name
    path.write_text('[study]\nname = "test study"\n' + FAST_CONFIG + "\n".join(entries))
    return path


def _copy_subject(simulated: Path, folder: Path, sid: str) -> None:
    (folder / sid).mkdir(parents=True)
    for name in ("session.h5", "scan.ply", "scan.pp"):
        shutil.copy2(simulated / name, folder / sid / name)


def _entries(extra: dict[str, str] | None = None) -> list[str]:
    """The manifest entries of S01..S03 (trials listed for S01 only), plus extra lines."""
    extra = extra or {}
    return [
        _subject_entry(sid, m, (S01_EXTRA if sid == "S01" else "") + extra.get(sid, ""))
        for sid, m in zip(SUBJECTS, MASSES, strict=True)
    ]


@pytest.fixture(scope="module")
def study(simulated, tmp_path_factory) -> Path:
    """The study folder with S01..S03 and study.toml."""
    folder = tmp_path_factory.mktemp("study")
    for sid in SUBJECTS:
        _copy_subject(simulated, folder, sid)
    shutil.copy2(simulated / "truth" / f"{TRIAL}.npz", folder / "S01" / "truth.npz")
    return _write_manifest(folder, "study.toml", _entries())


def _outputs_left(out: Path) -> list[str]:
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def serial_out(study, tmp_path_factory) -> Path:
    """The serial reference, through the real CLI in a subprocess: interrupted (Ctrl-C)
    after the first trial, then rerun to completion."""
    out = tmp_path_factory.mktemp("serial") / "out"
    cmd = [sys.executable, "-m", "legmocap", "batch", str(study), "-o", str(out), "--serial"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = out / "S01" / TRIAL / "provenance.json"
    try:
        deadline = time.monotonic() + 300
        while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stdout[-2000:] + stderr[-2000:]
    assert "legmocap: " in stderr  # one line: aborted
    left = _outputs_left(out)
    assert not [f for f in left if f.endswith(".part")], left  # nothing half-written
    assert f"S01/{TRIAL}/result.h5" in left
    assert f"S02/{TRIAL}/provenance.json" not in left

    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "3 of 3 trials ok (1 up to date)" in proc.stdout
    assert f"S01/{TRIAL}  skipped" in proc.stdout
    for sid in SUBJECTS[1:]:
        assert f"{sid}/{TRIAL}  done" in proc.stdout
    return out


@pytest.fixture(scope="module")
def client():
    c = make_client(workers=2)
    try:
        yield c
    finally:
        close_client(c)


def _h5_arrays(path: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            out[name] = obj[()]

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def _output_files(out: Path) -> list[str]:
    return sorted(
        p.relative_to(out).as_posix()
        for p in out.rglob("*")
        if p.is_file() and p.name not in RUN_RECORDS
    )


def assert_same_outputs(a: Path, b: Path, subjects=SUBJECTS) -> list[str]:
    """Every output of the subjects in run a equals run b's: HDF5 arrays bit for bit, other
    files byte for byte. Returns the reasons of the known non-reproducible outputs that
    differed."""
    known: set[str] = set()
    files = [f for f in _output_files(a) if f.split("/")[0] in subjects]
    assert files == _output_files(b)
    assert any(f.endswith("result.h5") for f in files)
    assert any(f.endswith(".trc") for f in files)
    assert f"S01/{TRIAL}/compare/compare.json" in files
    for rel in files:
        if rel.endswith(".h5"):
            x, y = _h5_arrays(a / rel), _h5_arrays(b / rel)
            assert x.keys() == y.keys(), rel
            for k in x:
                u, v = np.asarray(x[k]), np.asarray(y[k])
                assert u.dtype == v.dtype and u.shape == v.shape, f"{rel}:{k}"
                if u.dtype == object:
                    assert u.tolist() == v.tolist(), f"{rel}:{k}"
                else:
                    assert u.tobytes() == v.tobytes(), f"{rel}:{k} differs"
        elif (a / rel).read_bytes() != (b / rel).read_bytes():
            why = [r for k, r in KNOWN_NONDETERMINISTIC.items() if k in f"/{rel}"]
            assert why, f"{rel} differs"
            known.update(why)
    return sorted(known)


def xfail_if_known(known: list[str]) -> None:
    """At the end of a test: an expected failure naming what is not reproducible yet."""
    if known:
        pytest.xfail("outputs differ between runs: " + "; ".join(known))


def _mtimes(out: Path) -> dict[str, int]:
    return {sid: (out / sid / TRIAL / "result.h5").stat().st_mtime_ns for sid in SUBJECTS}


def test_parallel_run_matches_serial_and_resumes(study, serial_out, client, tmp_path):
    out = tmp_path / "out"
    outcomes = run_study(read_manifest(study), out, client=client)
    assert [o.trial for o in outcomes] == [f"{s}/{TRIAL}" for s in SUBJECTS]
    assert [o.status for o in outcomes] == ["done"] * 3, [o.error for o in outcomes]
    assert all(o.frames == 20 and o.frames_tracked > 0 for o in outcomes)
    known = assert_same_outputs(serial_out, out)
    summary = (out / "summary.csv").read_text().splitlines()
    assert summary[0] == "trial,status,frames,frames_tracked,fit_rmse_mm,seconds,error"
    assert len(summary) == 4

    # a rerun does no work
    before = _mtimes(out)
    again = run_study(read_manifest(study), out, client=client)
    assert [o.status for o in again] == ["skipped"] * 3
    assert [o.frames_tracked for o in again] == [o.frames_tracked for o in outcomes]
    assert _mtimes(out) == before

    # changing one trial's config redoes only that trial
    extra = {"S02": f"[subjects.trial_config.{TRIAL}]\ntrack = {{ max_iterations = 6 }}\n"}
    changed = _write_manifest(study.parent, "study_changed.toml", _entries(extra))
    redo = run_study(read_manifest(changed), out, client=client)
    assert [o.status for o in redo] == ["skipped", "done", "skipped"]
    after = _mtimes(out)
    assert after["S01"] == before["S01"] and after["S03"] == before["S03"]
    assert after["S02"] != before["S02"]
    xfail_if_known(known)


def test_killed_worker_and_corrupted_session(study, simulated, serial_out, client, tmp_path):
    folder = study.parent
    if not (folder / "S04").exists():
        _copy_subject(simulated, folder, "S04")
        session = folder / "S04" / "session.h5"
        with open(session, "r+b") as f:  # a copy cut short: HDF5 cannot open it
            f.truncate(session.stat().st_size // 2)
    entries = _entries()[:2]  # S01, S02 and the corrupted S04
    entries.append(_subject_entry("S04", 70.0, f'trials = ["{TRIAL}"]\n'))
    manifest = _write_manifest(folder, "study_s04.toml", entries)

    killed: list[tuple[str, list[str]]] = []
    stop = threading.Event()

    def kill_a_worker_tracking_a_trial():
        # watch the scheduler (a trial takes seconds, the poll milliseconds) and kill the
        # first worker seen tracking a trial, whenever that happens
        while not stop.is_set() and not killed:
            busy = {w: [str(k) for k in keys] for w, keys in client.processing().items()}
            worker = next((w for w, k in busy.items() if any("trial-" in x for x in k)), None)
            if worker is not None:
                pids = client.run(os.getpid)
                if worker in pids:
                    os.kill(pids[worker], signal.SIGKILL)
                    killed.append((worker, busy[worker]))
                    return
            time.sleep(0.005)

    watcher = threading.Thread(target=kill_a_worker_tracking_a_trial, daemon=True)
    watcher.start()
    out = tmp_path / "out"
    try:
        outcomes = run_study(read_manifest(manifest), out, client=client)
    finally:
        stop.set()
        watcher.join(timeout=10)
    assert killed, "no worker was seen tracking a trial"
    status = {o.trial: o for o in outcomes}
    bad = status.pop(f"S04/{TRIAL}")
    assert bad.status == "failed"
    assert "session.h5" in bad.error
    assert all(o.status in ("done", "skipped") for o in status.values()), status
    assert "failed" in (out / "S04" / TRIAL / "provenance.json").read_text()
    shutil.rmtree(out / "S04")  # the serial reference has no S04
    known = assert_same_outputs(serial_out, out, subjects=("S01", "S02"))
    assert not list(out.rglob(".*.part")), "a temporary file was left behind"
    xfail_if_known(known)


def test_batch_init_and_cli(study, serial_out, client, tmp_path):
    folder = tmp_path / "found"
    for sid in ("S01", "S02"):
        (folder / sid).mkdir(parents=True)
        for name in ("session.h5", "scan.ply", "scan.pp"):
            (folder / sid / name).symlink_to(study.parent / sid / name)
    runner = CliRunner()
    res = runner.invoke(cli, ["batch", "init", str(folder)])
    assert res.exit_code == 0, res.output
    found = read_manifest(folder / "study.toml")
    assert [s.id for s in found.subjects] == ["S01", "S02"]
    assert [t.key for t in found.trials] == [f"S01/{TRIAL}", f"S02/{TRIAL}"]
    assert found.subjects[0].scans == ((folder / "S01" / "scan.ply").resolve(),)
    assert found.subjects[0].body_mass_kg == 72.0  # from the session
    res = runner.invoke(cli, ["batch", "init", str(folder)])
    assert res.exit_code == 1 and "exists already" in res.output

    # the CLI on the finished serial output: nothing to do, table and summary printed
    res = runner.invoke(cli, ["batch", str(study), "-o", str(serial_out), "--serial"])
    assert res.exit_code == 0, res.output
    assert res.output.count("skipped") == 3
    assert "3 of 3 trials ok (3 up to date)" in res.output

    # --scheduler joins a running cluster (the workers find the serial outputs up to date)
    address = client.scheduler.address
    res = runner.invoke(cli, ["-q", "batch", str(study), "-o", str(serial_out),
                              "--scheduler", address])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "3 of 3 trials ok (3 up to date)" in res.output
    assert client.status == "running"  # joining never closes the cluster it joined

    res = runner.invoke(cli, ["batch", str(study), "-o", str(serial_out), "--dry-run"])
    assert res.exit_code == 0 and "0 of 3 trials to do" in res.output, res.output
    res = runner.invoke(cli, ["batch", str(study), "-o", str(tmp_path / "new"), "--dry-run"])
    assert res.exit_code == 0 and "3 of 3 trials to do" in res.output, res.output
    assert not (tmp_path / "new").exists()

    res = runner.invoke(cli, ["batch", str(tmp_path / "nope.toml"), "-o", str(tmp_path / "o")])
    assert res.exit_code == 1
    assert "legmocap: error:" in res.output and "nope.toml" in res.output
