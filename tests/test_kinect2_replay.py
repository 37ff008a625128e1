"""Raw folders (libfreenect2 replay layout), the replay source, first-contact tools, CLI."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.capture.kinect2 import synthetic as S
from legmocap.capture.kinect2 import transport as T
from legmocap.capture.kinect2.decoder import sensor_intrinsics
from legmocap.capture.kinect2.fake import FakeKinect
from legmocap.capture.kinect2.first_contact import check_flat_wall, record_raw
from legmocap.capture.kinect2.replay import list_raw_frames, read_raw_blobs
from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.errors import FormatError
from legmocap.pipeline.sources import open_source

PARAMS = S.EXAMPLE_DEPTH_PARAMS


@pytest.fixture(scope="module")
def wall_frames():
    p0 = S.synthetic_p0_tables(0)  # the FakeKinect default
    cam = sensor_intrinsics(PARAMS)
    truth = S.plane_depth(cam, [0.0, 0.0, 1.0], 2000.0)
    rng = np.random.default_rng(7)
    frames = [S.encode_raw_frame(truth, PARAMS, p0, noise_counts=4.0, rng=rng) for _ in range(3)]
    return truth, frames


@pytest.fixture(scope="module")
def raw_dir(tmp_path_factory, wall_frames):
    folder = tmp_path_factory.mktemp("raw") / "wall"
    fake = FakeKinect(frames=wall_frames[1], skip_sequences={101})
    summary = record_raw(
        folder, frames=3, transport_factory=lambda: fake, device_options={"sleep": lambda s: None}
    )
    assert summary.frames == 3 and summary.serial == "031084540347"
    assert summary.dropped_frames == 1
    assert fake.closed
    return folder


def test_folder_layout_is_libfreenect2s(raw_dir, wall_frames):
    names = sorted(p.name for p in raw_dir.iterdir())
    assert "p0_tables.bin" in names and "depth_params.bin" in names
    depth_files = [n for n in names if n.endswith(".depth")]
    assert len(depth_files) == 3
    ts, ts2, seq = depth_files[0][:-6].split("_")
    assert ts == ts2 and int(ts) > 0
    seqs = [s for s, _, _ in list_raw_frames(raw_dir)]
    assert seqs == [100, 102, 103]
    first = list_raw_frames(raw_dir)[0][2]
    assert first.read_bytes() == wall_frames[1][0]
    assert first.stat().st_size == 2_984_960
    assert len(read_raw_blobs(raw_dir)["kinect2_p0_tables"]) == 1_302_572


def test_replay_source_decodes(raw_dir, wall_frames):
    truth = wall_frames[0]
    src = open_source(f"kinect2-raw:{raw_dir}", Config(), raw=True)
    with src:
        frames = list(src.frames())
        assert src.dropped_frames == 1
    assert src.sensor.serial == "031084540347"
    assert src.sensor.firmware == "2.3.3913.0"
    assert src.sensor.intrinsics.fx == pytest.approx(PARAMS.fx)
    assert [f.sequence for f in frames] == [100, 102, 103]
    assert frames[0].timestamp_s == 0.0
    assert frames[1].timestamp_s == pytest.approx(2 * 267 * 0.000125)
    assert frames[2].raw == wall_frames[1][2]
    for f in frames:
        valid = f.depth > 0
        assert valid.mean() > 0.98
        assert np.median(np.abs(f.depth[valid] - truth[valid])) <= 1.0


def test_replay_errors(tmp_path, raw_dir):
    with pytest.raises(FormatError, match="not found"):
        open_source(f"kinect2-raw:{tmp_path / 'missing'}", Config())
    (tmp_path / "depth_params.bin").write_bytes((raw_dir / "depth_params.bin").read_bytes())
    with pytest.raises(FormatError, match="p0_tables.bin is missing"):
        open_source(f"kinect2-raw:{tmp_path}", Config())
    (tmp_path / "p0_tables.bin").write_bytes((raw_dir / "p0_tables.bin").read_bytes())
    with pytest.raises(FormatError, match="no .depth frames"):
        open_source(f"kinect2-raw:{tmp_path}", Config())
    (tmp_path / "5_5_1.depth").write_bytes(b"short")
    src = open_source(f"kinect2-raw:{tmp_path}", Config())
    with pytest.raises(FormatError, match="5_5_1.depth"):
        list(src.frames())


def test_wall_check_finds_the_table_orientation(tmp_path, raw_dir):
    report = check_flat_wall(raw_dir)
    assert report.frames == 3
    best = report.most_level
    assert best.table_rows == "output" and abs(best.pitch_deg) < 0.1
    assert best.distance_mm == pytest.approx(2000.0, abs=2.0)
    assert best.rms_mm < 1.5
    # a sensor whose geometry follows the other convention is recognised as such
    p0 = S.synthetic_p0_tables(0)
    cam = sensor_intrinsics(PARAMS)
    truth = S.plane_depth(cam, [0.0, 0.0, 1.0], 4000.0)
    other = S.encode_raw_frame(truth, PARAMS, p0, table_rows="processing")
    folder = tmp_path / "other"
    record_raw(
        folder,
        frames=1,
        transport_factory=lambda: FakeKinect(frames=[other]),
        device_options={"sleep": lambda s: None},
    )
    report = check_flat_wall(folder)
    assert report.most_level.table_rows == "processing"
    assert abs(report.most_level.pitch_deg) < 0.1
    worse = [f for f in report.fits if f.table_rows == "output"][0]
    assert abs(worse.pitch_deg) > 0.5


def test_cli_check_wall(raw_dir):
    result = CliRunner().invoke(cli, ["devices", "--check-wall", str(raw_dir)])
    assert result.exit_code == 0, result.output
    assert "level wall (sensor levelled, plumb wall) with table_rows = 'output'" in result.output


def test_cli_devices_subprocess():
    result = subprocess.run(
        [sys.executable, "-m", "legmocap", "devices", "--no-probe"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "Kinect v2" in result.stdout or "bus:addr" in result.stdout


def test_devices_explain_usb2_permissions_and_usbfs(monkeypatch):
    import usb.core

    devs = [SimpleNamespace(bus=2, address=5, speed=3), SimpleNamespace(bus=4, address=2, speed=4)]
    monkeypatch.setattr(usb.core, "find", lambda **kw: devs if kw["idProduct"] == 0x02D8 else [])
    monkeypatch.setattr(T, "libusb_backend", lambda: None)
    monkeypatch.setattr(T, "_device_node", lambda bus, addr: T.Path("/"))
    monkeypatch.setattr(T.os, "access", lambda path, mode: False)
    monkeypatch.setattr(T, "usbfs_memory_mb", lambda: 16)
    result = CliRunner().invoke(cli, ["devices"])
    assert result.exit_code == 0, result.output
    out = result.output
    assert "high (USB 2)" in out and "needs a USB 3" in out
    assert "no permission" in out and "udev rule" in out
    assert "usbfs memory limit: 16 MB" in out
    sensors = T.list_sensors(probe=False, ring_bytes=64 * 2**20)
    assert any("usbfs memory limit is 16 MB" in p for p in sensors[1].problems)


def test_sensor_blobs_split_for_session_writers(raw_dir):
    from legmocap.capture.kinect2.replay import split_sensor_blobs

    src = open_source(f"kinect2-raw:{raw_dir}", Config())
    sensor, blobs = split_sensor_blobs(src.sensor)
    assert set(blobs) >= {"kinect2_p0_tables", "kinect2_depth_params"}
    assert not any(isinstance(v, bytes) for v in sensor.extra.values())
    assert sensor.extra["kinect2_table_rows"] == "output"
