"""Round trips of the exports through real OpenSim 4.6 (no mocks)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from _export_fixtures import make_result, with_lab_frame

from legmocap.formats.angles_csv import read_angles_csv
from legmocap.formats.mot import read_storage
from legmocap.formats.osim import COORDINATES
from legmocap.formats.trc import read_trc
from legmocap.pipeline.export import export

osim = pytest.importorskip("opensim")
UNTRACKED = (10, 11, 12, 59)


@pytest.fixture(scope="module", autouse=True)
def _quiet_opensim():
    osim.Logger.setLevelString("error")
    osim.Logger.removeFileSink()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    result = make_result(n_frames=60, untracked=UNTRACKED)
    summary = export(result, out)
    return out, summary, result


def _vec(v) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


def _storage_rows(model, path):
    storage = osim.Storage(str(path))
    assert storage.isInDegrees()
    model.getSimbodyEngine().convertDegreesToRadians(storage)
    labels = storage.getColumnLabels()
    names = [labels.get(i) for i in range(1, labels.getSize())]
    rows = []
    for r in range(storage.getSize()):
        sv = storage.getStateVector(r)
        rows.append((sv.getTime(), [sv.getData().get(k) for k in range(len(names))]))
    return names, rows


def test_summary_counts_left_out_frames(exported):
    out, summary, _ = exported
    (t,) = summary.trials
    assert (t.n_frames, t.n_exported, t.n_left_out) == (60, 56, 4)
    assert summary.n_left_out == 4
    assert len(read_trc(out / "walk.trc").times_s) == 56
    assert len(read_storage(out / "walk.mot").times_s) == 56
    times, _ = read_angles_csv(out / "walk_angles.csv")
    assert len(times) == 56
    np.testing.assert_array_equal(
        read_trc(out / "walk.trc").frame_numbers,
        [i + 1 for i in range(60) if i not in UNTRACKED],
    )
    assert not list(out.glob(".legmocap-export-*"))  # staging folder is gone


def test_no_nan_in_any_file(exported):
    out, summary, _ = exported
    assert {p.name for p in summary.paths} >= {
        "walk.trc", "walk.mot", "model.osim", "walk_angles.csv", "walk_gait2392.mot",
        "walk_ik_setup.xml", "opensim_workflow.md", "export.json", "walk.c3d",
    }  # fmt: skip
    for p in out.rglob("*"):
        if p.is_file() and p.suffix != ".c3d":
            text = p.read_text(encoding="utf-8")
            assert not re.search(r"(?i)(?<![a-z])(nan|inf)(?![a-z])", text), p.name


def test_mot_reproduces_trc_joint_centres_and_markers(exported):
    out, _, _ = exported
    model = osim.Model(str(out / "model.osim"))
    state = model.initSystem()
    trc = read_trc(out / "walk.trc")
    names, rows = _storage_rows(model, out / "walk.mot")
    assert tuple(names) == COORDINATES
    coords = model.getCoordinateSet()
    joints = {"RHJC": "hip_r", "RKJC": "knee_r", "RAJC": "ankle_r"}
    markers = model.getMarkerSet()
    assert {markers.get(i).getName() for i in range(markers.getSize())} == set(trc.marker_names)
    worst_joint = worst_marker = 0.0
    for i, (t, values) in enumerate(rows):
        assert t == pytest.approx(trc.times_s[i], abs=1e-6)
        for name, v in zip(names, values, strict=True):
            coords.get(name).setValue(state, v, False)
        model.realizePosition(state)
        for m, j in joints.items():
            jc = model.getJointSet().get(j)
            for frame in (jc.getChildFrame(), jc.getParentFrame()):
                p = _vec(frame.getPositionInGround(state))
                worst_joint = max(worst_joint, np.linalg.norm(p - trc.marker(m)[i]))
        for k, m in enumerate(trc.marker_names):
            p = _vec(markers.get(m).getLocationInGround(state))
            worst_marker = max(worst_marker, np.linalg.norm(p - trc.positions_m[i, k]))
    assert worst_joint <= 1e-3 and worst_marker <= 1e-3
    assert worst_marker < 1e-5  # only the TRC's 5 decimals of mm separate them


def test_opensim_ik_on_the_trc_matches_the_mot(exported, monkeypatch):
    out, _, _ = exported
    monkeypatch.chdir(out)  # the setup's paths are relative to the export folder
    tool = osim.InverseKinematicsTool("walk_ik_setup.xml")
    assert tool.get_accuracy() == pytest.approx(1e-7)
    assert tool.run()
    ik = read_storage(out / "walk_ik.mot")
    ref = read_storage(out / "walk.mot")
    assert ik.in_degrees and len(ik.times_s) == len(ref.times_s)
    np.testing.assert_allclose(ik.times_s, ref.times_s, atol=1e-5)
    for name in COORDINATES:
        err = np.abs(ik.column(name) - ref.column(name)).max()
        if name in ("pelvis_tx", "pelvis_ty", "pelvis_tz"):
            assert err <= 1e-3, name
        else:
            assert err <= 0.5, name


def test_gait2392_follows_the_mot_angles(exported, shared):
    out, _, _ = exported
    path = shared / "data/opensim/gait2392_thelen2003muscle.osim"
    if not path.exists():
        pytest.skip("gait2392 model not present")
    model = osim.Model(str(path))
    state = model.initSystem()
    names, rows = _storage_rows(model, out / "walk_gait2392.mot")
    times, angles = read_angles_csv(out / "walk_angles.csv")
    coords = model.getCoordinateSet()
    bodies = model.getBodySet()

    def rot(body):
        r = bodies.get(body).getTransformInGround(state).R()
        return np.array([[r.get(a, b) for b in range(3)] for a in range(3)])

    from legmocap.geometry.rotations import euler_zxy

    for i, (t, values) in enumerate(rows):
        assert t == pytest.approx(times[i], abs=1e-6)
        for name, v in zip(names, values, strict=True):
            coords.get(name).setValue(state, v, False)
        model.realizePosition(state)
        hip = np.degrees(euler_zxy(rot("pelvis").T @ rot("femur_r")))
        np.testing.assert_allclose(
            hip,
            [angles["hip_flexion"][i], angles["hip_adduction"][i],
             angles["hip_internal_rotation"][i]],
            atol=1e-5,
        )  # fmt: skip
        knee_z = np.degrees(euler_zxy(rot("femur_r").T @ rot("tibia_r"))[0])
        assert knee_z == pytest.approx(-angles["knee_flexion"][i], abs=1e-5)
        assert coords.get("knee_angle_r").getValue(state) == pytest.approx(
            -np.radians(angles["knee_flexion"][i]), abs=1e-7
        )
    assert max(angles["knee_flexion"]) > 30  # the knee really flexed, and went negative here


def test_given_lab_frame_is_used(tmp_path):
    from legmocap.geometry.rotations import make_transform, rot_y

    result = make_result(n_frames=8)
    T = make_transform(rot_y(0.3), np.array([0.1, 0.2, 0.3])) @ np.diag([1.0, -1.0, -1.0, 1.0])
    summary = export(with_lab_frame(result, T), tmp_path, only="trc")
    np.testing.assert_allclose(summary.trials[0].T_lab_camera, T)
    assert [p.name for p in summary.paths] == ["export.json", "walk.trc"]


def test_model_structure_masses_meshes_and_signs(exported):
    out, summary, result = exported
    model = osim.Model(str(out / "model.osim"))
    state = model.initSystem()
    coords = model.getCoordinateSet()
    assert [coords.get(i).getName() for i in range(coords.getSize())] == list(COORDINATES)
    joints = model.getJointSet()
    kinds = {joints.get(i).getName(): joints.get(i).getConcreteClassName()
             for i in range(joints.getSize())}  # fmt: skip
    assert kinds == {"ground_pelvis": "CustomJoint", "hip_r": "CustomJoint",
                     "knee_r": "PinJoint", "ankle_r": "PinJoint"}  # fmt: skip
    bodies = model.getBodySet()
    total = sum(bodies.get(i).getMass() for i in range(bodies.getSize()))
    assert total == pytest.approx((0.1117 + 0.1416 + 0.0433 + 0.0137) * 70.0)
    assert summary.body_mass_source == "session"
    for i in range(bodies.getSize()):
        b = bodies.get(i)
        mesh = osim.PolygonalMesh()
        mesh.loadFile(str(out / "Geometry" / f"legmocap_{b.getName()}.obj"))
        assert mesh.getNumFaces() > 100
    # knee_angle_r > 0 is flexion: the ankle moves posterior (-X) of the knee in the femur
    for name in COORDINATES:
        coords.get(name).setValue(state, 0.0, False)
    femur, ankle = bodies.get("femur_r"), joints.get("ankle_r").getChildFrame()

    def ankle_x(knee_rad):
        coords.get("knee_angle_r").setValue(state, knee_rad, False)
        model.realizePosition(state)
        return _vec(ankle.findStationLocationInAnotherFrame(state, osim.Vec3(0), femur))[0]

    assert ankle_x(0.5) < ankle_x(0.0) - 0.1
    coords.get("knee_angle_r").setValue(state, 0.0, False)
    coords.get("ankle_angle_r").setValue(state, 0.3, False)  # dorsiflexion: toes up
    model.realizePosition(state)
    toe = _vec(model.getMarkerSet().get("RMT1").getLocationInGround(state))
    coords.get("ankle_angle_r").setValue(state, 0.0, False)
    model.realizePosition(state)
    assert toe[1] > _vec(model.getMarkerSet().get("RMT1").getLocationInGround(state))[1]


def test_round_trip_with_a_model_built_from_the_sample_scan(shared, tmp_path, monkeypatch):
    """The same checks on a model from the real builder (shared sample subject scan)."""
    from _export_fixtures import Result, make_trial

    from legmocap.formats.model_file import read_model
    from legmocap.geometry.camera import KINECT_V2_DEPTH
    from legmocap.pipeline.model_build import build_model_file

    subject = shared / "data/sample/subject"
    model = read_model(build_model_file([subject / "scan.ply"], [subject / "landmarks.csv"],
                                        tmp_path / "model.h5"))  # fmt: skip
    trial = make_trial(model, "scan", n_frames=30, untracked=(7,))
    up = model.segments[0].T_scan_segment[:3, 1]  # the scan's pelvis Y: up
    floor = np.r_[up, -up @ (model.segments[0].T_scan_segment[:3, 3] - 0.95 * up)]
    result = Result(model=model, intrinsics=KINECT_V2_DEPTH, floor_plane=floor,
                    trials={"scan": trial}, body_mass_kg=80.0)  # fmt: skip
    out = tmp_path / "out"
    export(result, out, only="trc,osim,mot,ik")
    osim_model = osim.Model(str(out / "model.osim"))
    state = osim_model.initSystem()
    trc = read_trc(out / "scan.trc")
    names, rows = _storage_rows(osim_model, out / "scan.mot")
    worst = 0.0
    for i, (_, values) in enumerate(rows):
        for name, v in zip(names, values, strict=True):
            osim_model.getCoordinateSet().get(name).setValue(state, v, False)
        osim_model.realizePosition(state)
        for k, m in enumerate(trc.marker_names):
            p = _vec(osim_model.getMarkerSet().get(m).getLocationInGround(state))
            worst = max(worst, np.linalg.norm(p - trc.positions_m[i, k]))
    assert worst <= 1e-3
    monkeypatch.chdir(out)
    assert osim.InverseKinematicsTool("scan_ik_setup.xml").run()
    ik, ref = read_storage(out / "scan_ik.mot"), read_storage(out / "scan.mot")
    for name in COORDINATES:
        limit = 1e-3 if name in ("pelvis_tx", "pelvis_ty", "pelvis_tz") else 0.5
        err = np.abs(ik.column(name) - ref.column(name)).max()
        assert err <= limit, name
