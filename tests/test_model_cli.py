"""``legmocap model build / show`` and the model-build pipeline, on files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image
from test_model_synth import random_pose, synthetic_leg_scan

from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.errors import ModelBuildError
from legmocap.formats.landmarks import write_landmarks_csv, write_pp
from legmocap.formats.model_file import read_model
from legmocap.formats.ply import write_ply
from legmocap.geometry.rotations import transform_points
from legmocap.kinematics.landmarks import joint_centres
from legmocap.pipeline.model_build import build_model_file


def _invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def _one_line_error(result) -> str:
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("legmocap: error: "), result.output
    return lines[0]


@pytest.fixture(scope="module")
def sample_model(shared, tmp_path_factory):
    subject = shared / "data" / "sample" / "subject"
    out = tmp_path_factory.mktemp("sample") / "model.h5"
    result = _invoke("model", "build", str(subject / "scan.ply"), "-l", str(subject / "scan.pp"),
                     "-o", str(out), "--subject-id", "sample")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "RHJC" in result.output
    return out


def test_build_on_the_shared_sample(sample_model, shared):
    model = read_model(sample_model)
    counts = {s.name: len(s.points_m) for s in model.segments}
    # the sample is a 2 mm scan of pelvis and right leg: thousands of points per segment
    assert all(2000 < c < 60000 for c in counts.values()), counts
    assert counts["thigh"] > counts["foot"]
    for seg in model.segments:
        r = seg.T_scan_segment[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    assert model.subject_id == "sample"
    roles = [i["role"] for i in model.provenance["inputs"]]
    assert roles == ["scan", "landmarks"]
    # same landmarks as CSV: same model
    subject = shared / "data" / "sample" / "subject"
    out = sample_model.parent / "csv.h5"
    build_model_file(subject / "scan.ply", subject / "landmarks.csv", out, Config())
    other = read_model(out)
    np.testing.assert_allclose(other.q_scan, model.q_scan, atol=1e-5)


def test_sample_joint_centres_against_the_truth(sample_model, shared):
    with np.load(shared / "data" / "truth" / "sample.npz") as z:
        truth = {k: z[k] for k in z.files}
    model = read_model(sample_model)
    # the sample's first recorded frame is not the scan pose: compare segment lengths
    jc = truth["joint_centres"][0]
    thigh_truth = np.linalg.norm(jc[0] - jc[1])
    shank_truth = np.linalg.norm(jc[1] - jc[2])
    thigh = np.linalg.norm(model.knee_in_thigh_m - model.hip_in_thigh_m)
    shank = np.linalg.norm(model.knee_in_shank_m - model.ankle_in_shank_m)
    assert thigh == pytest.approx(thigh_truth, abs=0.01)
    assert shank == pytest.approx(shank_truth, abs=0.01)


def test_show_writes_a_png(sample_model, tmp_path):
    png = tmp_path / "model.png"
    result = _invoke("model", "show", str(sample_model), "-o", str(png))
    assert result.exit_code == 0, result.output
    with Image.open(png) as img:
        assert img.format == "PNG" and img.size[0] > 600 and img.size[1] > 500


@pytest.fixture(scope="module")
def synthetic_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("synthetic")
    points, normals, _, landmarks = synthetic_leg_scan(spacing_m=0.004)
    write_ply(d / "scan.ply", points, normals)
    write_landmarks_csv(d / "landmarks.csv", landmarks)
    return d, points, normals, landmarks


def test_partial_scans_are_merged_by_landmarks_and_icp(synthetic_files, tmp_path):
    d, points, normals, landmarks = synthetic_files
    rng = np.random.default_rng(11)
    upper = points[:, 1] > 0.05  # pelvis to the ankle
    lower = points[:, 1] < 0.55  # knee to floor
    names_upper = [n for n in landmarks if not n.startswith(("RMT", "RHEE"))]
    names_lower = ["RKNE", "RKNM", "RANK", "RANM", "RMT1", "RMT5", "RHEE"]
    paths = []
    for k, (mask, names) in enumerate(((upper, names_upper), (lower, names_lower))):
        T = random_pose(rng)
        write_ply(tmp_path / f"part{k}.ply", transform_points(T, points[mask]),
                  normals[mask] @ T[:3, :3].T)  # fmt: skip
        write_pp(tmp_path / f"part{k}.pp", {n: transform_points(T, landmarks[n][None])[0]
                                            for n in names})  # fmt: skip
        paths.append((tmp_path / f"part{k}.ply", tmp_path / f"part{k}.pp"))
    out = tmp_path / "merged.h5"
    result = _invoke("model", "build", str(paths[0][0]), str(paths[1][0]), "-l", str(paths[0][1]),
                     "-l", str(paths[1][1]), "-o", str(out))  # fmt: skip
    assert result.exit_code == 0, result.output
    merged = read_model(out)
    single = read_model(build_model_file(d / "scan.ply", d / "landmarks.csv", tmp_path / "s.h5"))
    # same joint geometry, whatever frames the parts were in
    for name in ("hip_in_thigh_m", "knee_in_thigh_m", "knee_in_shank_m", "ankle_in_foot_m"):
        np.testing.assert_allclose(getattr(merged, name), getattr(single, name), atol=1e-3)
    np.testing.assert_allclose(merged.q_scan[6:], single.q_scan[6:], atol=np.radians(0.5))
    for a, b in zip(merged.segments, single.segments, strict=True):
        assert abs(len(a.points_m) - len(b.points_m)) < 0.1 * len(b.points_m)
    assert max(merged.provenance["merge"]["landmark_rms_m"]) < 1e-3


def _write_bad(tmp_path, synthetic_files, what):
    d, points, normals, landmarks = synthetic_files
    scan, lm = d / "scan.ply", tmp_path / "lm.csv"
    if what == "typo":
        lm.write_text("name,x,y,z\nRASY,0,0,0\n")
    elif what == "missing":
        write_landmarks_csv(lm, {k: v for k, v in landmarks.items() if k != "RHEE"})
    elif what == "far":
        write_landmarks_csv(lm, {**landmarks, "RKNE": landmarks["RKNE"] + [0, 0, 0.04]})
    elif what == "knee_above_hip":

        def on_surface(xyz):
            return points[np.argmin(np.linalg.norm(points - xyz, axis=1))]

        raised = {**landmarks, "RKNE": on_surface([-0.07, 1.0, 0.16]),
                  "RKNM": on_surface([0.01, 1.0, 0.03])}  # fmt: skip
        write_landmarks_csv(lm, raised)
    elif what == "not_ply":
        scan = tmp_path / "scan.ply"
        scan.write_text("not a ply\n")
        lm = d / "landmarks.csv"
    elif what == "empty_scan":
        scan = tmp_path / "tiny.ply"
        write_ply(scan, points[:50])
        lm = d / "landmarks.csv"
    elif what == "no_foot":
        scan = tmp_path / "nofoot.ply"
        write_ply(scan, points[points[:, 1] > 0.12])
        lm = tmp_path / "lm.csv"
        write_landmarks_csv(lm, landmarks)
    return scan, lm


@pytest.mark.parametrize(
    ("what", "words"),
    [
        ("typo", ["lm.csv", "RASY"]),
        ("missing", ["lm.csv", "missing", "RHEE"]),
        ("far", ["lm.csv", "RKNE", "mm"]),
        ("knee_above_hip", ["lm.csv", "knee above hip"]),
        ("not_ply", ["scan.ply", "not a PLY"]),
        ("empty_scan", ["tiny.ply", "only 50 points"]),
        ("no_foot", ["lm.csv", "far from the scan surface", "RMT1"]),
    ],
)
def test_bad_inputs_give_one_line_errors_and_no_output(tmp_path, synthetic_files, what, words):
    scan, lm = _write_bad(tmp_path, synthetic_files, what)
    out = tmp_path / "model.h5"
    line = _one_line_error(_invoke("model", "build", str(scan), "-l", str(lm), "-o", str(out)))
    for w in words:
        assert w in line, line
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".model.h5")]


def test_landmark_count_must_match_scans(synthetic_files, tmp_path):
    d, *_ = synthetic_files
    with pytest.raises(ModelBuildError, match="2 scan.*one per scan"):
        build_model_file([d / "scan.ply", d / "scan.ply"], [d / "landmarks.csv"], tmp_path / "m.h5")


def test_real_subprocess_reports_a_bad_landmark_file(tmp_path, synthetic_files):
    scan, lm = _write_bad(tmp_path, synthetic_files, "missing")
    out = tmp_path / "model.h5"
    proc = subprocess.run(
        [str(Path(sys.executable).parent / "legmocap"), "model", "build", str(scan), "-l", str(lm),
         "-o", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing landmark RHEE" in lines[0], proc.stderr
    assert not out.exists()


def test_show_of_a_bad_file(tmp_path):
    bad = tmp_path / "x.h5"
    bad.write_text("no")
    line = _one_line_error(_invoke("model", "show", str(bad), "-o", str(tmp_path / "x.png")))
    assert "not an HDF5 file" in line
    assert not (tmp_path / "x.png").exists()


def test_joint_centres_follow_harrington(synthetic_files, tmp_path):
    d, _, _, landmarks = synthetic_files
    model = read_model(build_model_file(d / "scan.ply", d / "landmarks.csv", tmp_path / "m.h5"))
    jc = joint_centres(landmarks)
    T = model.segment("thigh").T_scan_segment
    np.testing.assert_allclose(T[:3, :3] @ model.hip_in_thigh_m + T[:3, 3], jc["RHJC"], atol=1e-9)
