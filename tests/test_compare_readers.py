"""legmocap.analysis.references: every reference reader on real-format files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from legmocap.analysis.references import (
    ReferenceMapping,
    angles_from_markers,
    read_mapping,
    read_reference,
)
from legmocap.errors import AnalysisError, FormatError
from legmocap.geometry.rotations import rot_zxy
from legmocap.kinematics.landmarks import ANGLES, LANDMARKS, harrington_rhjc

opensim = pytest.importorskip("opensim")
opensim.Logger.removeFileSink()  # no opensim.log in the working folder

RATE_HZ = 50.0


def known_angles(n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) and angles (n, 5) in degrees: a knee bend with some hip motion."""
    t = np.arange(n) / RATE_HZ
    x = np.sin(np.pi * np.arange(n) / (n - 1))
    ang = np.column_stack([30 * x + 5, 4 * x - 2, 6 * x - 3, 70 * x + 3, 15 * x - 5])
    return t, ang


def markers_for(angles_deg: np.ndarray, R_lab: np.ndarray | None = None) -> dict:
    """Landmarks (T, 3) in metres whose landmark-based angles are exactly ``angles_deg``."""
    a = np.radians(angles_deg)
    n = len(a)
    R_lab = np.eye(3) if R_lab is None else R_lab
    origin = np.array([0.3, 0.95, -0.1])

    def put(R, o, local):
        return o + np.einsum("tij,j->ti", R, np.asarray(local, float))

    Rp = np.broadcast_to(R_lab, (n, 3, 3))
    o = np.broadcast_to(origin, (n, 3))
    m = {
        "RASI": put(Rp, o, [0, 0, 0.12]),
        "LASI": put(Rp, o, [0, 0, -0.12]),
        "RPSI": put(Rp, o, [-0.16, 0, 0.045]),
        "LPSI": put(Rp, o, [-0.16, 0, -0.045]),
    }
    hjc = harrington_rhjc(m)
    Rt = Rp @ rot_zxy(a[:, 0], a[:, 1], a[:, 2])
    kjc = put(Rt, hjc, [0, -0.42, 0])
    m["RKNE"], m["RKNM"] = put(Rt, kjc, [0, 0, 0.05]), put(Rt, kjc, [0, 0, -0.05])
    zero = np.zeros(n)
    Rs = Rt @ rot_zxy(-a[:, 3], zero, zero)
    ajc = put(Rs, kjc, [0, -0.40, 0])
    m["RANK"], m["RANM"] = put(Rs, ajc, [0, 0, 0.035]), put(Rs, ajc, [0, 0, -0.035])
    Rf = Rs @ rot_zxy(a[:, 4], zero, zero)
    m["RHEE"] = put(Rf, ajc, [-0.05, -0.05, 0])
    m["RMT1"] = put(Rf, ajc, [0.15, -0.05, -0.04])
    m["RMT5"] = put(Rf, ajc, [0.15, -0.05, 0.04])
    m["RHJC"], m["RKJC"], m["RAJC"] = hjc, kjc, ajc
    return m


def write_trc_opensim(path: Path, times: np.ndarray, markers: dict, units: str = "mm") -> None:
    """A TRC written by OpenSim's own TRCFileAdapter."""
    k = 1000.0 if units == "mm" else 1.0
    table = opensim.TimeSeriesTableVec3()
    names = list(markers)
    table.setColumnLabels(names)
    for i, t in enumerate(times):
        row = opensim.RowVectorVec3(
            [opensim.Vec3(*(k * markers[n][i])) for n in names]  # type: ignore[misc]
        )
        table.appendRow(float(t), row)
    table.addTableMetaDataString("DataRate", str(RATE_HZ))
    table.addTableMetaDataString("Units", units)
    opensim.TRCFileAdapter.write(table, str(path))


