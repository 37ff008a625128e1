"""legmocap compare: result file against reference files, through the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.kinematics.landmarks import ANGLES

result_file = pytest.importorskip("legmocap.formats.result_file")
tf = pytest.importorskip("_tracking_fixtures")

RATE_HZ = 30.0
STATS = {"rms", "mean_diff", "sd_diff", "peak_diff", "r", "mae", "rom_error"}


def movement(n: int = 90, rate_hz: float = RATE_HZ, span_s: tuple[float, float] | None = None):
    """Times and angles (deg, (n, 5)): a knee bend 0 -> 80 -> 0 deg with hip and ankle,
    between the times ``span_s`` (default: from 1/9 to 8/9 of the trial)."""
    t = np.arange(n) / rate_hz
    t0, t1 = span_s or (n / rate_hz / 9, 8 * n / rate_hz / 9)
    x = np.clip((t - t0) / (t1 - t0), 0, 1)
    bend = 0.5 * (1 - np.cos(2 * np.pi * x))
    ang = np.column_stack([35 * bend + 2, 3 * bend - 1, 5 * bend - 2, 80 * bend + 1, 12 * bend - 4])
    return t, ang


_MODEL = {}


def write_result(path: Path, trials: dict[str, tuple[np.ndarray, np.ndarray]], session: str = ""):
    """A result file whose filtered angles are the given ones (degrees), tracked throughout
    except frames 5-6 (failed) and 7 (re-initialised)."""
    from legmocap.config import Config, config_to_dict
    from legmocap.geometry.camera import KINECT_V2_DEPTH
    from legmocap.models.articulated import forward_kinematics, marker_positions

    if "m" not in _MODEL:
        _MODEL["m"] = tf.make_model(spacing_m=0.012)[0]
    model = _MODEL["m"]
    out = {}
    for name, (t, ang) in trials.items():
        n = len(t)
        q = np.stack([tf.pose(model, hip_deg=a[:3], knee_deg=a[3], ankle_deg=a[4]) for a in ang])
        status = np.zeros(n, np.int8)
        status[5:7] = 2
        status[7] = 1
        rad = np.radians(ang)
        rad[5:7] = np.nan
        qf = q.copy()
        qf[5:7] = np.nan
        poses = forward_kinematics(model, qf)
        names, markers = marker_positions(model, poses)
        T_lab = np.eye(4)
        T_lab[:3, :3] = tf.R_CAM_SUBJECT.T
        T_lab[:3, 3] = [0.0, 0.9, 1.5]
        rng = np.random.default_rng(1)
        out[name] = result_file.TrialResult(
            name=name,
            times_s=t,
            status=status,
            q=qf,
            q_filtered=qf,
            poses_camera=poses,
            marker_names=tuple(names),
            markers_camera_m=markers,
            angles_rad_raw=rad,
            angles_rad=rad,
            rmse_m=np.where(status == 2, np.nan, 0.004 + 0.001 * rng.random(n)),
            inlier_ratio=np.where(status == 2, 0.2, 0.9 + 0.05 * rng.random(n)),
            iterations=np.full(n, 6),
            converged=status != 2,
            segment_rmse_m=np.full((n, 4), 0.004),
            T_lab_camera=T_lab,
        )
    res = result_file.Result(
        model=model,
        intrinsics=KINECT_V2_DEPTH,
        floor_plane=np.array([0.0, -1.0, 0.0, 0.9]),
        trials=out,
        config=config_to_dict(Config()),
        provenance={"session_path": session, "model": "model.h5", "legmocap_version": "test"},
        subject_id="S01",
        body_mass_kg=70.0,
    )
    result_file.write_result(path, res)
    return path


def write_reference_mot(path: Path, t: np.ndarray, ang: np.ndarray, gait2392: bool = True):
    from legmocap.formats.mot import write_mot

    knee = -ang[:, 3] if gait2392 else ang[:, 3]
    cols = np.column_stack([ang[:, 0], ang[:, 1], ang[:, 2], knee, ang[:, 4]])
    labels = ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r"]
    write_mot(path, t, labels, cols)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("compare")
    t, ang = movement()
    tr, ar = movement(300, 100.0, (1 / 3, 8 / 3))  # a 100 Hz lab, the same 3 s
    return {
        "dir": d,
        "result": write_result(d / "flex90.h5", {"flex90": (t, ang)}),
        "mot": write_reference_mot(d / "flex90_ik.mot", tr, ar),
        "late_mot": write_reference_mot(d / "late.mot", tr - 0.4, ar, gait2392=False),
    }


def _invoke(args):
    return CliRunner().invoke(cli, args, catch_exceptions=False)


def test_compare_result_with_a_gait2392_mot(files) -> None:
    out = files["dir"] / "out1"
    r = _invoke(["compare", str(files["result"]), "--reference", str(files["mot"]), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "gait2392" in r.output and "knee_flexion" in r.output
    doc = json.loads((out / "compare.json").read_text())
    assert set(doc) == {"angles", "samples", "cycle"}
    assert list(doc["angles"]) == list(ANGLES)
    for name in ANGLES:
        assert set(doc["angles"][name]) == STATS
        assert doc["angles"][name]["rms"] < 0.5, name  # the same movement, 30 vs 100 Hz
    assert doc["samples"] > 40
    t0, t1 = doc["cycle"]
    assert 0.3 < t0 < 1.0 and 2.0 < t1 < 2.8
    csv = (out / "compare.csv").read_text().splitlines()
    assert csv[0].startswith("trial,result,reference,angle,rms,mean_diff")
    assert len(csv) == 1 + len(ANGLES)
    assert (out / "flex90_compare_samples.csv").is_file()


def test_offset_and_xcorr(files) -> None:
    res, late = str(files["result"]), str(files["late_mot"])
    r = _invoke(["compare", res, "-r", late, "--cycle", "whole"])
    assert r.exit_code == 0
    bad_rms = float(r.output.split("knee_flexion")[1].split()[0])
    assert bad_rms > 5
    r = _invoke(["compare", res, "-r", late, "--offset", "0.4", "-o", str(files["dir"] / "o2")])
    assert r.exit_code == 0, r.output
    doc = json.loads((files["dir"] / "o2" / "compare.json").read_text())
    assert doc["angles"]["knee_flexion"]["rms"] < 0.5
    r = _invoke(["compare", res, "-r", late, "--align", "xcorr"])
    assert r.exit_code == 0, r.output
    assert "offset +0.40" in r.output


def test_batch_summary(files) -> None:
    d = files["dir"]
    t, ang = movement()
    second = write_result(d / "second.h5", {"squat": (t, ang + 2.0)})
    out = d / "batch"
    r = _invoke(
        ["compare", str(files["result"]), str(second), "-r", str(files["mot"]),
         "-r", str(files["mot"]), "-o", str(out)]
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "summary across 2 trials" in r.output and "±" in r.output
    doc = json.loads((out / "compare.json").read_text())
    assert [x["trial"] for x in doc["trials"]] == ["flex90", "squat"]
    md = doc["summary"]["angles"]["hip_flexion"]["mean_diff"]
    assert md["mean"] == pytest.approx(1.0, abs=0.2)
    assert md["sd"] == pytest.approx(np.sqrt(2.0), abs=0.3)
    summary = (out / "compare_summary.csv").read_text().splitlines()
    assert summary[0].startswith("angle,n_trials,rms_mean,rms_sd")
    r = _invoke(["compare", str(files["result"]), str(second), "-r", str(files["mot"])])
    assert r.exit_code == 2 and "one --reference per result" in r.output


def test_bad_references_give_one_line_errors(files, tmp_path: Path) -> None:
    res = str(files["result"])
    t, ang = movement()
    far = write_reference_mot(tmp_path / "far.mot", t + 100.0, ang)
    r = _invoke(["compare", res, "-r", str(far)])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("legmocap: error: ")
    assert "no common time span" in lines[0] and "100.000" in lines[0]

    only_hip = tmp_path / "hip_angles.csv"
    only_hip.write_text(
        "time_s,hip_flexion\n" + "".join(f"{x},{y}\n" for x, y in zip(t, ang[:, 0], strict=True))
    )
    r = _invoke(["compare", res, "-r", str(only_hip)])
    assert r.exit_code == 1 and "reference has no knee_flexion" in r.output
    r = _invoke(["compare", res, "-r", str(only_hip), "--cycle", "whole"])
    assert r.exit_code == 0 and "hip_flexion" in r.output

    from legmocap.formats.trc import write_trc

    trc = tmp_path / "lab.trc"
    write_trc(trc, t, ["R_ASIS", "L_ASIS"], np.zeros((len(t), 2, 3)))
    r = _invoke(["compare", res, "-r", str(trc)])
    assert r.exit_code == 1
    assert "markers RASI, LASI, RPSI" in r.output and "R_ASIS" in r.output
    assert len(r.output.strip().splitlines()) == 1

    r = _invoke(["compare", res, "-r", str(files["mot"]), "--trial", "walk"])
    assert r.exit_code == 1 and "no trial 'walk' (trials: flex90)" in r.output
    r = _invoke(["compare", res, "-r", str(files["mot"]), "--cycle", "knee"])
    assert r.exit_code == 2 and "knee<degrees>" in r.output
    r = _invoke(["compare", res, "-r", str(tmp_path / "missing.mot")])
    assert r.exit_code == 1 and "reference file not found" in r.output


def test_compare_as_a_real_subprocess(files) -> None:
    p = subprocess.run(
        [str(Path(sys.executable).with_name("legmocap")), "compare", str(files["result"]), "-r",
         str(files["dir"] / "nope.trc")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 1
    assert (
        p.stderr.strip()
        == f"legmocap: error: {files['dir'] / 'nope.trc'}: reference file not found"
    )


def test_legmocap_exports_compare_to_zero(files, tmp_path: Path) -> None:
    """Every export of F read back as a reference gives the result's own angles."""
    from legmocap.pipeline.compare import compare_result
    from legmocap.pipeline.export import export_result

    paths = export_result(files["result"], tmp_path, only="trc,angles,mot,gait2392,anybody")
    refs = [p for p in paths if p.suffix in (".trc", ".mot", ".c3d", ".csv")]
    refs += [p for p in paths if p.name.endswith("-euler-right_leg_tlem.txt")]
    kinds = set()
    for ref in refs:
        run = compare_result(files["result"], ref, cycle="whole")
        kinds.add(run.reference.kind)
        for name in ANGLES:
            assert run.comparison.stats[name].rms < 0.05, (ref.name, name)
    assert kinds >= {"markers:trc", "opensim:legmocap", "opensim:gait2392", "angles-csv",
                     "anybody", "markers:c3d"}  # fmt: skip
