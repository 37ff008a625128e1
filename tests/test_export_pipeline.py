"""export(): selection, body mass, errors, atomicity, lab frame, multiple trials."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from _export_fixtures import make_result, make_trial

from legmocap.config import Config, ExportConfig
from legmocap.errors import ExportError, FormatError
from legmocap.formats.trc import read_trc
from legmocap.pipeline.export import EXPORT_KINDS, export, select_kinds


def test_select_kinds():
    assert select_kinds(None) == EXPORT_KINDS
    assert select_kinds("mot, trc") == ("trc", "mot")
    with pytest.raises(ExportError, match="unknown export kind"):
        select_kinds("trc,fbx")
    with pytest.raises(ExportError, match="nothing"):
        select_kinds(" , ")


def test_body_mass_precedence_and_summary_file(tmp_path):
    result = make_result(n_frames=10, untracked=(2,), body_mass_kg=None)
    s = export(result, tmp_path / "a", Config(), only="trc")
    assert (s.body_mass_kg, s.body_mass_source) == (75.0, "configuration default")
    s = export(replace(result, body_mass_kg=62.0), tmp_path / "b", only="trc")
    assert (s.body_mass_kg, s.body_mass_source) == (62.0, "session")
    s = export(result, tmp_path / "c", ExportConfig(), only="trc", body_mass_kg=90.0)
    assert (s.body_mass_kg, s.body_mass_source) == (90.0, "command line")
    info = json.loads((tmp_path / "c/export.json").read_text())
    assert info["trials"][0]["n_left_out"] == 1 and info["body_mass_kg"] == 90.0
    T = np.array(info["trials"][0]["T_lab_camera"])
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    with pytest.raises(ExportError, match="body mass"):
        export(result, tmp_path / "d", only="trc", body_mass_kg=-1.0)


def test_trc_untracked_empty_option(tmp_path):
    result = make_result(n_frames=10, untracked=(0, 4, 5))
    export(result, tmp_path, ExportConfig(trc_untracked="empty"), only="trc")
    trc = read_trc(tmp_path / "walk.trc")
    np.testing.assert_array_equal(trc.frame_numbers, np.arange(2, 11))  # leading row dropped
    assert np.isnan(trc.positions_m[[3, 4]]).all() and np.isfinite(trc.positions_m[0]).all()
    assert "nan" not in (tmp_path / "walk.trc").read_text().lower()


def test_nothing_tracked_or_unknown_trial_raises_and_writes_nothing(tmp_path):
    result = make_result(n_frames=5, untracked=range(5))
    with pytest.raises(ExportError, match="no tracked frame"):
        export(result, tmp_path)
    with pytest.raises(ExportError, match="no trial"):
        export(make_result(n_frames=5), tmp_path, trials=["nope"])
    assert list(tmp_path.iterdir()) == []


def test_failure_while_writing_leaves_no_file(tmp_path):
    result = make_result(n_frames=6)
    model = result.model
    foot = model.segments[3]
    bad = replace(foot, landmarks_m={**foot.landmarks_m, "BAD NAME": np.zeros(3)})
    model = replace(model, segments=model.segments[:3] + (bad,))
    trial = make_trial(model, "walk", 6)
    result = replace(result, model=model, trials={"walk": trial})
    (tmp_path / "keep.txt").write_text("x")
    with pytest.raises(FormatError, match="white space"):
        export(result, tmp_path, only="angles,trc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_two_trials_share_one_model(tmp_path):
    result = make_result(n_frames=8)
    second = make_trial(result.model, "run 2", 8, untracked=(1,))
    result = replace(result, trials={**result.trials, "run 2": second})
    s = export(result, tmp_path, only="trc,mot,ik")
    names = {p.name for p in s.paths}
    assert {"walk.trc", "run_2.trc", "walk.mot", "run_2.mot", "run_2_ik_setup.xml"} <= names
    assert [t.n_left_out for t in s.trials] == [0, 1]
    assert "run_2_ik_setup.xml" in (tmp_path / "opensim_workflow.md").read_text()


def test_identity_or_nan_lab_frame_is_recomputed(tmp_path):
    from _export_fixtures import with_lab_frame

    result = make_result(n_frames=6)
    s1 = export(with_lab_frame(result, np.eye(4)), tmp_path / "a", only="trc")
    s2 = export(result, tmp_path / "b", only="trc")  # NaN
    np.testing.assert_allclose(s1.trials[0].T_lab_camera, s2.trials[0].T_lab_camera)
    assert not np.allclose(s1.trials[0].T_lab_camera, np.eye(4))
    y = read_trc(tmp_path / "a/walk.trc").marker("RASI")[:, 1]
    assert np.all(y > 0.8)  # the ASIS is about 0.93 m above the floor: Y is up


def test_frames_without_the_ankle_are_left_out(tmp_path):
    """A tracked frame whose foot the sensor did not see (no ankle angle) is left out of the
    exports like an untracked one (``TrialResult.measured``)."""
    result = make_result(n_frames=10, untracked=(2,))
    walk = result.trials["walk"]
    seen = np.ones((10, 4), bool)
    seen[[5, 6], 3] = False
    walk = replace(walk, segment_observed=seen)
    np.testing.assert_array_equal(np.flatnonzero(~walk.measured), [2, 5, 6])
    s = export(replace(result, trials={"walk": walk}), tmp_path, only="trc,angles")
    assert s.trials[0].n_left_out == 3 and s.trials[0].n_exported == 7
    trc = read_trc(tmp_path / "walk.trc")
    np.testing.assert_array_equal(trc.frame_numbers, [1, 2, 4, 5, 8, 9, 10])
