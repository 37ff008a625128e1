"""``legmocap import`` and ``legmocap info``: the sample recording, every input format,
malformed inputs (one-line error, exit code 1, no output file), appending to a session."""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.formats.landmarks import write_landmarks_csv
from legmocap.formats.ply import write_ply
from legmocap.formats.recording_folder import intrinsics_to_json, write_recording_folder
from legmocap.formats.session import create_session, open_session
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.sensor import SensorInfo

K = CameraIntrinsics(20, 10, 15.0, 16.0, 9.5, 4.5, (0.09, -0.27, 0.0, 0.0, 0.09), 1000.0)


def _folder(path: Path, n: int = 4, fps: float = 30.0, seed: int = 0) -> Path:
    frames = np.random.default_rng(seed).integers(0, 4000, (n, 10, 20), dtype=np.uint16)
    return write_recording_folder(path, K, 50.0 + np.arange(n) / fps, frames)


def _run(*args: str):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_import_sample_and_info(shared, tmp_path):
    sample = shared / "data/sample/flex90"
    out = tmp_path / "session.h5"
    result = _run("-q", "import", sample, "--background", sample / "background", "-o", out,
                  "--subject", "S07", "--body-mass", "71.5")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "trial flex90: 90 frames at 15 Hz" in result.output
    with open_session(out) as s:
        trial = s.trials["flex90"]
        assert trial.n_frames == 90 and trial.fps == 15.0 and trial.times_s[0] == 0.0
        assert s.background.n_frames == 15 and s.subject_id == "S07" and s.body_mass_kg == 71.5
        assert s.intrinsics.fx == 365.5 and s.intrinsics.distortion[1] == -0.27
        from PIL import Image

        png = np.asarray(Image.open(sample / "depth/000042.png"))
        np.testing.assert_array_equal(trial.depth(42), png)
    # a real subprocess
    proc = subprocess.run(
        [sys.executable, "-m", "legmocap", "info", str(out)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert "flex90: 90 frames, 15 Hz, 5.93 s" in text
    assert "background: 15 frames, 15 Hz" in text
    assert "fx 365.500 fy 365.500 cx 256.500 cy 207.500" in text
    assert "k1 0.09 k2 -0.27" in text and "depth scale 1000" in text
    assert "subject: S07; body mass: 71.5 kg" in text


def test_info_on_every_kind(shared, tmp_path):
    sub = shared / "data/sample/subject"
    result = _run("info", sub / "scan.ply", sub / "scan.pp", sub / "landmarks.csv",
                  shared / "data/sample/flex90")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "120393 points, with normals" in result.output
    assert result.output.count("11 landmarks") == 2 and "90 frames, 15.00 Hz" in result.output
    write_ply(tmp_path / "m.ply", np.eye(3), triangles=[[0, 1, 2]], binary=False)
    write_landmarks_csv(tmp_path / "l.csv", {"RASI": np.zeros(3)})
    result = _run("info", tmp_path / "m.ply", tmp_path / "l.csv")
    assert "ascii, mesh, 1 triangles" in result.output and "missing required: LASI" in result.output


def test_info_dispatches_on_kind(tmp_path):
    import h5py

    for kind in ("model", "result"):
        with h5py.File(tmp_path / f"{kind}.h5", "w") as f:
            f.attrs["legmocap_kind"] = kind
        result = _run("info", tmp_path / f"{kind}.h5")
        if importlib.util.find_spec(f"legmocap.formats.{kind}_file") is None:
            assert result.exit_code == 0 and "not supported yet" in result.output
        else:  # the owner's describe() judges this empty file
            assert result.exit_code in (0, 1) and result.output.strip()
    with h5py.File(tmp_path / "other.h5", "w"):
        pass
    result = _run("info", tmp_path / "other.h5")
    assert result.exit_code == 1 and "not a legmocap file" in result.output
    (tmp_path / "x.txt").write_text("hi")
    result = _run("info", tmp_path / "x.txt")
    assert result.exit_code == 1 and "unknown file type" in result.output


def test_import_mat_and_append_trials(tmp_path):
    out = tmp_path / "s.h5"
    _folder(tmp_path / "bg")
    _folder(tmp_path / "walk", n=5, seed=1)
    assert (
        _run("import", tmp_path / "walk", "--background", tmp_path / "bg", "-o", out).exit_code == 0
    )
    with open_session(out) as s:
        walk = s.trials["walk"].read_depth()
    before = _sha(out)
    # adding a .mat trial with the same intrinsics
    d = np.random.default_rng(3).integers(0, 4000, (10, 20, 6), dtype=np.uint16)
    intr = {"fx": 15.0, "fy": 16.0, "cx": 9.5, "cy": 4.5, "width": 20, "height": 10,
            "distortion": np.array(K.distortion)}  # fmt: skip
    scipy.io.savemat(tmp_path / "kick.mat", {"depth": d, "intrinsics": intr, "fps": 15.0})
    result = _run("import", tmp_path / "kick.mat", "-o", out, "--trial", "kick_1")
    assert result.exit_code == 0, result.output
    assert "added to" in result.output
    # the same name again: error, file untouched
    result = _run("import", tmp_path / "kick.mat", "-o", out, "--trial", "kick_1")
    assert result.exit_code == 1 and "recording 'kick_1' exists already" in result.output
    with open_session(out) as s:
        assert list(s.recordings) == ["background", "kick_1", "walk"]
        np.testing.assert_array_equal(s.trials["walk"].read_depth(), walk)
        assert s.trials["walk"].verify()
        np.testing.assert_array_equal(s.trials["kick_1"].read_depth(), np.moveaxis(d, -1, 0))
        assert s.trials["kick_1"].fps == 15.0
    assert before != _sha(out)


def test_failed_append_keeps_existing_recordings(tmp_path):
    out = tmp_path / "s.h5"
    _folder(tmp_path / "walk")
    assert _run("import", tmp_path / "walk", "-o", out).exit_code == 0
    late = _folder(tmp_path / "late", n=6)
    (late / "depth/000004.png").write_bytes(b"not a png")
    result = _run("import", late, "-o", out)
    assert result.exit_code == 1 and "000004.png: not an image file" in result.output
    with open_session(out) as s:
        assert list(s.recordings) == ["walk"] and s.trials["walk"].verify()
    other = tmp_path / "other"
    write_recording_folder(other, CameraIntrinsics(20, 10, 1.0, 1.0, 1.0, 1.0), [0.0],
                           [np.zeros((10, 20), np.uint16)])  # fmt: skip
    before = _sha(out)
    result = _run("import", other, "-o", out)
    assert result.exit_code == 1 and "intrinsics differ" in result.output
    result = _run("import", tmp_path / "walk", "-o", out, "--trial", "w2", "--subject", "X")
    assert result.exit_code == 1 and "cannot change" in result.output
    assert _sha(out) == before


def _bad_inputs(tmp: Path) -> dict[str, tuple[Path, str]]:
    cases = {}
    f = _folder(tmp / "no_index")
    (f / "depth.txt").unlink()
    cases["no index"] = (f, "depth.txt: file not found")
    f = _folder(tmp / "bad_json")
    (f / "intrinsics.json").write_text("[1, 2")
    cases["bad json"] = (f, "intrinsics.json: not valid JSON")
    f = _folder(tmp / "missing_png")
    (f / "depth/000002.png").unlink()
    cases["missing png"] = (f, "names a missing image depth/000002.png")
    f = _folder(tmp / "late_corrupt", n=5)
    (f / "depth/000003.png").write_bytes(b"junk")
    cases["late corrupt png"] = (f, "000003.png: not an image file")
    f = _folder(tmp / "wrong_size")
    (f / "intrinsics.json").write_text(intrinsics_to_json(CameraIntrinsics(21, 10, 1, 1, 1, 1)))
    cases["wrong size"] = (f, "000000.png: depth image is 20x10, intrinsics say 21x10")
    f = _folder(tmp / "times")
    (f / "depth.txt").write_text("2 depth/000000.png\n1 depth/000001.png\n")
    cases["timestamps"] = (f, "line 2 timestamp 1.0 is not after")
    (tmp / "garbage.mat").write_bytes(b"\x01\x02\x03" * 100)
    cases["garbage mat"] = (tmp / "garbage.mat", "garbage.mat: not a readable MATLAB")
    scipy.io.savemat(tmp / "empty.mat", {"x": np.zeros(3)})
    cases["no frames mat"] = (tmp / "empty.mat", "empty.mat: no depth or point-cloud frames")
    cases["missing"] = (tmp / "nothing", "nothing: not found")
    (tmp / "notes.txt").write_text("x")
    cases["not a recording"] = (tmp / "notes.txt", "notes.txt: not a depth recording")
    return cases


def test_malformed_inputs_one_line_exit_1_no_output(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    outdir = tmp_path / "out"
    outdir.mkdir()
    for label, (path, message) in _bad_inputs(inputs).items():
        out = outdir / "s.h5"
        result = _run("import", path, "-o", out)
        assert result.exit_code == 1, label
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("legmocap: error: "), (label, lines)
        assert message in lines[0] and str(path) in lines[0], (label, lines[0])
        assert not list(outdir.iterdir()), label
    # a bad background fails the same way
    good = _folder(inputs / "good")
    result = _run("import", good, "--background", inputs / "bad_json", "-o", outdir / "s.h5")
    assert result.exit_code == 1 and "bad_json/intrinsics.json" in result.output
    assert not list(outdir.iterdir())


def test_existing_non_session_output_is_refused(tmp_path):
    good = _folder(tmp_path / "good")
    target = tmp_path / "s.h5"
    target.write_text("precious")
    result = _run("import", good, "-o", target)
    assert result.exit_code == 1 and "not an HDF5 file" in result.output
    assert target.read_text() == "precious"


def test_append_to_session_written_by_capture(tmp_path):
    out = tmp_path / "s.h5"
    with create_session(out, SensorInfo("Kinect v2", "0123", K), subject_id="S1"):
        pass
    result = _run("import", _folder(tmp_path / "t1"), "-o", out, "--subject", "S1")
    assert result.exit_code == 0, result.output
    with open_session(out) as s:
        assert s.sensor.serial == "0123" and s.trials["t1"].n_frames == 4


@pytest.mark.parametrize("fps", [15.0, 30.0])
def test_rate_from_timestamps(tmp_path, fps):
    out = tmp_path / "s.h5"
    assert _run("import", _folder(tmp_path / "r", n=6, fps=fps), "-o", out).exit_code == 0
    result = _run("info", out)
    assert f"r: 6 frames, {fps:g} Hz" in result.output


def test_import_point_cloud_mat(tmp_path):
    d = np.random.default_rng(5).integers(800, 4000, (3, 10, 20), dtype=np.uint16)
    rays = K.pixel_rays()
    z = d / 1000.0
    cloud = np.stack([rays[..., 0] * z, rays[..., 1] * z, z], axis=-1)  # (T, H, W, 3)
    intr = {"fx": 15.0, "fy": 16.0, "cx": 9.5, "cy": 4.5, "width": 20, "height": 10,
            "distortion": np.array(K.distortion)}  # fmt: skip
    thesis = np.moveaxis(cloud, 0, -1).transpose(1, 0, 2, 3)  # W x H x 3 x T
    scipy.io.savemat(tmp_path / "flex.mat", {"ptCloud": thesis, "intrinsics": intr, "fps": 30})
    result = _run("info", tmp_path / "flex.mat")
    assert (
        "point-cloud variable 'ptcloud'" in result.output and "3 frames, 30.00 Hz" in result.output
    )
    out = tmp_path / "s.h5"
    result = _run("import", tmp_path / "flex.mat", "-o", out, "--body-mass", "80")
    assert result.exit_code == 0, result.output
    with open_session(out) as s:
        np.testing.assert_array_equal(s.trials["flex"].read_depth(), d)
        assert s.intrinsics == K and s.body_mass_kg == 80.0
