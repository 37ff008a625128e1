"""The study manifest: paths, override precedence (study < subject < trial), validation."""

import pytest

from legmocap.errors import ConfigError, FormatError
from legmocap.pipeline.manifest import merge_tables, read_manifest


def _layout(tmp_path):
    for name in ("s.h5", "scan.ply", "scan.pp", "ref.mot"):
        (tmp_path / "S01").mkdir(exist_ok=True)
        (tmp_path / "S01" / name).write_text("x")
    return tmp_path


MANIFEST = """
[study]
name = "pilot"
[config]
track = { filter_cutoff_hz = 3.0, max_iterations = 12 }
[[subjects]]
id = "S01"
session = "S01/s.h5"
scans = ["S01/scan.ply"]
landmarks = "S01/scan.pp"
body_mass_kg = 71.5
trials = ["flex90", "kick"]
config = { track = { max_iterations = 20 }, model = { voxel_size_m = 0.003 } }
[subjects.trial_config.kick]
track = { max_iterations = 40 }
[subjects.references]
flex90 = "S01/ref.mot"
"""


def test_precedence_and_paths(tmp_path):
    base = _layout(tmp_path)
    (base / "study.toml").write_text(MANIFEST)
    study = read_manifest(base / "study.toml", check_trials=False)
    assert study.name == "pilot"
    (subject,) = study.subjects
    assert subject.sessions == ((base / "S01" / "s.h5").resolve(),)
    assert subject.body_mass_kg == 71.5
    flex, kick = subject.trials
    assert flex.config.track.filter_cutoff_hz == 3.0  # study
    assert flex.config.track.max_iterations == 20  # subject beats study
    assert kick.config.track.max_iterations == 40  # trial beats subject
    assert kick.config.model.voxel_size_m == 0.003
    assert flex.reference == (base / "S01" / "ref.mot").resolve()
    assert kick.reference is None
    assert [t.key for t in study.trials] == ["S01/flex90", "S01/kick"]


@pytest.mark.parametrize(
    "change, error, words",
    [
        (("voxel_size_m = 0.003", "voxel_size = 0.003"), ConfigError, "voxel_size"),
        (("max_iterations = 40", "max_iterations = -1"), ConfigError, "max_iterations"),
        (('session = "S01/s.h5"', 'session = "S01/missing.h5"'), FormatError, "missing.h5"),
        (('id = "S01"', 'id = ""'), FormatError, "id"),
        (("[subjects.trial_config.kick]", "[subjects.trial_config.walk]"), FormatError, "walk"),
        (("[study]", "[studdy]"), FormatError, "studdy"),
    ],
)
def test_bad_manifests_name_the_problem(tmp_path, change, error, words):
    base = _layout(tmp_path)
    (base / "study.toml").write_text(MANIFEST.replace(*change))
    with pytest.raises(error, match=words):
        read_manifest(base / "study.toml", check_trials=False)


def test_merge_tables_later_wins():
    merged = merge_tables({"track": {"a": 1, "b": 2}}, {"track": {"b": 3}, "model": {"c": 4}})
    assert merged == {"track": {"a": 1, "b": 3}, "model": {"c": 4}}
