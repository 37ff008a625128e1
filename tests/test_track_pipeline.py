"""The track pipeline: session + model -> result, no_data frames, filtering, resume, CLI."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _tracking_fixtures import make_model
from click.testing import CliRunner

from legmocap.config import Config, PreprocessConfig
from legmocap.errors import FormatError, TrackingError
from legmocap.formats.model_file import write_model
from legmocap.formats.result_file import STATUS_CODES, read_result
from legmocap.formats.session import create_session
from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics
from legmocap.models.articulated import forward_kinematics
from legmocap.pipeline.track import (
    TrialSummary,
    kinematics_from_q,
    partial_path,
    read_initial_pose,
    track_session,
)
from legmocap.sensor import DepthFrame, SensorInfo
from legmocap.tracking.tracker import FrameFit

CAM = CameraIntrinsics(160, 128, 115.0, 115.0, 80.5, 63.5, KINECT_V2_DEPTH.distortion)
MODEL, _ = make_model(spacing_m=0.02)
CONFIG = Config(preprocess=PreprocessConfig(outlier_mean_distance_px=12.0))


class StandInTracker:
    """A deterministic tracker with state (history and a random generator), so that a
    resumed run equals an uninterrupted one only if the state is restored."""

    def __init__(self, model, config, intrinsics, initial_q=None) -> None:
        self.q = model.q_scan.copy() if initial_q is None else np.array(initial_q, float)
        self.steps = 0
        self.rng = np.random.default_rng(0)

    def step(self, cloud) -> FrameFit:
        self.steps += 1
        centre = cloud.points_m.mean(axis=0)
        self.q = self.q.copy()
        self.q[9] = 0.8 * self.q[9] + 0.2 * (centre[0] * 3) + 0.01 * self.rng.normal()
        self.q[6] = 0.3 * np.sin(self.steps / 5)
        failed = self.steps % 7 == 0
        # every 9th: foot not seen; every 11th: shank (and foot) not seen; every 4th:
        # pelvis not seen
        shank = self.steps % 11 != 0
        seen = np.array([self.steps % 4 != 0, True, shank, shank and self.steps % 9 != 0])
        return FrameFit(
            q=np.full(11, np.nan) if failed else self.q.copy(),
            status="failed" if failed else "tracked",
            converged=not failed,
            iterations=self.steps % 5,
            rmse_m=0.004,
            inlier_ratio=0.9,
            segment_rmse_m=np.full(4, 0.004),
            segment_inliers=np.full(4, 100),
            time_s=cloud.time_s,
            segment_observed=np.zeros(4, bool) if failed else seen,
        )


def _depth(x_m: float | None) -> np.ndarray:
    """A wall at 2.5 m, the floor 0.9 m below the camera, and a box at lateral x_m."""
    rays = CAM.pixel_rays()
    r = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=-1)
    z = np.full(rays.shape[:2], 2.5)
    with np.errstate(divide="ignore"):
        t_floor = np.where(r[..., 1] > 0, 0.9 / r[..., 1], np.inf)
    z = np.minimum(z, t_floor)
    if x_m is not None:
        x, y = r[..., 0] * 1.6, r[..., 1] * 1.6
        box = (np.abs(x - x_m) < 0.12) & (y > -0.3) & (y < 0.6)
        z = np.where(box, 1.6, z)
    return np.round(z * 1000).astype(np.uint16)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("track")
    session = d / "session.h5"
    sensor = SensorInfo("simulated", "0", CAM)
    with create_session(session, sensor, subject_id="S07", body_mass_kg=70.0) as s:
        with s.add_recording("background", kind="background", fps=30.0) as rec:
            for i in range(3):
                rec.append(DepthFrame(_depth(None), i / 30, i))
        with s.add_recording("walk", kind="trial", fps=30.0) as rec:
            for i in range(45):
                if i == 10:
                    depth = np.zeros((CAM.height, CAM.width), np.uint16)
                elif i == 20:
                    depth = _depth(None)  # nobody in view: empty after subtraction
                else:
                    depth = _depth(0.3 * np.sin(i / 6))
                rec.append(DepthFrame(depth, i / 30, i))
        with s.add_recording("kick", kind="trial", fps=30.0) as rec:
            for i in range(12):
                rec.append(DepthFrame(_depth(0.1 - 0.01 * i), i / 30, i))
        with s.add_recording("tiny", kind="trial", fps=30.0) as rec:
            for i in range(2):
                rec.append(DepthFrame(_depth(0.0), i / 30, i))
    model = write_model(d / "model.h5", MODEL)
    return session, model


def _run(files, out, **kw):
    session, model = files
    kw.setdefault("tracker_factory", StandInTracker)
    kw.setdefault("checkpoint_every", 16)
    return track_session(session, model, out, kw.pop("config", CONFIG), **kw)


def _equal(a, b) -> None:
    assert list(a.trials) == list(b.trials)
    for name in a.trials:
        for f in dataclasses.fields(a.trials[name]):
            x, y = getattr(a.trials[name], f.name), getattr(b.trials[name], f.name)
            if isinstance(x, np.ndarray):
                assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (name, f.name)
            else:
                assert x == y


@pytest.fixture(scope="module")
def reference(files, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "result.h5"
    summaries: list[TrialSummary] = []
    _run(files, out, summaries=summaries)
    return read_result(out), summaries


def test_result_content(files, reference) -> None:
    result, summaries = reference
    walk = result.trials["walk"]
    assert walk.n_frames == 45 and result.subject_id == "S07" and result.body_mass_kg == 70.0
    assert walk.status[10] == STATUS_CODES["no_data"] == walk.status[20]
    failed = walk.status == STATUS_CODES["failed"]
    assert failed.sum() == 6  # every 7th fitted frame
    assert np.isnan(walk.q[~walk.tracked]).all() and np.isfinite(walk.q[walk.tracked]).all()
    assert np.isnan(walk.angles_rad[~walk.tracked]).all()
    # a tracked frame whose foot was not seen has no ankle angle, raw or filtered; one whose
    # shank was not seen has no hip rotation, knee and ankle angle
    no_foot = walk.tracked & ~walk.segment_observed[:, 3]
    no_shank = walk.tracked & ~walk.segment_observed[:, 2]
    assert np.array_equal(walk.shank_unseen, no_shank) and no_shank.sum() == 3
    assert (no_foot & ~no_shank).sum() == 4 and no_shank[no_foot].sum() == 3
    assert np.array_equal(walk.measured, walk.tracked & ~no_foot)
    for a in (walk.angles_rad, walk.angles_rad_raw):
        assert np.isfinite(a[walk.tracked, :2]).all() and np.isfinite(a[walk.measured]).all()
        assert np.isfinite(a[walk.tracked & ~no_shank, :4]).all()
        assert np.isnan(a[no_foot, 4]).all() and np.isnan(a[no_shank, 2:]).all()
    # filtered q feeds poses, markers and angles; raw angles come from the raw q
    poses, names, markers, angles = kinematics_from_q(result.model, walk.q_filtered)
    angles[no_foot, 4] = np.nan
    angles[no_shank, 2:] = np.nan
    raw = kinematics_from_q(result.model, walk.q)[3]
    raw[no_foot, 4] = np.nan
    raw[no_shank, 2:] = np.nan
    assert np.allclose(walk.poses_camera, poses, equal_nan=True)
    assert np.allclose(walk.markers_camera_m, markers, equal_nan=True)
    assert np.allclose(walk.angles_rad, angles, equal_nan=True)
    assert np.allclose(walk.angles_rad_raw, raw, equal_nan=True)
    assert walk.marker_names == MODEL.marker_names
    tr = walk.tracked
    assert np.std(np.diff(walk.q_filtered[tr, 9])) < np.std(np.diff(walk.q[tr, 9]))
    # the floor of the background and a proper lab frame
    assert abs(result.floor_plane[3] - 0.9) < 0.01
    R = walk.T_lab_camera[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) > 0
    prov = result.provenance
    assert len(prov["session_sha256"]) == 64 and len(prov["model_sha256"]) == 64
    assert prov["legmocap_version"] and prov["trials"]["walk"]["tracking_wall_s"] >= 0
    assert "tissue_offsets_mm" not in prov["trials"]["walk"]  # a stand-in: none measured
    assert result.config["track"]["solver"] == "lm"
    by_name = {s.name: s for s in summaries}
    assert set(by_name) == {"walk", "kick", "tiny"}
    assert by_name["walk"].failed == 6 and by_name["walk"].no_data == 2
    assert by_name["walk"].no_ankle == 7 and by_name["walk"].no_shank == 3
    # a tracked frame whose pelvis was not seen keeps its angles and is counted
    hidden = walk.pelvis_unseen
    assert hidden.sum() > 0 and by_name["walk"].no_pelvis == int(hidden.sum())
    assert np.array_equal(hidden, walk.tracked & ~walk.segment_observed[:, 0])
    assert np.isfinite(walk.angles_rad[hidden, :3]).all()


class _Stop(Exception):
    pass


def test_resume_after_interruption_equals_uninterrupted(files, reference, tmp_path) -> None:
    out = tmp_path / "result.h5"
    seen = []

    def stop_at_33(name, done, total):
        seen.append((name, done))
        if name == "walk" and done >= 33:
            raise _Stop

    with pytest.raises(_Stop):
        _run(files, out, progress=stop_at_33)
    assert not out.exists() and partial_path(out).exists()
    resumed = []
    _run(files, out, progress=lambda n, d, t: resumed.append((n, d)))
    # trials run in the session's order (kick, walk): kick was done, walk continues
    assert resumed[0] == ("kick", 12) and ("walk", 32) in resumed
    assert ("walk", 16) not in resumed  # continued from the last checkpoint
    assert not partial_path(out).exists()
    result = read_result(out)
    assert result.provenance["trials"]["walk"]["resumed_at_frame"] == 32
    assert result.provenance["trials"]["kick"]["resumed_at_frame"] == 12
    _equal(result, reference[0])


def test_checkpoint_of_another_config_is_discarded(files, tmp_path) -> None:
    out = tmp_path / "result.h5"

    def stop(name, done, total):
        if done >= 20:
            raise _Stop

    with pytest.raises(_Stop):
        _run(files, out, progress=stop)
    cfg = dataclasses.replace(CONFIG, track=dataclasses.replace(CONFIG.track, filter_cutoff_hz=3.0))
    _run(files, out, config=cfg, trials=["kick"])
    result = read_result(out)
    assert list(result.trials) == ["kick"]
    assert "resumed_at_frame" not in result.provenance["trials"]["kick"]


def test_errors_leave_no_output(files, tmp_path) -> None:
    session, model = files
    out = tmp_path / "r.h5"
    with pytest.raises(TrackingError, match="no trial 'nope'"):
        _run(files, out, trials=["nope"])
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(FormatError, match="bad.h5"):
        track_session(bad, model, out, CONFIG, tracker_factory=StandInTracker)
    with pytest.raises(FormatError, match="bad.h5"):
        track_session(session, bad, out, CONFIG, tracker_factory=StandInTracker)
    with pytest.raises(FormatError):  # a model is not a session
        track_session(model, model, out, CONFIG, tracker_factory=StandInTracker)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]


def test_initial_pose_files(tmp_path) -> None:
    q = np.arange(11) / 10
    np.save(tmp_path / "q.npy", q)
    (tmp_path / "q.txt").write_text(" ".join(map(str, q)))
    (tmp_path / "q.json").write_text(json.dumps({"q": q.tolist()}))
    for name in ("q.npy", "q.txt", "q.json"):
        assert np.allclose(read_initial_pose(tmp_path / name), q)
    (tmp_path / "short.txt").write_text("1 2 3")
    with pytest.raises(FormatError, match="11 finite numbers"):
        read_initial_pose(tmp_path / "short.txt")
    with pytest.raises(FormatError, match="not found"):
        read_initial_pose(tmp_path / "none.npy")


def test_kinematics_from_q_keeps_joint_constraints() -> None:
    q = np.tile(MODEL.q_scan, (3, 1))
    q[1, 9] = 0.5
    q[2] = np.nan
    poses, names, markers, angles = kinematics_from_q(MODEL, q)
    assert np.allclose(poses[:2], forward_kinematics(MODEL, q[:2]))
    assert np.isnan(poses[2]).all() and np.isnan(angles[2]).all()
    assert angles[1, 3] == pytest.approx(0.5, abs=0.05)  # knee flexion ~ its coordinate


def test_cli_errors_are_one_line(files, tmp_path) -> None:
    from legmocap.cli.main import cli

    session, model = files
    out = tmp_path / "out.h5"
    bad = tmp_path / "bad.h5"
    bad.write_text("nope")
    runner = CliRunner()
    for args in (
        [str(bad), "--model", str(model), "-o", str(out)],
        [str(session), "--model", str(bad), "-o", str(out)],
        [str(session), "--model", str(model), "-o", str(out), "--trial", "nope"],
        [str(tmp_path / "missing.h5"), "--model", str(model), "-o", str(out)],
    ):
        res = runner.invoke(cli, ["track", *args])
        assert res.exit_code == 1, res.output
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("legmocap: error: "), res.output
    assert not out.exists()
    proc = subprocess.run(
        [
            str(Path(sys.executable).parent / "legmocap"),
            "track",
            str(bad),
            "--model",
            str(model),
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert (
        proc.stderr.strip().startswith("legmocap: error: ")
        and len(proc.stderr.strip().splitlines()) == 1
    )
    assert not out.exists()
    res = runner.invoke(cli, ["track", "--help"])
    assert res.exit_code == 0 and "--initial-pose" in res.output and "complex" in res.output


def test_cli_tracks_with_the_real_tracker(files, tmp_path) -> None:
    from legmocap.cli.main import cli

    session, model = files
    out = tmp_path / "out.h5"
    args = ["-q", "track", str(session), "--model", str(model), "-o", str(out)]
    res = CliRunner().invoke(cli, [*args, "--trial", "tiny", "--solver", "lm"])
    assert res.exit_code == 0, res.output
    assert "trial tiny: 2 frames" in res.output and f"wrote {out}" in res.output
    result = read_result(out)
    assert list(result.trials) == ["tiny"] and result.provenance["solver"] == "lm"
    assert not partial_path(out).exists()
    tiny = result.trials["tiny"]  # the real tracker's per-segment statistics are kept (of
    # the last fit tried, failed frames too: they say why a frame failed)
    assert tiny.segment_inliers.shape == tiny.segment_coverage.shape == (2, 4)
    assert tiny.segment_inliers[:, 1].min() > 0 and np.isfinite(tiny.segment_coverage[:, 1]).all()
    # the real tracker's record of the soft-tissue offsets it measured ({}: none; the demo's
    # test checks a measured one)
    assert isinstance(result.provenance["trials"]["tiny"]["tissue_offsets_mm"], dict)


def test_refilter_equals_tracking_with_that_cutoff(files, reference, tmp_path) -> None:
    """``legmocap refilter`` at 5 Hz writes what tracking with a 5 Hz cut-off writes (every
    trial array equal), leaves its input as it was and records where it came from."""
    from legmocap.cli.main import cli
    from legmocap.formats.hashing import file_sha256

    five = dataclasses.replace(CONFIG, track=dataclasses.replace(CONFIG.track,
                                                                 filter_cutoff_hz=5.0))  # fmt: skip
    tracked = read_result(_run(files, tmp_path / "five.h5", config=five))
    source = tmp_path / "two.h5"
    _run(files, source)
    before = file_sha256(source)
    out = tmp_path / "refiltered.h5"
    res = CliRunner().invoke(cli, ["refilter", str(source), "--cutoff", "5", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "trial walk: low-passed at 5 Hz" in res.output and f"wrote {out}" in res.output
    refiltered = read_result(out)
    _equal(refiltered, tracked)
    assert not np.allclose(refiltered.trials["walk"].angles_rad, reference[0].trials["walk"]
                           .angles_rad, equal_nan=True)  # fmt: skip
    assert refiltered.config["track"]["filter_cutoff_hz"] == 5.0
    assert refiltered.provenance["config_hash"] == tracked.provenance["config_hash"]
    prov = refiltered.provenance["refiltered"]
    assert prov["from_sha256"] == before and prov["previous_cutoff_hz"] == 2.0
    assert file_sha256(source) == before
    for args in (
        [str(source), "--cutoff", "5", "-o", str(source)],  # would replace its input
        [str(tmp_path / "missing.h5"), "--cutoff", "5", "-o", str(tmp_path / "x.h5")],
        [str(source), "--cutoff", "5", "-o", str(tmp_path / "no" / "x.h5")],
    ):
        res = CliRunner().invoke(cli, ["refilter", *args])
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("legmocap: error")
    assert not (tmp_path / "x.h5").exists()
    res = CliRunner().invoke(cli, ["refilter", str(source), "--cutoff", "0", "-o", str(out)])
    assert res.exit_code == 2  # click's usage error


def test_info_of_a_result_says_where_the_sensor_stood(files, tmp_path) -> None:
    from legmocap.pipeline.info import describe_file

    out = _run(files, tmp_path / "result.h5")
    text = describe_file(out)
    assert "checks (as legmocap track prints them):" in text
    assert "trial walk: sensor " in text and "m from the right hip" in text
