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


def _tiny_session(path, trials=("flex90", "kick")):
    import numpy as np

    from legmocap.formats.session import create_session
    from legmocap.geometry.camera import CameraIntrinsics
    from legmocap.sensor import DepthFrame, SensorInfo

    intr = CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)
    with create_session(path, SensorInfo("test", "0", intr), subject_id="S01") as s:
        for name in trials:
            with s.add_recording(name, kind="trial", fps=30.0) as rec:
                rec.append(DepthFrame(np.full((6, 8), 1000, np.uint16), 0.0, 0))
    return path


def _subject(tmp_path, trials_line=""):
    (tmp_path / "S01").mkdir(exist_ok=True)
    for name in ("scan.ply", "scan.pp"):
        (tmp_path / "S01" / name).write_text("x")
    (tmp_path / "study.toml").write_text(
        '[[subjects]]\nid = "S01"\nsession = "S01/s.h5"\nscan = "S01/scan.ply"\n'
        f'landmarks = "S01/scan.pp"\n{trials_line}'
    )
    return tmp_path / "study.toml"


def test_trials_come_from_the_session_and_must_exist(tmp_path):
    manifest = _subject(tmp_path)
    _tiny_session(tmp_path / "S01" / "s.h5")
    assert [t.name for t in read_manifest(manifest).trials] == ["flex90", "kick"]
    manifest = _subject(tmp_path, 'trials = ["kick", "walk"]\n')
    with pytest.raises(FormatError, match="no trial 'walk'"):
        read_manifest(manifest)


@pytest.mark.parametrize("listed", [False, True])
def test_unreadable_session_becomes_a_failed_trial(tmp_path, listed):
    from legmocap.pipeline.batch import process_trial

    manifest = _subject(tmp_path, 'trials = ["flex90"]\n' if listed else "")
    (tmp_path / "S01" / "s.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # cut short
    (trial,) = read_manifest(manifest).trials
    assert trial.name == ("flex90" if listed else "s.h5")
    assert bool(trial.error) != listed  # unlisted: the error is known before running
    outcome = process_trial(trial, str(tmp_path / "S01" / "scan.ply"), tmp_path / "out")
    assert outcome.status == "failed"
    assert "s.h5" in outcome.error


def test_base_config_is_overridden_by_the_manifest(tmp_path):
    from legmocap.config import config_from_dict

    base = config_from_dict({"track": {"max_iterations": 7, "solver": "complex"}})
    lines = 'trials = ["kick"]\nconfig = { track = { max_iterations = 9 } }\n'
    manifest = _subject(tmp_path, lines)
    (tmp_path / "S01" / "s.h5").write_text("x")
    (trial,) = read_manifest(manifest, check_trials=False, base_config=base).subjects[0].trials
    assert trial.config.track.max_iterations == 9
    assert trial.config.track.solver == "complex"


def test_slurm_cluster_from_the_manifest_resources():
    from legmocap.pipeline.batch import jobqueue_cluster

    cluster, jobs = jobqueue_cluster(
        "slurm",
        {"cores": 2, "memory": "6GB", "walltime": "01:30:00", "queue": "short", "jobs": 3},
    )
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert jobs == 3
    assert "#SBATCH -p short" in script
    assert "#SBATCH -t 01:30:00" in script
    assert "#SBATCH --cpus-per-task=2" in script
    assert "export OMP_NUM_THREADS=1" in script


@pytest.mark.parametrize(
    "kind, resources, words",
    [("lsf", {}, "unknown cluster kind"), ("slurm", {"jobs": 0}, "jobs"),
     ("slurm", {"coress": 2}, "cluster")],
)  # fmt: skip
def test_bad_cluster_settings(kind, resources, words):
    from legmocap.pipeline.batch import jobqueue_cluster

    with pytest.raises(ConfigError, match=words):
        jobqueue_cluster(kind, resources)


def test_batch_init_finds_nested_subjects(tmp_path):
    from legmocap.pipeline.batch_init import write_manifest

    for group in ("A", "B"):
        d = tmp_path / group / "S01"
        d.mkdir(parents=True)
        _tiny_session(d / "session.h5")
        (d / "scan.ply").write_text("x")
        (d / "scan.pp").write_text("x")
    (tmp_path / "C").mkdir()
    _tiny_session(tmp_path / "C" / "only.h5", trials=("walk",))  # no scan: TODO lines
    (tmp_path / "C" / "notes.h5").write_bytes(b"not hdf5")  # ignored
    text = write_manifest(tmp_path).read_text()
    assert "# TODO: scans = []" in text and "# TODO: body_mass_kg" in text
    assert '# trials = ["walk"]' in text
    (tmp_path / "study.toml").write_text(text.split('id = "C"')[0].rsplit("[[subjects]]", 1)[0])
    study = read_manifest(tmp_path / "study.toml")
    assert [s.id for s in study.subjects] == ["A_S01", "B_S01"]
    assert [t.key for t in study.trials] == ["A_S01/flex90", "A_S01/kick", "B_S01/flex90",
                                             "B_S01/kick"]  # fmt: skip
    with pytest.raises(FormatError, match="exists already"):
        write_manifest(tmp_path)


@pytest.mark.parametrize(
    "table, words",
    [('cycle = "whole"\nalign = "xcorr"\noffset_s = 1', None), ("cycles = 1", "cycles"),
     ('align = "best"', "align"), ('cycle = "knee"', "cycle"), ('offset_s = "1"', "offset_s")],
)  # fmt: skip
def test_compare_options(tmp_path, table, words):
    base = _layout(tmp_path)
    (base / "study.toml").write_text(MANIFEST + "[compare]\n" + table + "\n")
    if words is None:
        flex, kick = read_manifest(base / "study.toml", check_trials=False).trials
        assert dict(flex.compare_options) == {"cycle": "whole", "align": "xcorr", "offset_s": 1.0}
    else:
        with pytest.raises(ConfigError, match=words):
            read_manifest(base / "study.toml", check_trials=False)
