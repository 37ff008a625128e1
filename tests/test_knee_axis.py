"""The functional knee axis: the model update, the frame choice, the bundle adjustment
(recovering a known hinge from rendered depth) and ``legmocap model calibrate-knee``."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import INTRINSICS, make_model, pose, render_cloud
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import TrackConfig
from legmocap.errors import ModelBuildError, TrackingError
from legmocap.geometry.rotations import rotvec_to_matrix, unit
from legmocap.kinematics.angles import segment_frames
from legmocap.models.articulated import forward_kinematics, marker_positions
from legmocap.models.functional_axes import with_knee_axis
from legmocap.tracking.axis_calibration import calibrate_knee_axis, select_frames
from legmocap.tracking.terms import frame_data


@pytest.fixture(scope="module")
def leg():
    return make_model(seed=4)


def _turned(model, deg: float) -> np.ndarray:
    """The model's knee axis turned by deg about the thigh's long axis (segment frame)."""
    names, pos = marker_positions(model, forward_kinematics(model, model.q_scan))
    thigh = segment_frames(dict(zip(names, pos, strict=True)))["thigh"]
    R_seg = model.segments[1].T_scan_segment[:3, :3]
    long_axis = R_seg.T @ thigh[:, 1]
    return rotvec_to_matrix(np.radians(deg) * long_axis) @ model.knee_axis_thigh


def test_with_knee_axis_turns_the_epicondyles_and_the_hinge(leg):
    model, _ = leg
    axis = _turned(model, 4.0)
    out = with_knee_axis(model, -axis, provenance={"trial": "t"})  # either sense
    assert np.allclose(out.knee_axis_thigh, axis)
    a, b = (model.segments[1].landmarks_m[n] for n in ("RKNE", "RKNM"))
    c, d = (out.segments[1].landmarks_m[n] for n in ("RKNE", "RKNM"))
    assert np.allclose(a + b, c + d)  # RKJC kept
    assert np.isclose(np.linalg.norm(a - b), np.linalg.norm(c - d))
    assert np.allclose(unit(c - d), axis)  # lateral minus medial along the axis
    # the scan pose, the other segments and their landmarks are unchanged
    assert np.allclose(forward_kinematics(out, out.q_scan), forward_kinematics(model, model.q_scan))
    for k in (0, 2, 3):
        assert out.segments[k] is model.segments[k]
    assert out.provenance["functional_knee_axis"]["trial"] == "t"
    assert out.provenance["functional_knee_axis"]["turned_deg"] == pytest.approx(4.0, abs=1e-3)
    with pytest.raises(ModelBuildError, match="deg from the epicondyles"):
        with_knee_axis(model, _turned(model, 25.0))
    with pytest.raises(ModelBuildError, match="finite"):
        with_knee_axis(model, np.zeros(3))


def test_select_frames_spreads_over_the_knee_range():
    q = np.zeros((50, 11))
    q[:, 9] = np.radians(np.linspace(0, 90, 50))
    usable = np.ones(50, bool)
    usable[10:20] = False
    idx = select_frames(q, usable, 10)
    assert len(idx) == 10 and not np.any((idx >= 10) & (idx < 20))
    assert idx.min() == 0 and idx.max() == 49
    q[:, 9] = np.radians(np.linspace(0, 20, 50))
    with pytest.raises(TrackingError, match="flexes the knee by 20 deg"):
        select_frames(q, usable)
    with pytest.raises(TrackingError, match="only 2 tracked frames"):
        select_frames(q, np.arange(50) < 2)


@pytest.mark.parametrize("deg", [4.0, -3.0])
def test_the_calibration_recovers_a_turned_hinge(leg, deg):
    """Depth rendered with the hinge turned about the thigh's long axis (an epicondyle
    misplaced on the scan): the bundle adjustment over 12 frames spread over 0-90 deg of
    knee flexion finds the rendered axis again from the placed one."""
    model, dense = leg
    true_axis = _turned(model, deg)
    true_model = with_knee_axis(model, true_axis)
    rng = np.random.default_rng(2)
    cfg = TrackConfig()
    frames, qs = [], []
    for k, knee in enumerate(np.linspace(0.0, 90.0, 12)):
        q = pose(model, (25 + 10 * np.sin(k), 3.0, 5 * np.cos(k)), knee, 5.0)
        cloud = render_cloud(true_model, dense, q, time_s=k / 15, noise_m=0.001, rng=rng)
        frames.append(frame_data(cloud, cfg, rng))
        qs.append(q)

    def error_deg(axis):
        return np.degrees(np.arccos(np.clip(axis @ true_axis, -1, 1)))

    free = calibrate_knee_axis(model, frames, qs, cfg, INTRINSICS, prior_weight=0.0)
    assert error_deg(free.axis_thigh) < 0.5, free
    assert free.turned_deg == pytest.approx(abs(deg), abs=0.5)
    assert free.rmse_after_m < free.rmse_before_m and free.n_frames == 12
    assert np.all(free.sd_deg < 0.5)
    # the default prior holds the axis toward the placed one: more than half way, not past
    cal = calibrate_knee_axis(model, frames, qs, cfg, INTRINSICS)
    assert 0.5 * abs(deg) < cal.turned_deg < abs(deg) and error_deg(cal.axis_thigh) < abs(deg) / 2
    with pytest.raises(TrackingError, match="needs 30 deg"):
        calibrate_knee_axis(model, frames[:4], qs[:4], cfg, INTRINSICS)


def _run(args):
    r = CliRunner().invoke(cli, args)
    crashed = r.exception is not None and not isinstance(r.exception, SystemExit)
    return r.exit_code, r.output + (repr(r.exception) if crashed else "")


def test_cli_calibrate_knee(tmp_path):
    """simulate -> model build -> track -> model calibrate-knee: the trial with the knee
    range is chosen, the model is written with the axis and its provenance; a trial that
    does not flex the knee, an unknown trial and a result of another session are one-line
    errors that write nothing."""
    from legmocap.formats.model_file import read_model

    sim, other = tmp_path / "sim", tmp_path / "other"
    base = ["--level", "clean", "--fps", "15", "--body", "small"]
    code, out = _run(["simulate", "-o", str(sim), "--motion", "flex90", "--motion", "still",
                      "--seconds", "3", *base])  # fmt: skip
    assert code == 0, out
    code, out = _run(["simulate", "-o", str(other), "--motion", "still", "--seconds", "0.5",
                      "--no-scan", *base])  # fmt: skip
    assert code == 0, out
    model = tmp_path / "model.h5"
    code, out = _run(["model", "build", str(sim / "scan.ply"), "-l", str(sim / "scan.pp"),
                      "-o", str(model)])  # fmt: skip
    assert code == 0, out
    res = tmp_path / "res.h5"
    code, out = _run(["track", str(sim / "session.h5"), "--model", str(model), "-o", str(res)])
    assert code == 0, out
    knee = tmp_path / "knee.h5"
    code, out = _run(["model", "calibrate-knee", str(sim / "session.h5"), str(res), "-o",
                      str(knee)])  # fmt: skip
    assert code == 0, out
    assert "trial flex90: knee axis turned" in out and f"wrote {knee}" in out
    m0, m1 = read_model(model), read_model(knee)
    turned = np.degrees(np.arccos(np.clip(m0.knee_axis_thigh @ m1.knee_axis_thigh, -1, 1)))
    assert turned < 1.5  # clean data, no placement error: the marked axis is right
    prov = m1.provenance["functional_knee_axis"]
    assert prov["trial"] == "flex90" and len(prov["frames"]) == 20
    code, out = _run(["info", str(knee)])
    assert code == 0 and "knee axis: functional, turned" in out and "trial flex90" in out, out
    bad = tmp_path / "bad.h5"
    for args, message in (
        (["--trial", "still"], "flexes the knee by"),
        (["--trial", "nope"], "no trial 'nope'"),
    ):
        code, out = _run(["model", "calibrate-knee", str(sim / "session.h5"), str(res), "-o",
                          str(bad), *args])  # fmt: skip
        assert code == 1 and message in out and "Traceback" not in out, out
        assert len(out.strip().splitlines()) == 1 and not bad.exists()
    code, out = _run(["model", "calibrate-knee", str(other / "session.h5"), str(res), "-o",
                      str(bad)])  # fmt: skip
    assert code == 1 and "was not tracked from" in out and not bad.exists(), out


def test_the_calibration_processes_and_fits_as_the_result_was_tracked():
    """The result's recorded preprocess and track tables win over the current ones; an
    unreadable record (a key of another version) leaves the current configuration."""
    from legmocap.config import Config
    from legmocap.pipeline.knee_axis import _as_tracked

    current = Config()
    got = _as_tracked({"track": {"max_iterations": 7}, "export": {"x": 1}}, current)
    assert got.track.max_iterations == 7 and got.export == current.export
    assert _as_tracked({"track": {"no_such_option": 1}}, current) is current
    assert _as_tracked({}, current) is current
