"""TRC, MOT/STO and angle CSV readers and writers, checked against OpenSim 4.6 itself."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legmocap.errors import ExportError, FormatError
from legmocap.formats.angles_csv import ANGLES_CSV_HEADER, read_angles_csv, write_angles_csv
from legmocap.formats.mot import read_storage, write_mot
from legmocap.formats.trc import TRC_KEYS, read_trc, write_trc

NAMES = ("RASI", "LASI", "RHJC")


@pytest.fixture(scope="module", autouse=True)
def _no_opensim_log():
    """OpenSim would write opensim.log into the current folder."""
    try:
        import opensim
    except ImportError:  # pragma: no cover
        return
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")


def _markers(rng, n=5):
    return rng.normal(0.0, 0.5, (n, len(NAMES), 3))


def test_trc_layout_and_round_trip(tmp_path, rng):
    times = np.arange(5) / 30.0
    xyz = _markers(rng)
    xyz[2, 1] = np.nan  # a missing marker is empty cells
    path = tmp_path / "t.trc"
    write_trc(path, times, NAMES, xyz, frame_numbers=np.arange(5) + 11)
    lines = path.read_text().splitlines()
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", "t.trc"]
    assert tuple(lines[1].split("\t")) == TRC_KEYS
    assert lines[2].split("\t")[4] == "mm"
    assert lines[3].split("\t") == [
        "Frame#",
        "Time",
        "RASI",
        "",
        "",
        "LASI",
        "",
        "",
        "RHJC",
        "",
        "",
    ]
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"]
    assert lines[5] == ""
    data = lines[6:]
    assert all(s.strip() for s in data) and len(data) == 5
    assert all(len(s.split("\t")) == 3 * 3 + 3 and s.endswith("\t") for s in data)
    assert "nan" not in path.read_text().lower()
    back = read_trc(path)
    assert back.marker_names == NAMES
    np.testing.assert_array_equal(back.frame_numbers, np.arange(5) + 11)
    np.testing.assert_allclose(back.times_s, times, atol=1e-6)
    np.testing.assert_allclose(back.positions_m, xyz, atol=1e-8, equal_nan=True)


def test_trc_loads_in_opensim(tmp_path, rng):
    osim = pytest.importorskip("opensim")
    times = np.arange(4) / 30.0
    xyz = _markers(rng, 4)
    xyz[1, 2] = np.nan
    path = tmp_path / "o.trc"
    write_trc(path, times, NAMES, xyz)
    table = osim.TimeSeriesTableVec3(str(path))
    assert table.getNumRows() == 4 and table.getNumColumns() == 3
    assert [table.getColumnLabel(i) for i in range(3)] == list(NAMES)
    v = table.getRowAtIndex(3).getElt(0, 1)
    np.testing.assert_allclose([v[0], v[1], v[2]], xyz[3, 1] * 1000.0, atol=1e-4)
    assert np.isnan(table.getRowAtIndex(1).getElt(0, 2)[0])
    # OpenSim's own writer output (trailing tabs, 'nan') reads back with our reader.
    assert table.getTableMetaDataAsString("Units") == "mm"
    out = tmp_path / "w.trc"
    osim.TRCFileAdapter.write(table, str(out))
    back = read_trc(out)
    np.testing.assert_allclose(back.positions_m, xyz, atol=1e-6, equal_nan=True)


def test_trc_rejects_bad_input(tmp_path, rng):
    with pytest.raises(FormatError, match="positions"):
        write_trc(tmp_path / "a.trc", np.arange(3.0), NAMES, np.zeros((2, 3, 3)))
    with pytest.raises(FormatError, match="white space"):
        write_trc(tmp_path / "a.trc", np.arange(2.0), ("A B",), np.zeros((2, 1, 3)))
    (tmp_path / "b.trc").write_text("hello\n")
    with pytest.raises(FormatError, match="b.trc"):
        read_trc(tmp_path / "b.trc")
    assert not (tmp_path / "a.trc").exists()


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.floats(-2.0, 2.0, allow_nan=False), min_size=3 * len(NAMES), max_size=3 * len(NAMES)
    )
)
def test_trc_round_trip_property(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("trc") / "p.trc"
    xyz = np.array(values).reshape(1, len(NAMES), 3)
    write_trc(path, np.zeros(1), NAMES, xyz, decimals=6)
    np.testing.assert_allclose(read_trc(path).positions_m, xyz, atol=1e-9)


def test_mot_layout_and_opensim_readers(tmp_path, rng):
    labels = ("pelvis_tilt", "pelvis_tx", "hip_flexion_r", "knee_angle_r")
    times = np.arange(6) / 30.0
    values = rng.normal(0, 20, (6, 4))
    path = tmp_path / "m.mot"
    write_mot(path, times, labels, values)
    text = path.read_text()
    head = text.split("endheader")[0].splitlines()
    assert head[:5] == ["Coordinates", "version=1", "nRows=6", "nColumns=5", "inDegrees=yes"]
    assert text.split("endheader\n")[1].splitlines()[0] == "time\t" + "\t".join(labels)
    st_ = read_storage(path)
    assert st_.labels == labels and st_.in_degrees
    np.testing.assert_allclose(st_.values, values, atol=1e-7)
    osim = pytest.importorskip("opensim")
    storage = osim.Storage(str(path))
    assert storage.isInDegrees() and storage.getSize() == 6
    table = osim.TimeSeriesTable(str(path))
    assert table.getNumRows() == 6 and table.getColumnLabel(2) == "hip_flexion_r"
    np.testing.assert_allclose(table.getDependentColumn("knee_angle_r").to_numpy(), values[:, 3],
                               atol=1e-7)  # fmt: skip


def test_read_storage_opensim_sto_v3_radians(tmp_path):
    osim = pytest.importorskip("opensim")
    table = osim.TimeSeriesTable()
    table.setColumnLabels(["hip_flexion_r", "pelvis_ty"])
    for i in range(3):
        row = osim.RowVector(2)
        row[0], row[1] = 0.1 * i, 0.9
        table.appendRow(0.01 * i, row)
    path = tmp_path / "r.sto"
    osim.STOFileAdapter.write(table, str(path))
    st_ = read_storage(path)
    assert not st_.in_degrees and st_.metadata["version"] == "3"
    np.testing.assert_allclose(st_.degrees("hip_flexion_r"), np.degrees([0.0, 0.1, 0.2]))
    np.testing.assert_allclose(st_.degrees("pelvis_ty"), 0.9)


def test_read_storage_reference_ik_file(shared):
    st_ = read_storage(shared / "data/motions/subject01_walk1_ik.mot")
    assert st_.in_degrees and len(st_.times_s) == 211 and st_.labels[0] == "pelvis_tilt"
    assert st_.values.shape == (211, 23) and np.isfinite(st_.values).all()


def test_read_storage_old_mot_is_degrees_and_errors(tmp_path):
    p = tmp_path / "old.mot"
    p.write_text("walk\nnRows=1\nnColumns=2\nendheader\ntime knee_angle_r\n0.0 -30.0\n")
    st_ = read_storage(p)
    assert st_.in_degrees and st_.column("knee_angle_r")[0] == -30.0
    with pytest.raises(FormatError, match="no column"):
        st_.column("nope")
    (tmp_path / "bad.mot").write_text("time\t1\n")
    with pytest.raises(FormatError, match="endheader"):
        read_storage(tmp_path / "bad.mot")
    with pytest.raises(FormatError, match="NaN"):
        write_mot(tmp_path / "n.mot", np.zeros(1), ("a",), np.array([[np.nan]]))


def test_angles_csv_omits_untracked_rows(tmp_path, rng):
    times = np.arange(5) / 30.0
    angles = rng.normal(0, 30, (5, 5))
    angles[1, 3] = np.nan
    path = tmp_path / "a.csv"
    assert write_angles_csv(path, times, angles) == 4
    assert path.read_text().splitlines()[0] == ANGLES_CSV_HEADER
    t, cols = read_angles_csv(path)
    np.testing.assert_allclose(t, times[[0, 2, 3, 4]], atol=1e-6)
    np.testing.assert_allclose(cols["knee_flexion"], angles[[0, 2, 3, 4], 3], atol=1e-6)
    assert "nan" not in path.read_text().lower()


def test_trc_and_angles_csv_score_against_the_shared_truth(shared, tmp_path):
    import json
    import subprocess
    import sys

    with np.load(shared / "data/truth/sample.npz") as z:
        truth = {k: z[k] for k in z.files}
    names = [str(n) for n in truth["names"]] + [str(n) for n in truth["jc_names"]]
    xyz = np.concatenate([truth["landmarks"], truth["joint_centres"]], axis=1)
    keep = np.ones(len(truth["times"]), bool)
    keep[[3, 4, 5]] = False  # frames left out, as untracked frames are
    trc, csv = tmp_path / "s.trc", tmp_path / "s_angles.csv"
    write_trc(trc, truth["times"][keep], names, xyz[keep],
              frame_numbers=np.flatnonzero(keep) + 1)  # fmt: skip
    write_angles_csv(csv, truth["times"][keep], truth["angles"][keep])
    out = subprocess.run(
        [sys.executable, str(shared / "data/score.py"), str(shared / "data/truth/sample.npz"),
         str(trc), "--angles", str(csv)],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    res = json.loads(out.stdout)
    assert res["rmse_mm"] < 1e-3 and res["markers_missing"] == []
    assert res["matched_frames"] == keep.sum()
    assert all(v["rms"] < 1e-4 for v in res["angle_file"].values())


def test_surface_mesh_hull_without_normals(rng):
    from legmocap.formats.osim import surface_mesh

    pts = rng.normal(size=(200, 3))
    v, f = surface_mesh(pts, None)
    assert f.max() < len(v) and len(f) >= 4
    assert np.all(np.isin(v, pts))
    with pytest.raises(ExportError, match="fewer than 4"):
        surface_mesh(pts[:3], None)
