"""Capture from the simulated Kinect v2: streaming, looping, sessions, the capture CLI."""

from __future__ import annotations

import time

import numpy as np
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.errors import CaptureError
from legmocap.formats.session import open_session
from legmocap.pipeline.sources import open_source
from legmocap.sensor import DepthSource


def test_sim_source_streams_in_real_time_and_loops():
    src = open_source("sim:still", Config(), level="clean", max_frames=3, fps=30.0)
    assert isinstance(src, DepthSource)
    with src:
        t0 = time.monotonic()
        frames = []
        for f in src.frames():
            frames.append(f)
            if len(frames) == 9:
                break
        elapsed = time.monotonic() - t0
    assert elapsed >= 8 / 30 - 0.01  # real time: 9 frames take 8 frame periods
    np.testing.assert_allclose([f.timestamp_s for f in frames], np.arange(9) / 30)
    assert [f.sequence for f in frames] == list(range(9))
    assert np.array_equal(frames[0].depth, frames[3].depth)  # the loop repeats
    assert src.sensor.model == "simulated Kinect v2"


def test_sim_source_rejects_unknown_motion():
    try:
        open_source("sim:moonwalk", Config())
    except CaptureError as exc:
        assert "moonwalk" in str(exc)
    else:
        raise AssertionError("no error")


def test_capture_cli_trial_background_and_preview(tmp_path):
    session = tmp_path / "s.h5"
    r = CliRunner().invoke(
        cli, ["capture", "-o", str(session), "--trial", "t1", "--frames", "4",
              "--source", "sim:flex90", "--level", "clean"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "4 frames" in r.output
    r = CliRunner().invoke(
        cli, ["capture", "-o", str(session), "--background", "--seconds", "0.2", "--level", "ideal"]
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "s.h5.preview.png").exists()
    with open_session(session) as s:
        assert s.trials["t1"].n_frames == 4
        assert s.background is not None and s.background.n_frames == 6
        assert s.sensor.model == "simulated Kinect v2"
    r = CliRunner().invoke(
        cli, ["capture", "-o", str(session), "--scan", "--frames", "3", "--level", "ideal"]
    )
    assert r.exit_code == 0, r.output
    with open_session(session) as s:
        scan = s.scans["scan"]
        assert scan.n_frames == 3
        # the camera moves around the subject: the frames differ a lot
        assert np.mean(scan.depth(0) != scan.depth(2)) > 0.3
    r = CliRunner().invoke(cli, ["capture", "-o", str(session), "--trial", "t1", "--frames", "2"])
    assert r.exit_code == 1 and "exists already" in r.output


def test_capture_stops_cleanly_on_ctrl_c(tmp_path):
    from legmocap.pipeline.capture import capture_recording

    calls = []

    def status(st):
        calls.append(st)
        if st.frames == 3:
            raise KeyboardInterrupt

    summary = capture_recording(
        tmp_path / "s.h5", "t", Config(), source="sim:still", frames=50, status=status,
        source_options={"level": "ideal", "realtime": False},
    )  # fmt: skip
    assert summary.interrupted and summary.frames == 3
    assert calls[-1].valid_fraction > 0.9 and 0.5 < calls[-1].nearest_m < 2.0
    with open_session(tmp_path / "s.h5") as s:
        assert s.trials["t"].n_frames == 3