def write_sto_opensim(path: Path, times: np.ndarray, columns: dict, degrees: bool = True) -> None:
    """A .sto/.mot written by OpenSim's own STOFileAdapter (version 3)."""
    table = opensim.TimeSeriesTable()
    table.setColumnLabels(list(columns))
    for i, t in enumerate(times):
        table.appendRow(float(t), opensim.RowVector([float(v[i]) for v in columns.values()]))
    table.addTableMetaDataString("inDegrees", "yes" if degrees else "no")
    opensim.STOFileAdapter.write(table, str(path))


def _check(ref, angles_deg: np.ndarray, names=ANGLES, atol: float = 1e-6) -> None:
    for i, name in enumerate(ANGLES):
        if name in names:
            np.testing.assert_allclose(ref.angles_deg[name], angles_deg[:, i], atol=atol)


def test_marker_angles_recover_known_angles() -> None:
    t, ang = known_angles()
    R = rot_zxy(np.radians(25.0), np.radians(-10.0), np.radians(70.0))
    m = markers_for(ang, R)
    names = tuple(m)
    pos = np.stack([m[n] for n in names], axis=1)
    out, given = angles_from_markers(names, pos)
    assert given == ("RHJC", "RKJC", "RAJC")
    for i, name in enumerate(ANGLES):
        np.testing.assert_allclose(out[name], ang[:, i], atol=1e-9)
    # without the joint centres they are derived (Harrington) and agree as well
    only = tuple(n for n in names if n in LANDMARKS)
    out2, given2 = angles_from_markers(only, np.stack([m[n] for n in only], axis=1))
    assert given2 == ()
    np.testing.assert_allclose(out2["knee_flexion"], ang[:, 3], atol=1e-9)


def test_trc_written_by_opensim(tmp_path: Path) -> None:
    t, ang = known_angles()
    path = tmp_path / "ref.trc"
    write_trc_opensim(path, t, markers_for(ang), units="mm")
    ref = read_reference(path)
    assert ref.kind == "markers:trc"
    np.testing.assert_allclose(ref.times_s, t, atol=1e-9)
    _check(ref, ang, atol=1e-3)


def test_trc_with_lab_names_and_a_mapping_file(tmp_path: Path) -> None:
    t, ang = known_angles(20)
    m = markers_for(ang)
    lab = {"R.ASIS": m["RASI"], "L.ASIS": m["LASI"], "R.PSIS": m["RPSI"], "L.PSIS": m["LPSI"]}
    lab.update({k: v for k, v in m.items() if k in LANDMARKS and not k.endswith("SI")})
    lab["R.Knee.Med"] = lab.pop("RKNM")
    path = tmp_path / "lab.trc"
    write_trc_opensim(path, t, lab, units="m")
    with pytest.raises(AnalysisError, match="markers RASI, LASI, RPSI, LPSI, RKNM not found"):
        read_reference(path)
    toml = tmp_path / "map.toml"
    toml.write_text(
        '[markers]\nRASI = "R.ASIS"\nLASI = "L.ASIS"\nRPSI = "R.PSIS"\nLPSI = "L.PSIS"\n'
        'RKNM = "R.Knee.Med"\n'
    )
    _check(read_reference(path, toml), ang, atol=1e-4)
    csvmap = tmp_path / "map.csv"
    csvmap.write_text(
        "reference,legmocap\nR.ASIS,RASI\nL.ASIS,LASI\nR.PSIS,RPSI\nL.PSIS,LPSI\nR.Knee.Med,RKNM\n"
    )
    _check(read_reference(path, csvmap), ang, atol=1e-4)


