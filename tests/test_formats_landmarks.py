"""Landmarks: .pp and CSV round trips, the sample files, every validation error."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legmocap.errors import FormatError
from legmocap.formats.landmarks import read_landmarks, write_landmarks_csv, write_pp
from legmocap.kinematics.landmarks import LANDMARKS


def _marks(rng, names=LANDMARKS):
    return {n: rng.normal(size=3) for n in names}


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    optional=st.sets(st.sampled_from(["RPER", "NAVEL"])),
    fmt=st.sampled_from(["pp", "csv"]),
)
def test_round_trip(seed, optional, fmt):
    marks = _marks(np.random.default_rng(seed), LANDMARKS + tuple(sorted(optional)))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"m.{fmt}"
        (write_pp if fmt == "pp" else write_landmarks_csv)(path, marks)
        back = read_landmarks(path)
    assert set(back) == set(marks)
    for n in marks:
        np.testing.assert_array_equal(back[n], marks[n])


def test_sample_files_agree(shared):
    pp = read_landmarks(shared / "data/sample/subject/scan.pp")
    csv = read_landmarks(shared / "data/sample/subject/landmarks.csv")
    assert list(pp) == list(LANDMARKS)
    for n in pp:
        np.testing.assert_allclose(pp[n], csv[n])


def _pp(points: str) -> str:
    return f"<!DOCTYPE PickedPoints>\n<PickedPoints>\n{points}</PickedPoints>\n"


def _pt(name: str, x="0.1", y="0.2", z="0.3", active="1") -> str:
    return f' <point x="{x}" y="{y}" z="{z}" active="{active}" name="{name}"/>\n'


ALL_PP = "".join(_pt(n) for n in LANDMARKS)
ALL_CSV = "name,x,y,z\n" + "".join(f"{n},0.1,0.2,0.3\n" for n in LANDMARKS)


@pytest.mark.parametrize(
    ("suffix", "text", "message"),
    [
        (".pp", _pp(ALL_PP + _pt("RTOE")), "unknown landmark 'RTOE'"),
        (".pp", _pp(ALL_PP + _pt("RASI")), "landmark RASI is given twice"),
        (".pp", _pp(ALL_PP.replace('x="0.1" y="0.2" z="0.3" active="1" name="RKNE"',
                                   'x="abc" y="0.2" z="0.3" active="1" name="RKNE"')),
         "landmark RKNE has a non-numeric"),
        (".pp", _pp(ALL_PP.replace(_pt("RHEE"), "")), "missing landmark RHEE"),
        (".pp", _pp(ALL_PP.replace(_pt("RHEE"), _pt("RHEE", active="0"))), "missing landmark RHEE"),
        (".pp", _pp(ALL_PP.replace(_pt("RMT1"), _pt("RMT1", x="nan"))), "RMT1 has a NaN"),
        (".pp", "<PickedPoints><point", "malformed .pp XML"),
        (".pp", "<Other/>", "expected <PickedPoints>"),
        (".pp", "name,x,y,z\n", "not a MeshLab"),
        (".csv", ALL_CSV + "RASI,1,2,3\n", "landmark RASI is given twice"),
        (".csv", ALL_CSV + "Foo,1,2,3\n", "unknown landmark 'Foo'"),
        (".csv", ALL_CSV.replace("RANK,0.1", "RANK,x"), "landmark RANK has a non-numeric"),
        (".csv", ALL_CSV.replace("LASI,0.1,0.2,0.3\n", ""), "missing landmark LASI"),
        (".csv", ALL_CSV + "RPER,1,2\n", "line 13 has 3 columns"),
        (".csv", "label,a,b,c\nRASI,1,2,3\n", "CSV header must be 'name,x,y,z'"),
        (".csv", "", "empty"),
    ],
)  # fmt: skip
def test_validation_errors(tmp_path, suffix, text, message):
    path = tmp_path / f"marks{suffix}"
    path.write_text(text)
    with pytest.raises(FormatError, match=message) as info:
        read_landmarks(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_optional_landmarks_and_subsets(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text(ALL_CSV + "RPER,1,2,3\nNAVEL,4,5,6\n")
    marks = read_landmarks(path)
    np.testing.assert_array_equal(marks["NAVEL"], [4, 5, 6])
    path.write_text("name,x,y,z\nRASI,1,2,3\n")
    assert list(read_landmarks(path, required=())) == ["RASI"]
    with pytest.raises(FormatError, match="not found"):
        read_landmarks(tmp_path / "none.pp")
    with pytest.raises(FormatError, match="unknown landmark"):
        write_pp(tmp_path / "x.pp", {"FOO": np.zeros(3)})
    assert not (tmp_path / "x.pp").exists()
