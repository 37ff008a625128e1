"""Result file: write-read round trips (hypothesis), validation and one-line errors."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest
from _tracking_fixtures import make_model
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from legmocap.errors import FormatError
from legmocap.formats.result_file import (
    STATUS_CODES,
    Result,
    TrialResult,
    describe,
    read_result,
    write_result,
)
from legmocap.geometry.camera import KINECT_V2_DEPTH

MODEL, _ = make_model(spacing_m=0.02)
NAMES = MODEL.marker_names


def _trial(name: str, n: int, seed: int, nan_frac: float = 0.2) -> TrialResult:
    rng = np.random.default_rng(seed)
    m = len(NAMES)
    status = rng.integers(0, 4, n).astype(np.int8)
    untracked = status >= 2
    q = rng.normal(size=(n, 11))
    q[untracked] = np.nan

    def nanify(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a[untracked] = np.nan
        return a

    return TrialResult(
        name=name,
        times_s=np.sort(rng.uniform(0, 10, n)),
        status=status,
        q=q,
        q_filtered=nanify(rng.normal(size=(n, 11))),
        poses_camera=nanify(rng.normal(size=(n, 4, 4, 4))),
        marker_names=NAMES,
        markers_camera_m=nanify(rng.normal(size=(n, m, 3))),
        angles_rad_raw=nanify(rng.normal(size=(n, 5))),
        angles_rad=nanify(rng.normal(size=(n, 5))),
        rmse_m=rng.uniform(0, 0.02, n),
        inlier_ratio=rng.uniform(0, 1, n),
        iterations=rng.integers(0, 30, n).astype(np.int32),
        converged=rng.random(n) > 0.5,
        segment_rmse_m=rng.uniform(0, 0.02, (n, 4)),
        T_lab_camera=np.eye(4) + 0.1 * np.diag(rng.normal(size=4)),
        segment_inliers=rng.integers(0, 900, (n, 4)).astype(np.int32),
        segment_coverage=nanify(rng.uniform(0, 1, (n, 4))),
        segment_observed=(rng.random((n, 4)) > 0.2) & ~untracked[:, None],
    )


def _result(trials: dict, mass: float | None = 72.5) -> Result:
    return Result(
        model=MODEL,
        intrinsics=KINECT_V2_DEPTH,
        floor_plane=np.array([0.0, -0.98, -0.2, 0.9]),
        trials=trials,
        config={"track": {"solver": "lm"}},
        provenance={"session_sha256": "ab" * 32, "legmocap_version": "0.1.0"},
        subject_id="S01",
        body_mass_kg=mass,
    )


def _same(a: TrialResult, b: TrialResult) -> None:
    for f in dataclasses.fields(TrialResult):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.shape == np.asarray(y).shape, f.name
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        else:
            assert x == y, f.name


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    lengths=st.lists(st.integers(0, 25), min_size=0, max_size=3),
    seed=st.integers(0, 2**16),
    mass=st.one_of(st.none(), st.floats(20, 200)),
)
def test_round_trip(tmp_path, lengths: list[int], seed: int, mass: float | None) -> None:
    trials = {f"trial_{i}": _trial(f"trial_{i}", n, seed + i) for i, n in enumerate(lengths)}
    path = tmp_path / f"r{seed}.h5"
    write_result(path, _result(trials, mass))
    back = read_result(path)
    assert list(back.trials) == list(trials)
    for name in trials:
        _same(trials[name], back.trials[name])
    assert back.body_mass_kg == mass and back.subject_id == "S01"
    assert back.intrinsics == KINECT_V2_DEPTH
    assert np.array_equal(back.floor_plane, [0.0, -0.98, -0.2, 0.9])
    assert back.config == {"track": {"solver": "lm"}}
    assert back.provenance["session_sha256"] == "ab" * 32
    assert back.model.marker_names == NAMES
    for a, b in zip(back.model.segments, MODEL.segments, strict=True):
        assert np.allclose(a.points_m, b.points_m)
    with h5py.File(path, "r") as f:
        assert f.attrs["legmocap_kind"] == "result"
        for name, t in trials.items():
            assert np.allclose(
                f["trials"][name]["markers_lab_m"][()], t.markers_lab_m, equal_nan=True
            )


def test_per_segment_statistics_are_optional(tmp_path) -> None:
    """A trial without per-segment inliers and coverage is written with their fill values;
    a file written before they existed reads them as None."""
    t = dataclasses.replace(_trial("a", 12, 4), segment_inliers=None, segment_coverage=None,
                            segment_observed=None)  # fmt: skip
    path = write_result(tmp_path / "r.h5", _result({"a": t}))
    back = read_result(path).trials["a"]
    assert np.all(back.segment_inliers == 0) and back.segment_inliers.shape == (12, 4)
    assert np.all(np.isnan(back.segment_coverage))
    assert back.segment_observed.all() and np.array_equal(back.measured, back.tracked)
    with h5py.File(path, "r+") as f:
        del f["trials/a/segment_inliers"], f["trials/a/segment_coverage"]
        del f["trials/a/segment_observed"]
    old = read_result(path).trials["a"]
    assert old.segment_inliers is None and old.segment_coverage is None
    assert old.segment_observed is None and np.array_equal(old.measured, old.tracked)
    bad = dataclasses.replace(t, segment_coverage=np.zeros((11, 4)))
    with pytest.raises(FormatError, match="segment_coverage has shape"):
        write_result(tmp_path / "bad.h5", _result({"a": bad}))


def test_tracked_and_counts() -> None:
    t = _trial("a", 40, 1)
    assert np.array_equal(t.tracked, t.status <= 1)
    c = t.status_counts()
    assert sum(c.values()) == 40 and set(c) == set(STATUS_CODES)


def test_describe(tmp_path) -> None:
    path = write_result(tmp_path / "r.h5", _result({"walk": _trial("walk", 30, 2)}))
    text = describe(path)
    assert "legmocap result" in text and "trial walk: 30 frames" in text
    assert "camera 0.900 m above" in text
    assert "model fit (median RMS residual where seen, mm): pelvis " in text


def test_invalid_results_are_not_written(tmp_path) -> None:
    bad = dataclasses.replace(_trial("a", 10, 3), q=np.zeros((9, 11)))
    with pytest.raises(FormatError, match="q has shape"):
        write_result(tmp_path / "bad.h5", _result({"a": bad}))
    bad = dataclasses.replace(_trial("a", 10, 3), status=np.full(10, 7, np.int8))
    with pytest.raises(FormatError, match="unknown status"):
        write_result(tmp_path / "bad.h5", _result({"a": bad}))
    assert list(tmp_path.iterdir()) == []


def test_read_errors_name_the_file(tmp_path) -> None:
    with pytest.raises(FormatError, match="file not found"):
        read_result(tmp_path / "none.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(FormatError, match="not an HDF5 file"):
        read_result(tmp_path / "text.h5")
    with h5py.File(tmp_path / "model.h5", "w") as f:
        f.attrs["legmocap_kind"] = "model"
    with pytest.raises(FormatError, match="model file, not a result"):
        read_result(tmp_path / "model.h5")
    path = write_result(tmp_path / "r.h5", _result({"a": _trial("a", 5, 4)}))
    with h5py.File(path, "a") as f:
        del f["trials/a/rmse_m"]
    with pytest.raises(FormatError, match="missing dataset /trials/a/rmse_m"):
        read_result(path)
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(FormatError, match="unknown result format version 99"):
        read_result(path)