def test_mot_written_by_opensim_gait2392_and_rajagopal(tmp_path: Path) -> None:
    t, ang = known_angles()
    base = {
        "pelvis_tilt": 0 * t,
        "pelvis_tx": 0.5 + 0 * t,
        "hip_flexion_r": ang[:, 0],
        "hip_adduction_r": ang[:, 1],
        "hip_rotation_r": ang[:, 2],
        "ankle_angle_r": ang[:, 4],
    }
    gait = tmp_path / "gait2392.mot"
    write_sto_opensim(gait, t, {**base, "knee_angle_r": -ang[:, 3]})
    ref = read_reference(gait)
    assert ref.kind == "opensim:gait2392"
    assert "-knee_angle_r" in ref.description
    _check(ref, ang)
    # Rajagopal: knee flexion positive (recognised by knee_angle_r_beta), radians in a .sto
    raj = tmp_path / "rajagopal.sto"
    cols = {k: np.radians(v) if k != "pelvis_tx" else v for k, v in base.items()}
    cols["knee_angle_r"] = np.radians(ang[:, 3])
    cols["knee_angle_r_beta"] = np.radians(ang[:, 3])
    write_sto_opensim(raj, t, cols, degrees=False)
    ref = read_reference(raj)
    assert ref.kind == "opensim:rajagopal"
    _check(ref, ang)
    # the model can be forced by a mapping file, and columns renamed
    forced = tmp_path / "forced.toml"
    forced.write_text('[opensim]\nmodel = "gait2392"\n[angles]\nhip_flexion = "-pelvis_tilt"\n')
    ref = read_reference(raj, forced)
    np.testing.assert_allclose(ref.angles_deg["knee_flexion"], -ang[:, 3], atol=1e-6)
    np.testing.assert_allclose(ref.angles_deg["hip_flexion"], 0 * t, atol=1e-12)


def test_state_paths_in_sto(tmp_path: Path) -> None:
    t, ang = known_angles(10)
    path = tmp_path / "states.sto"
    cols = {
        "/jointset/hip_r/hip_flexion_r/value": np.radians(ang[:, 0]),
        "/jointset/hip_r/hip_flexion_r/speed": 0 * t,
        "/jointset/walker_knee_r/knee_angle_r/value": np.radians(ang[:, 3]),
    }
    write_sto_opensim(path, t, cols, degrees=False)
    ref = read_reference(path)
    assert set(ref.angles_deg) == {"hip_flexion", "knee_flexion"}
    _check(ref, ang, names=("hip_flexion", "knee_flexion"))


def test_real_gait2392_ik_motion(shared: Path) -> None:
    ref = read_reference(shared / "data/motions/subject01_walk1_ik.mot")
    assert ref.kind == "opensim:gait2392"
    assert set(ref.angles_deg) == set(ANGLES)
    knee = ref.angles_deg["knee_flexion"]
    assert knee.max() > 50 and knee.min() > -15  # walking: flexion positive


def test_legmocap_angle_csv(tmp_path: Path) -> None:
    from legmocap.formats.angles_csv import write_angles_csv

    t, ang = known_angles()
    path = tmp_path / "trial_angles.csv"
    write_angles_csv(path, t, ang)
    ref = read_reference(path)
    assert ref.kind == "angles-csv"
    _check(ref, ang)


def test_anymocap_csv(tmp_path: Path) -> None:
    t, ang = known_angles()
    pre = "Main.Studies.MarkerTracking.JointAngleOutputs.OutputFile_RightLeg."
    dofs = ["HipFlexion", "HipAbduction", "HipExternalRotation", "KneeFlexion",
            "AnklePlantarFlexion", "SubTalarEversion"]  # fmt: skip
    head = "Main.Studies.MarkerTracking.t," + ",".join(pre + d for d in dofs)
    rad = np.radians(ang)
    vals = np.column_stack(
        [rad[:, 0], -rad[:, 1], -rad[:, 2], rad[:, 3], -rad[:, 4], np.zeros(len(t))]
    )
    lines = [head] + [
        ",".join(f"{x: .15e}" for x in [ti, *row]) for ti, row in zip(t, vals, strict=True)
    ]
    path = tmp_path / "trial-euler-right_leg_tlem.txt"
    path.write_text("\n".join(lines) + "\n")
    ref = read_reference(path)
    assert ref.kind == "anybody"
    _check(ref, ang, atol=1e-9)


