"""The numbered examples run headless, in order, on simulated data (small settings)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=400,
    )


def test_examples_are_numbered_scripts():
    names = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert names == [
        "01_simulate_and_inspect.py",
        "02_build_model.py",
        "03_track_and_export.py",
        "04_compare_and_report.py",
    ]


def test_examples_run_in_order(tmp_path):
    out = tmp_path / "out"
    steps = [
        (
            ["01_simulate_and_inspect.py", str(out), "--fps", "15"],
            ["simulated/session.h5", "simulated/scan.ply", "depth_peak.png"],
        ),
        (["02_build_model.py", str(out)], ["model.h5", "model.png"]),
        (
            ["03_track_and_export.py", str(out)],
            [
                "result.h5",
                "export/flex90.trc",
                "export/flex90.mot",
                "export/model.osim",
                "export/flex90_angles.csv",
            ],
        ),
        (["04_compare_and_report.py", str(out)], ["compare/compare.json", "report.html"]),
    ]
    for args, outputs in steps:
        proc = _run(*args)
        assert proc.returncode == 0, f"{args[0]} failed:\n{proc.stderr}"
        assert "Warning" not in proc.stderr, proc.stderr
        missing = [name for name in outputs if not (out / name).is_file()]
        assert not missing, f"{args[0]} did not write {missing}"
    assert "RMS" in proc.stdout
    assert any((out / "export" / "anybody").iterdir())


def test_an_example_without_its_inputs_names_the_one_to_run_first(tmp_path):
    proc = _run("02_build_model.py", str(tmp_path))
    assert proc.returncode != 0
    assert "01_simulate_and_inspect.py" in proc.stderr
    assert not (tmp_path / "model.h5").exists()
