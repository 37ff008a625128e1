"""AnyBody exports read back with ezc3d and plain parsers, compared with the TRC."""

from __future__ import annotations

import numpy as np
import pytest
from _export_fixtures import make_result

from legmocap.errors import FormatError
from legmocap.formats.angles_csv import read_angles_csv
from legmocap.formats.anybody import (
    AMMR_RIGHT_LEG,
    ANYMOCAP_PREFIX,
    read_angle_table,
    read_anymocap_angles,
    read_point_file,
    write_point_file,
)
from legmocap.formats.c3d import read_c3d, write_c3d
from legmocap.formats.trc import read_trc
from legmocap.pipeline.export import export

UNTRACKED = (0, 20, 21)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("anybody")
    export(make_result(n_frames=40, untracked=UNTRACKED), out, only="trc,angles,anybody")
    return out


def test_point_files_match_the_trc(exported):
    trc = read_trc(exported / "walk.trc")
    ab = exported / "anybody"
    for k, name in enumerate(trc.marker_names):
        path = ab / f"walk_{name}.txt"
        lines = path.read_text().splitlines()
        assert lines[0] == "t\tx\ty\tz"  # one non-numeric header line, then t x y z
        rows = np.array([[float(v) for v in s.split()] for s in lines[1:]])  # plain parser
        np.testing.assert_allclose(rows[:, 0], trc.times_s, atol=1e-6)
        np.testing.assert_allclose(rows[:, 1:], trc.positions_m[:, k], atol=1e-7)  # metres
        t, p = read_point_file(path)
        np.testing.assert_allclose(p, rows[:, 1:])
    assert {f"walk_{j}.txt" for j in ("RHJC", "RKJC", "RAJC")} <= {p.name for p in ab.iterdir()}


def test_c3d_matches_the_trc(exported):
    import ezc3d

    trc = read_trc(exported / "walk.trc")
    c = ezc3d.c3d(str(exported / "anybody/walk.c3d"))
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == pytest.approx(30.0)
    labels = [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    assert labels == list(trc.marker_names)
    pts = c["data"]["points"]  # (4, M, frames) in mm, frames 2..40 (frame 1 untracked)
    assert pts.shape[2] == 39
    frames = trc.frame_numbers - 2  # index into the C3D
    np.testing.assert_allclose(pts[:3, :, frames].transpose(2, 1, 0) / 1000, trc.positions_m,
                               atol=1e-6)  # fmt: skip
    gaps = [19, 20]  # 0-based trial frames 20, 21; the C3D starts at trial frame 1
    assert np.all(c["data"]["meta_points"]["residuals"][0][:, gaps] < 0)
    data = read_c3d(exported / "anybody/walk.c3d")
    assert data.first_frame == 2 and np.isnan(data.positions_m[gaps]).all()
    raw = (exported / "anybody/walk.c3d").read_bytes()
    floats = np.frombuffer(raw[512 * (len(raw) // 512 - 1) :], np.float32)
    assert np.isfinite(floats).all()  # gaps are 0 with residual -1, not NaN


def test_joint_angle_files_use_ammr_names_and_signs(exported):
    times, deg = read_angles_csv(exported / "walk_angles.csv")
    path = exported / "anybody/walk-euler-right_leg_tlem.txt"
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == "Main.Studies.MarkerTracking.t"
    assert header[1:] == [ANYMOCAP_PREFIX + n for n in AMMR_RIGHT_LEG]
    t, rad = read_anymocap_angles(path)
    np.testing.assert_allclose(t, times, atol=1e-6)
    np.testing.assert_allclose(rad["HipFlexion"], np.radians(deg["hip_flexion"]), atol=1e-7)
    np.testing.assert_allclose(rad["HipAbduction"], -np.radians(deg["hip_adduction"]), atol=1e-7)
    np.testing.assert_allclose(
        rad["HipExternalRotation"], -np.radians(deg["hip_internal_rotation"]), atol=1e-7
    )
    np.testing.assert_allclose(rad["KneeFlexion"], np.radians(deg["knee_flexion"]), atol=1e-7)
    np.testing.assert_allclose(
        rad["AnklePlantarFlexion"], -np.radians(deg["ankle_dorsiflexion"]), atol=1e-7
    )
    t2, table = read_angle_table(exported / "anybody/walk-right_leg_angles_rad.txt")
    for n in AMMR_RIGHT_LEG:
        np.testing.assert_allclose(table[n], rad[n], atol=1e-8)


def test_anyscript_include_wires_every_file(exported):
    ab = exported / "anybody"
    text = (ab / "walk_drivers.any").read_text()
    for p in ab.glob("walk_R*.txt"):
        assert f'FileName = "{p.name}"' in text
    assert 'FileName = "walk-right_leg_angles_rad.txt"' in text
    assert "walk.c3d" in text and "joint-centre" in text
    assert text.count("{") == text.count("}")


def test_point_file_and_c3d_validation(tmp_path):
    with pytest.raises(FormatError, match="positions"):
        write_point_file(tmp_path / "a.txt", np.zeros(3), np.zeros((2, 3)))
    assert write_point_file(tmp_path / "b.txt", np.arange(3.0), np.array(
        [[0, 0, 0], [np.nan, 0, 0], [1, 2, 3]], float)) == 2  # fmt: skip
    with pytest.raises(FormatError, match="rate"):
        write_c3d(tmp_path / "c.c3d", ["A"], np.zeros((2, 1, 3)), 0.0)
    with pytest.raises(FormatError, match="no such"):
        read_c3d(tmp_path / "missing.c3d")
    assert not (tmp_path / "c.c3d").exists() and not (tmp_path / "a.txt").exists()


def test_read_c3d_rejects_garbage(tmp_path):
    (tmp_path / "bad.c3d").write_bytes(b"not a c3d file")
    with pytest.raises(FormatError, match="bad.c3d: not a readable C3D"):
        read_c3d(tmp_path / "bad.c3d")