def test_c3d_written_by_ezc3d(tmp_path: Path) -> None:
    ezc3d = pytest.importorskip("ezc3d")
    t, ang = known_angles()
    m = markers_for(ang)
    names = list(m)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [RATE_HZ]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = names
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(names), len(t)))
    pts[:3] = 1000.0 * np.stack([m[n] for n in names], axis=1).transpose(2, 1, 0)
    c3d["data"]["points"] = pts
    path = tmp_path / "ref.c3d"
    c3d.write(str(path))
    ref = read_reference(path)
    assert ref.kind == "markers:c3d"
    np.testing.assert_allclose(ref.times_s, t, atol=1e-6)
    _check(ref, ang, atol=0.01)  # float32 storage


def test_bad_references(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="reference file not found"):
        read_reference(tmp_path / "nope.mot")
    odd = tmp_path / "ref.xyz"
    odd.write_text("1 2 3\n")
    with pytest.raises(FormatError, match="unknown reference type .xyz"):
        read_reference(odd)
    t, ang = known_angles(5)
    mot = tmp_path / "pelvis.mot"
    write_sto_opensim(mot, t, {"pelvis_tilt": t, "pelvis_list": t})
    with pytest.raises(AnalysisError, match="no right-leg coordinate found"):
        read_reference(mot)
    csv = tmp_path / "other.csv"
    csv.write_text("time_s,foo\n0,1\n1,2\n")
    with pytest.raises(AnalysisError, match="no angle column"):
        read_reference(csv)


def test_bad_mapping_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[markers]\nKNEE = "x"\n')
    with pytest.raises(FormatError, match="'KNEE' is neither a legmocap landmark"):
        read_mapping(bad)
    bad.write_text('[opensim]\nmodel = "hill"\n')
    with pytest.raises(FormatError, match="unknown OpenSim model 'hill'"):
        read_mapping(bad)
    bad.write_text('[whatever]\na = "b"\n')
    with pytest.raises(FormatError, match=r"unknown table \[whatever\]"):
        read_mapping(bad)
    m = read_mapping_text(tmp_path, "legmocap,reference\nknee_flexion,-kneeangle\nRKNE,LFE\n")
    assert m.angles == {"knee_flexion": ("kneeangle", -1.0)}
    assert m.markers == {"LFE": "RKNE"}
    assert isinstance(m, ReferenceMapping)


def read_mapping_text(tmp_path: Path, text: str) -> ReferenceMapping:
    p = tmp_path / "m.csv"
    p.write_text(text)
    return read_mapping(p)


def test_anymocap_export_round_trip(tmp_path: Path) -> None:
    """legmocap's own AnyBody export reads back as the same angles (the sign maps agree)."""
    from legmocap.formats.anybody import ammr_right_leg_angles, write_anymocap_angles

    t, ang = known_angles()
    path = tmp_path / "trial-euler-right_leg_tlem.txt"
    write_anymocap_angles(path, t, ammr_right_leg_angles(np.radians(ang), np.zeros(len(t))))
    _check(read_reference(path), ang, atol=1e-9)


def test_legmocap_mot_exports_name_their_model(tmp_path: Path) -> None:
    from legmocap.formats.mot import write_mot

    t, ang = known_angles(10)
    labels = ["hip_flexion_r", "knee_angle_r"]
    # a knee that barely moves and hyperextends: the sign alone would guess wrong
    vals = np.column_stack([ang[:, 0], -2.0 + 0 * t])
    p = tmp_path / "still.mot"
    write_mot(p, t, labels, vals, name="still (legmocap, model.osim coordinates)")
    ref = read_reference(p)
    assert ref.kind == "opensim:legmocap"
    np.testing.assert_allclose(ref.angles_deg["knee_flexion"], -2.0)
    write_mot(p, t, labels, -vals, name="still (legmocap, gait2392 coordinates)")
    assert read_reference(p).kind == "opensim:gait2392"


def test_simulation_truth_npz(tmp_path: Path, shared: Path) -> None:
    ref = read_reference(shared / "data/truth/sample.npz")
    assert ref.kind == "truth" and set(ref.angles_deg) == set(ANGLES)
    assert ref.angles_deg["knee_flexion"].max() > 45
    bad = tmp_path / "x.npz"
    np.savez(bad, times=np.arange(3.0))
    with pytest.raises(AnalysisError, match="not a legmocap truth file"):
        read_reference(bad)
