"""The study runner without tracking: failures as outcomes, reruns of failures, the plan,
the summary table and CSV, cleanup of temporaries left by killed workers."""

from __future__ import annotations

import csv

import numpy as np

from legmocap.pipeline.batch import (
    TrialOutcome,
    plan_study,
    process_trial,
    run_study,
    summary_table,
)
from legmocap.pipeline.manifest import read_manifest


def _study(tmp_path):
    from legmocap.formats.session import create_session
    from legmocap.geometry.camera import CameraIntrinsics
    from legmocap.sensor import DepthFrame, SensorInfo

    (tmp_path / "S01").mkdir()
    intr = CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)
    with create_session(tmp_path / "S01" / "s.h5", SensorInfo("test", "0", intr)) as s:
        with s.add_recording("flex90", kind="trial", fps=30.0) as rec:
            rec.append(DepthFrame(np.full((6, 8), 1000, np.uint16), 0.0, 0))
    (tmp_path / "S01" / "scan.ply").write_text("not a ply file")
    (tmp_path / "S01" / "scan.pp").write_text("<PickedPoints/>")
    (tmp_path / "study.toml").write_text(
        '[[subjects]]\nid = "S01"\nsession = "S01/s.h5"\nscan = "S01/scan.ply"\n'
        'landmarks = "S01/scan.pp"\n'
    )
    return read_manifest(tmp_path / "study.toml")


def test_a_failed_model_fails_its_trials_and_is_retried(tmp_path):
    study = _study(tmp_path)
    out = tmp_path / "out"
    seen = []
    (outcome,) = run_study(study, out, progress=seen.append)
    assert seen == [outcome]
    assert outcome.trial == "S01/flex90" and outcome.status == "failed"
    assert outcome.error.startswith("model build failed:") and "scan.ply" in outcome.error
    rows = list(csv.DictReader((out / "summary.csv").read_text().splitlines()))
    assert rows[0]["trial"] == "S01/flex90" and rows[0]["status"] == "failed"
    assert rows[0]["error"] == outcome.error
    assert plan_study(study, out) == [("S01/flex90", "to do")]
    (again,) = run_study(study, out)  # a failure is never "up to date"
    assert again.status == "failed"


def test_a_failing_stage_is_recorded_and_temporaries_are_cleaned(tmp_path):
    study = _study(tmp_path)
    (trial,) = study.trials
    folder = tmp_path / "out" / "S01" / "flex90"
    (folder / "export" / ".legmocap-export-x").mkdir(parents=True)
    (folder / ".result.h5.abc.part").write_text("left by a killed worker")
    outcome = process_trial(trial, str(tmp_path / "S01" / "scan.ply"), tmp_path / "out")
    assert outcome.status == "failed" and "scan.ply" in outcome.error  # not a model file
    assert '"status": "failed"' in (folder / "provenance.json").read_text()
    assert not (folder / ".result.h5.abc.part").exists()
    assert not (folder / "export" / ".legmocap-export-x").exists()


def test_summary_table():
    table = summary_table(
        [
            TrialOutcome("S01/flex90", "done", 20, 19, 2.5, 12.25),
            TrialOutcome("S02/kick", "failed", error="S02/s.h5: truncated file"),
        ]
    )
    lines = table.splitlines()
    assert lines[0].split() == ["trial", "status", "tracked", "fit", "RMS", "(mm)", "time",
                                "(s)", "error"]  # fmt: skip
    assert lines[1].split() == ["S01/flex90", "done", "19/20", "2.50", "12.2"]
    assert lines[2].endswith("S02/s.h5: truncated file")


def test_tasks_carry_paths_not_arrays(tmp_path):
    import pickle

    study = _study(tmp_path)
    (subject,) = study.subjects
    # what goes through the scheduler: the subject / trial specs (paths + config), outcomes
    assert len(pickle.dumps(subject)) < 20_000
    assert len(pickle.dumps(TrialOutcome("S01/flex90", "done", 20, 20, 1.0, 1.0))) < 1_000
