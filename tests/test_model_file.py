"""The model file: round trips, provenance, describe, bad files."""

from __future__ import annotations

import dataclasses
import json

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_model_synth import random_pose, synthetic_leg_scan

from legmocap.config import Config
from legmocap.errors import FormatError
from legmocap.formats.model_file import (
    describe,
    read_model,
    read_model_group,
    write_model,
    write_model_group,
)
from legmocap.models.articulated import ArticulatedModel, forward_kinematics
from legmocap.models.build import build_model


@pytest.fixture(scope="module")
def model() -> ArticulatedModel:
    points, normals, _, landmarks = synthetic_leg_scan(
        spacing_m=0.004, T_scan_canonical=random_pose(np.random.default_rng(3))
    )
    m = build_model(points, normals, landmarks, Config().model, subject_id="S07")
    inputs = [{"role": "scan", "path": "/x/scan.ply", "sha256": "ab" * 32}]
    return dataclasses.replace(m, provenance={**m.provenance, "inputs": inputs})


def assert_same_model(a: ArticulatedModel, b: ArticulatedModel) -> None:
    for f in dataclasses.fields(ArticulatedModel):
        if f.name in ("segments", "provenance", "left_thigh"):
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert va == vb, f.name
    assert (a.left_thigh is None) == (b.left_thigh is None)
    extra = () if a.left_thigh is None else ((a.left_thigh, b.left_thigh),)
    for sa, sb in tuple(zip(a.segments, b.segments, strict=True)) + extra:
        assert sa.name == sb.name
        np.testing.assert_array_equal(sa.points_m, sb.points_m)
        np.testing.assert_array_equal(sa.normals, sb.normals)
        np.testing.assert_array_equal(sa.T_scan_segment, sb.T_scan_segment)
        assert list(sa.landmarks_m) == list(sb.landmarks_m)
        for n in sa.landmarks_m:
            np.testing.assert_array_equal(sa.landmarks_m[n], sb.landmarks_m[n])
        assert len(sa.cut_planes) == len(sb.cut_planes)
        for pa, pb in zip(sa.cut_planes, sb.cut_planes, strict=True):
            np.testing.assert_array_equal(pa.normal, pb.normal)
            assert pa.offset_m == pb.offset_m and pa.neighbour == pb.neighbour


def test_round_trip_keeps_everything(model, tmp_path):
    assert model.left_thigh is not None  # the synthetic scan has the left leg
    path = write_model(tmp_path / "m.h5", model, Config())
    back = read_model(path)
    assert_same_model(model, back)
    # a model without the left thigh (a right-leg scan) stays without one
    right_only = dataclasses.replace(model, left_thigh=None)
    back = read_model(write_model(tmp_path / "r.h5", right_only, Config()))
    assert back.left_thigh is None
    assert_same_model(right_only, back)
    prov = back.provenance
    assert prov["inputs"] == model.provenance["inputs"]
    assert prov["legmocap_version"] and prov["created_utc"]
    assert prov["config"]["model"]["voxel_size_m"] == Config().model.voxel_size_m
    with h5py.File(path) as f:
        assert f.attrs["legmocap_kind"] == "model"
        assert int(f.attrs["format_version"]) == 1
        assert json.loads(f.attrs["config_json"])["model"]["hip_plane_margin_m"] == 0.05
    np.testing.assert_array_equal(
        forward_kinematics(back, back.q_scan), forward_kinematics(model, model.q_scan)
    )


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    subject=st.text(st.characters(blacklist_characters="\x00"), max_size=12),
    knee=st.floats(-3, 3, allow_nan=False),
    extra=st.dictionaries(st.text(min_size=1, max_size=5), st.integers(), max_size=3),
)
def test_group_round_trip_for_any_metadata(model, tmp_path_factory, subject, knee, extra):
    m = dataclasses.replace(model, subject_id=subject, knee_ref_rad=knee,
                            provenance={**model.provenance, "extra": extra})  # fmt: skip
    path = tmp_path_factory.mktemp("g") / "embed.h5"
    with h5py.File(path, "w") as f:
        write_model_group(f.create_group("trial_model"), m)
    with h5py.File(path, "r") as f:
        back = read_model_group(f["trial_model"])
    assert_same_model(m, back)
    assert back.provenance["extra"] == extra


def test_describe_names_segments_centres_and_inputs(model, tmp_path):
    path = write_model(tmp_path / "m.h5", model, Config())
    text = describe(path)
    for word in ("legmocap model", "S07", "pelvis", "foot", "RHJC", "RKJC", "knee flexion",
                 "scan.ply", "abababab", "left thigh"):  # fmt: skip
        assert word in text, word
    right_only = write_model(tmp_path / "r.h5", dataclasses.replace(model, left_thigh=None))
    assert "no left thigh" in describe(right_only)


def test_bad_files_give_one_line_errors(model, tmp_path):
    not_h5 = tmp_path / "x.h5"
    not_h5.write_text("hello")
    with pytest.raises(FormatError, match="not an HDF5 file"):
        read_model(not_h5)
    with pytest.raises(FormatError, match="file not found"):
        read_model(tmp_path / "missing.h5")
    other = tmp_path / "session.h5"
    with h5py.File(other, "w") as f:
        f.attrs["legmocap_kind"] = "session"
    with pytest.raises(FormatError, match="session file, not a model"):
        read_model(other)
    path = write_model(tmp_path / "m.h5", model)
    with h5py.File(path, "a") as f:
        del f["model/segments/shank/normals"]
    with pytest.raises(FormatError, match="missing /model/segments/shank/normals"):
        read_model(path)
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(FormatError, match="unknown model format version 99"):
        describe(path)


def test_failed_write_leaves_no_file(model, tmp_path):
    bad = dataclasses.replace(model, q_scan=np.full(11, np.nan))
    with pytest.raises(FormatError, match="q_scan"):
        write_model(tmp_path / "m.h5", bad)
    with pytest.raises(FormatError, match="NUL"):
        write_model(tmp_path / "m.h5", dataclasses.replace(model, subject_id="a\x00b"))
    assert list(tmp_path.iterdir()) == []
