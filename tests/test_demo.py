"""``legmocap demo``: one real run as a user starts it, and its promises checked."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.kinematics.landmarks import ANGLES
from legmocap.pipeline.demo import STEPS, DemoStep, run_demo, trial_accuracy

TRIAL = "flex90"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """``legmocap demo -o OUT`` as a real subprocess, once for the module."""
    out = tmp_path_factory.mktemp("demo") / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "legmocap", "demo", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=500,
    )
    return out, proc


def test_demo_succeeds_quietly_on_stderr(demo_run):
    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr
    assert "Warning" not in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_demo_writes_every_promised_output(demo_run):
    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr
    export = out / "export"
    promised = [
        out / "simulated" / "session.h5",
        out / "simulated" / "truth" / f"{TRIAL}.npz",
        out / "model.h5",
        out / "model.png",
        out / "result.h5",
        out / "accuracy.json",
        export / f"{TRIAL}.trc",
        export / f"{TRIAL}.mot",
        export / "model.osim",
        export / f"{TRIAL}_angles.csv",
        out / "compare" / "compare.json",
        out / "report.html",
    ]
    missing = [str(p) for p in promised if not p.is_file() or p.stat().st_size == 0]
    assert not missing, missing
    anybody = export / "anybody"
    assert anybody.is_dir() and any(anybody.iterdir())
    assert (out / "model.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "<html" in page.lower()
    assert sorted(out.glob("report_*.png")), "the report's figures are not beside it"
    # every output named on stdout exists
    for line in proc.stdout.splitlines():
        if line.strip().startswith("-> "):
            assert (out / line.strip()[3:]).exists(), line


def test_demo_prints_steps_with_times_and_ends_with_the_report(demo_run):
    out, proc = demo_run
    lines = proc.stdout.strip().splitlines()
    assert len([s for s in lines if re.match(r"\[\d/\d\] ", s)]) == len(STEPS)
    assert len(re.findall(r"\(\d+\.\d s, CPU \d+\.\d s\)", proc.stdout)) == len(STEPS)
    assert lines[-1].startswith("open the report: ")
    assert Path(lines[-1].split(": ", 1)[1]) == (out / "report.html").resolve()


def test_demo_prints_its_accuracy_against_the_truth(demo_run):
    out, proc = demo_run
    printed = {}
    for a in ANGLES:
        m = re.search(rf"^\s+{a}\s+RMS\s+(\d+\.\d+) deg", proc.stdout, re.M)
        assert m, f"no accuracy line for {a}"
        printed[a] = float(m.group(1))
    m = re.search(r"landmark RMSE (\d+\.\d) mm", proc.stdout)
    assert m, "no landmark RMSE line"
    acc = json.loads((out / "accuracy.json").read_text(encoding="utf-8"))
    for a in ANGLES:
        assert printed[a] == pytest.approx(acc["angles_deg"][a]["rms"], abs=0.006)
    assert float(m.group(1)) == pytest.approx(acc["landmark_rmse_mm"], abs=0.06)
    # loose sanity bounds: the pipeline works (the benchmark holds the real targets)
    assert max(printed.values()) < 10.0
    assert acc["landmark_rmse_mm"] < 30.0
    assert acc["tracked"] >= 0.9 * acc["frames"]
    # compare.json is the same comparison (`legmocap compare` of the result with the truth)
    comp = json.loads((out / "compare" / "compare.json").read_text(encoding="utf-8"))
    for a in ANGLES:
        assert comp["angles"][a]["rms"] == pytest.approx(acc["angles_deg"][a]["rms"])


def test_landmark_offset_splits_the_error_exactly(demo_run):
    out, proc = demo_run
    acc = trial_accuracy(out / "result.h5", out / "simulated" / "truth" / f"{TRIAL}.npz")
    # mean squared error = |mean error|^2 + mean squared error about the mean
    total = acc.landmark_rmse_mm**2
    parts = (
        float(np.sum(np.square(acc.landmark_offset_mm))) + acc.landmark_rmse_without_offset_mm**2
    )
    assert total == pytest.approx(parts, rel=1e-9)
    assert acc.scored <= acc.tracked <= acc.frames <= acc.simulated
    assert "mean offset" in proc.stdout


def test_the_demo_measures_the_scans_thicker_thigh(demo_run):
    """The simulated scan's thigh is 3 mm thicker mid-thigh than in the trial (the realistic
    scan tissue mismatch): the tracker measures the thigh's surface offset near -3 mm and
    the result file records it (provenance, per trial)."""
    from legmocap.formats.result_file import read_result

    out, _ = demo_run
    offsets = read_result(out / "result.h5").provenance["trials"][TRIAL]["tissue_offsets_mm"]
    assert set(offsets) == {"thigh"} and -4.5 < offsets["thigh"] < -1.5


def test_demo_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("mine", encoding="utf-8")
    res = CliRunner().invoke(cli, ["demo", "-o", str(tmp_path)])
    assert res.exit_code == 1
    assert res.output.strip().splitlines()[-1].startswith("legmocap: error: ")
    assert "not empty" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_run_demo_times_each_step(tmp_path):
    def write(state):
        path = state.out_dir / "x.txt"
        path.write_text("x", encoding="utf-8")
        state.lines.append("one line")
        return [path]

    seen = []
    state = run_demo(
        tmp_path / "d",
        Config(),
        steps=[DemoStep("write", write)],
        on_done=lambda k, n, rec: seen.append((k, n, rec)),
    )
    ((k, n, rec),) = seen
    assert (k, n) == (1, 1)
    assert rec.written == (tmp_path / "d" / "x.txt",)
    assert rec.lines == ("one line",)
    assert rec.wall_s >= 0 and rec.cpu_s >= 0
    assert state.records == [rec]
