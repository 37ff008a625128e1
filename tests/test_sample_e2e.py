"""End to end on the shared sample recording (``../shared/data/sample``), against its truth.

The sample was made by a generator independent of legmocap. One module-scoped run does
``import`` and ``model build`` (click's CliRunner), ``track`` (a real subprocess) and
``export`` (CliRunner), then ``../shared/data/score.py``; every test below reads that run.
The targets are issue 4's (realistic level): per angle RMS <= 3 deg and SD of the
difference <= 2 deg, landmark RMSE <= 10 mm, >= 99 % of frames tracked. They are not
loosened here: a target that is not met yet fails. The truth is in the camera frame
(checked in ``test_truth_is_in_the_camera_frame``), so the tracked markers are also compared
with it without any alignment. Budget: about 60 s on 2 cores (the whole module).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.main import cli

TRIAL = "flex90"
ANGLES = (
    "hip_flexion",
    "hip_adduction",
    "hip_internal_rotation",
    "knee_flexion",
    "ankle_dorsiflexion",
)
RMS_DEG, SD_DEG, LANDMARK_MM, TRACKED = 3.0, 2.0, 10.0, 0.99


def _invoke(args: list[str]) -> str:
    res = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert res.exit_code == 0, f"legmocap {' '.join(args)} failed:\n{res.output}"
    return res.output


@pytest.fixture(scope="module")
def run(shared: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One end-to-end run of the sample: paths, the result file and the score JSON."""
    d = tmp_path_factory.mktemp("sample")
    sample = shared / "data" / "sample"
    truth = shared / "data" / "truth" / "sample.npz"
    s, m, r, out = d / "S.h5", d / "M.h5", d / "R.h5", d / "OUT"
    _invoke(["-q", "import", str(sample / TRIAL), "--background",
             str(sample / TRIAL / "background"), "-o", str(s)])  # fmt: skip
    _invoke(["-q", "model", "build", str(sample / "subject" / "scan.ply"), "--landmarks",
             str(sample / "subject" / "scan.pp"), "-o", str(m)])  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "legmocap", "-q", "track", str(s), "--model", str(m), "-o", str(r)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, f"legmocap track failed:\n{proc.stdout}\n{proc.stderr}"
    _invoke(["-q", "export", str(r), "-o", str(out)])
    trc, csv = out / f"{TRIAL}.trc", out / f"{TRIAL}_angles.csv"
    score = subprocess.run(
        [sys.executable, str(shared / "data" / "score.py"), str(truth), str(trc),
         "--angles", str(csv)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert score.returncode == 0, f"score.py failed:\n{score.stderr}"
    from legmocap.formats.result_file import read_result

    return {
        "session": s,
        "trc": trc,
        "csv": csv,
        "result": read_result(r),
        "truth": _load_npz(truth),
        "score": json.loads(score.stdout.strip().splitlines()[-1]),
        "sample": sample,
    }


def _load_npz(path) -> dict:
    """Every array of an .npz, the file closed (an open NpzFile warns when collected)."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_the_intrinsics_and_distortion_are_read_as_written(run: dict) -> None:
    from legmocap.formats.session import open_session

    doc = json.loads((run["sample"] / TRIAL / "intrinsics.json").read_text())
    k = doc["intrinsic_matrix"]  # column-major: fx 0 0 0 fy 0 cx cy 1
    with open_session(run["session"]) as session:
        cam = session.sensor.intrinsics
    assert (cam.width, cam.height) == (doc["width"], doc["height"])
    np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [k[0], k[4], k[6], k[7]])
    np.testing.assert_allclose(cam.distortion, doc["distortion"])
    assert cam.depth_scale == doc["depth_scale"]
    np.testing.assert_allclose(run["result"].intrinsics.distortion, doc["distortion"])


def test_truth_is_in_the_camera_frame(run: dict) -> None:
    """The truth's visible lateral landmarks lie on the observed depth surface (camera
    frame, the sample's own intrinsics and distortion): the premise of the camera-frame
    comparison below."""
    from legmocap.formats.session import open_session

    truth = run["truth"]
    names = [str(n) for n in truth["names"]]
    with open_session(run["session"]) as session:
        cam = session.sensor.intrinsics
        rec = session.trials[TRIAL]
        depth = rec.depth(0).astype(float) / cam.depth_scale
    gaps = []
    for name in ("RKNE", "RANK"):  # lateral side, facing the camera
        p = truth["landmarks"][0, names.index(name)]
        u, v = cam.project(p[None])
        z = depth[int(round(v[0])), int(round(u[0]))]
        gaps.append(abs(z - p[2]))
    assert max(gaps) < 0.02, gaps


def test_every_frame_is_tracked(run: dict) -> None:
    trial = run["result"].trials[TRIAL]
    assert trial.tracked.mean() >= TRACKED, trial.status_counts()
    assert run["score"]["tracked"] >= TRACKED, run["score"]["frame_rmse_mm_max"]


def test_landmark_rmse(run: dict) -> None:
    sc = run["score"]
    assert sc["markers_missing"] == []
    assert sc["rmse_mm"] <= LANDMARK_MM, sc["rmse_mm_per_marker"]


def test_tracked_markers_match_the_truth_in_the_camera_frame(run: dict) -> None:
    """No alignment: a reflected or turned-over fit cannot hide behind score.py's Kabsch."""
    truth, trial = run["truth"], run["result"].trials[TRIAL]
    names = [str(n) for n in truth["names"]] + [str(n) for n in truth["jc_names"]]
    ref = np.concatenate([truth["landmarks"], truth["joint_centres"]], axis=1)
    est = trial.markers_camera_m[:, [trial.marker_names.index(n) for n in names]]
    err_mm = 1000 * np.linalg.norm(est - ref, axis=-1)
    assert np.sqrt(np.nanmean(err_mm**2)) <= LANDMARK_MM


def test_the_leg_stands_upright_in_the_lab_frame(run: dict) -> None:
    """Lab Y is up: the ankle below the ASIS and the pelvis Y axis up in every frame."""
    trial = run["result"].trials[TRIAL]
    lab = trial.markers_lab_m[trial.tracked]
    names = list(trial.marker_names)
    ank, asi = lab[:, names.index("RAJC")], lab[:, names.index("RASI")]
    assert np.all(ank[:, 1] < asi[:, 1] - 0.3)
    R_lab_cam = trial.T_lab_camera[:3, :3]
    assert np.linalg.det(R_lab_cam) == pytest.approx(1.0, abs=1e-6)
    pelvis_y_lab = np.einsum("ij,tj->ti", R_lab_cam, trial.poses_camera[trial.tracked, 0, :3, 1])
    assert np.all(pelvis_y_lab[:, 1] > 0.8)


@pytest.mark.parametrize("angle", ANGLES)
def test_angle_meets_the_targets(run: dict, angle: str) -> None:
    s = run["score"]["angle_file"][angle]
    assert isinstance(s, dict) and s["n"] >= TRACKED * run["score"]["frames"], s
    assert s["rms"] <= RMS_DEG and s["sd"] <= SD_DEG, (
        f"{angle}: RMS {s['rms']:.2f} deg (target <= {RMS_DEG}), SD {s['sd']:.2f} deg "
        f"(target <= {SD_DEG}), mean {s['mean']:.2f}, peak {s['peak']:.2f}, r {s['r']}"
    )
