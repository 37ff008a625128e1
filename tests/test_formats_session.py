"""Session file: round trips, validation of bad files, append safety, SIGKILL crash safety."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from legmocap.errors import FormatError
from legmocap.formats.session import (
    append_to_session,
    create_session,
    open_session,
    recover_session,
)
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.sensor import DepthFrame, SensorInfo

SMALL = CameraIntrinsics(16, 12, 10.0, 11.0, 7.5, 5.5, (0.1, -0.2, 0.001, 0.002, 0.05), 1000.0)
SENSOR = SensorInfo("simulated Kinect v2", "SIM-1", SMALL, firmware="1.2", extra={"a": [1, 2]})


def _frames(n: int, seed: int = 0, ir: bool = False, raw: bool = False) -> list[DepthFrame]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(
            DepthFrame(
                depth=rng.integers(0, 65535, (SMALL.height, SMALL.width), dtype=np.uint16),
                timestamp_s=i / 30.0,
                sequence=100 + i,
                ir=rng.random((SMALL.height, SMALL.width), dtype=np.float32) if ir else None,
                raw=rng.bytes(int(rng.integers(0, 50))) if raw else None,
            )
        )
    return out


def _session(path: Path, **recordings: list[DepthFrame]) -> Path:
    with create_session(path, SENSOR, subject_id="S01", notes="n", body_mass_kg=72.5) as s:
        for name, frames in recordings.items():
            kind = "background" if name == "background" else "trial"
            with s.add_recording(name, kind=kind, fps=30.0) as rec:
                for f in frames:
                    rec.append(f)
    return path


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    n=st.integers(0, 4),
    with_ir=st.booleans(),
    with_raw=st.booleans(),
    level=st.integers(0, 9),
    seed=st.integers(0, 2**31),
    mass=st.none() | st.floats(1, 300),
    dts=st.lists(st.floats(1e-4, 1.0), min_size=4, max_size=4),
)
def test_round_trip(h, w, n, with_ir, with_raw, level, seed, mass, dts):
    rng = np.random.default_rng(seed)
    k = CameraIntrinsics(w, h, 5.0, 6.0, w / 2, h / 2, (0.0, 0.1, 0.0, 0.0, 0.0), 5000.0)
    times = np.cumsum(dts)[:n]
    frames = [
        DepthFrame(
            depth=rng.integers(0, 65536, (h, w), dtype=np.uint16),
            timestamp_s=float(times[i]),
            sequence=i,
            ir=rng.random((h, w), dtype=np.float32) if with_ir else None,
            raw=rng.bytes(int(rng.integers(0, 20))) if with_raw else None,
        )
        for i in range(n)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.h5"
        with create_session(
            path, SensorInfo("m", "s", k), subject_id="x", body_mass_kg=mass,
            compression_level=level,
        ) as s:  # fmt: skip
            with s.add_recording("t", fps=15.0, with_ir=with_ir, with_raw=with_raw) as rec:
                for f in frames:
                    rec.append(f)
        with open_session(path) as s:
            assert s.closed_cleanly and not s.warnings
            assert s.sensor.intrinsics == k
            assert s.body_mass_kg == (None if mass is None else pytest.approx(mass))
            rec = s.trials["t"]
            assert rec.n_frames == n and rec.complete and rec.fps == 15.0
            assert rec.read_depth().shape == (n, h, w)
            np.testing.assert_array_equal(rec.times_s, times)
            for i, (a, b) in enumerate(zip(rec.iter_frames(), frames, strict=True)):
                np.testing.assert_array_equal(a.depth, b.depth)
                np.testing.assert_array_equal(rec.depth(i), b.depth)
                assert a.sequence == b.sequence
                if with_ir:
                    np.testing.assert_array_equal(a.ir, b.ir)
                assert a.raw == (b.raw if with_raw else None)
            assert rec.verify()


def test_full_session_contents(tmp_path):
    path = tmp_path / "s.h5"
    with create_session(path, SENSOR, subject_id="S01", notes="hello", body_mass_kg=70) as s:
        with s.add_recording("background", kind="background", fps=30) as rec:
            for f in _frames(3):
                rec.append(f)
        s.add_sensor_blob("p0_tables", b"\x00\x01\x02")
        with s.add_recording("scan1", kind="scan", fps=30) as rec:
            rec.append(_frames(1)[0])
        with s.add_recording("walk", fps=30, with_ir=True, with_raw=True) as rec:
            rec.attrs["dropped_frames"] = 2
            for f in _frames(4, ir=True, raw=True):
                rec.append(f)
    with open_session(path) as s:
        assert s.sensor == SENSOR
        assert (s.subject_id, s.notes, s.body_mass_kg) == ("S01", "hello", 70.0)
        assert s.background.name == "background" and s.background.n_frames == 3
        assert list(s.trials) == ["walk"] and list(s.scans) == ["scan1"]
        assert s.sensor_blobs == {"p0_tables": b"\x00\x01\x02"}
        assert s.trials["walk"].attrs["dropped_frames"] == 2
        assert s.trials["walk"].raw(1) == _frames(4, ir=True, raw=True)[1].raw
    with h5py.File(path, "r") as f:
        assert f.attrs["legmocap_kind"] == "session" and f.attrs["format_version"] == 1
        d = f[W + "depth"]
        assert d.chunks == (1, 12, 16) and d.compression == "gzip" and d.dtype == np.uint16


def test_writer_rejects_bad_input(tmp_path):
    path = _session(tmp_path / "s.h5", background=_frames(2))
    with append_to_session(path) as s:
        with pytest.raises(FormatError, match="exists already"):
            s.add_recording("background", kind="trial")
        with pytest.raises(FormatError, match="background recording already"):
            s.add_recording("bg2", kind="background")
        with pytest.raises(FormatError, match="invalid recording name"):
            s.add_recording("a/b")
        with pytest.raises(FormatError, match="kind"):
            s.add_recording("x", kind="movie")
        with s.add_recording("t", discard_on_error=True) as rec:
            with pytest.raises(FormatError, match="uint16"):
                rec.append(DepthFrame(np.zeros((12, 16), np.int32), 0.0, 0))
            with pytest.raises(FormatError, match="shape"):
                rec.append(DepthFrame(np.zeros((16, 12), np.uint16), 0.0, 0))
            rec.append(DepthFrame(np.zeros((12, 16), np.uint16), 1.0, 0))
            with pytest.raises(FormatError, match="not after"):
                rec.append(DepthFrame(np.zeros((12, 16), np.uint16), 1.0, 1))
    with pytest.raises(FormatError, match="exists already"):
        create_session(path, SENSOR)


def test_append_never_touches_existing_recordings(tmp_path):
    path = _session(tmp_path / "s.h5", background=_frames(3), walk=_frames(5, seed=1))
    with open_session(path) as s:
        before = {
            n: (r.read_depth(), r.times_s.copy(), dict(r.attrs)) for n, r in s.recordings.items()
        }
    with append_to_session(path) as s:
        with s.add_recording("run", fps=15) as rec:
            for f in _frames(2, seed=2):
                rec.append(f)
        with pytest.raises(RuntimeError), s.add_recording("broken", discard_on_error=True) as rec:
            rec.append(_frames(1)[0])
            raise RuntimeError("source failed")
        with pytest.raises(RuntimeError), s.add_recording("stopped") as rec:
            rec.append(_frames(1)[0])
            raise RuntimeError("sensor unplugged")
        with pytest.raises(KeyboardInterrupt), s.add_recording("ctrl_c") as rec:
            rec.append(_frames(1)[0])
            raise KeyboardInterrupt
    with open_session(path) as s:
        assert set(s.recordings) == {"background", "walk", "run", "stopped", "ctrl_c"}
        assert s.recordings["ctrl_c"].complete
        assert s.recordings["ctrl_c"].attrs["stopped_by"] == "interrupt"
        for name, (depth, times, attrs) in before.items():
            r = s.recordings[name]
            np.testing.assert_array_equal(r.read_depth(), depth)
            np.testing.assert_array_equal(r.times_s, times)
            assert dict(r.attrs) == attrs and r.verify()
        stopped = s.recordings["stopped"]
        assert not stopped.complete and stopped.n_frames == 1 and "unplugged" in stopped.error
        assert any("incomplete" in w for w in s.warnings)


W, I = "recordings/walk/", "sensor/depth_intrinsics"


def _mutate(path: Path, fn) -> Path:
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


def _replace(name: str, data: np.ndarray):
    def fn(f):
        attrs = dict(f[name].attrs)
        del f[name]
        f.create_dataset(name, data=data)
        f[name].attrs.update(attrs)

    return fn


@pytest.mark.parametrize(
    ("mutation", "message"),
    [  # mutation of a valid file, expected message
        (lambda f: f.attrs.__setitem__("format_version", 7), "unknown session format version 7"),
        (lambda f: f.attrs.__setitem__("legmocap_kind", "model"), "model file, not a session"),
        (lambda f: f.attrs.__delitem__("legmocap_kind"), "not a legmocap file"),
        (lambda f: f.__delitem__("sensor"), "missing group /sensor"),
        (lambda f: f.__delitem__(W + "times_s"), "missing dataset /recordings/walk/times_s"),
        (_replace(W + "depth", np.zeros((3, 12, 16), np.int16)), "dtype int16"),
        (_replace(W + "depth", np.zeros((3, 12, 15), np.uint16)), r"shape \(3, 12, 15\)"),
        (_replace(W + "times_s", np.array([0.0, 0.2, 0.1])), "not increasing at frame 2"),
        (_replace(W + "times_s", np.array([0.0, 0.1])), "frame count mismatch"),
        (lambda f: f[I].attrs.__setitem__("distortion", [1.0]), "distortion"),
        (lambda f: f[W].attrs.__delitem__("kind"), "lacks attribute 'kind'"),
    ],
)  # fmt: skip
def test_reader_reports_what_is_wrong(tmp_path, mutation, message):
    path = _mutate(_session(tmp_path / "s.h5", walk=_frames(3)), mutation)
    with pytest.raises(FormatError, match=message) as info:
        open_session(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_reader_rejects_non_session_files(tmp_path):
    text = tmp_path / "a.h5"
    text.write_text("hello")
    with pytest.raises(FormatError, match="not an HDF5 file"):
        open_session(text)
    with pytest.raises(FormatError, match="not found"):
        open_session(tmp_path / "missing.h5")


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from legmocap.formats.session import create_session
    from legmocap.geometry.camera import CameraIntrinsics
    from legmocap.sensor import DepthFrame, SensorInfo
    k = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    with create_session(sys.argv[1], SensorInfo("sim", "1", k), subject_id="crash") as s:
        with s.add_recording("background", kind="background") as rec:
            for i in range(3):
                rec.append(DepthFrame(np.full((48, 64), 7, np.uint16), i / 30, i))
        with s.add_recording("trial", fps=100.0) as rec:
            i = 0
            while True:
                rec.append(DepthFrame(np.full((48, 64), i, np.uint16), i / 100, i))
                print(i, time.monotonic(), flush=True)
                i += 1
                time.sleep(0.01)
                if sys.argv[2] == "stall" and i == 60:
                    print("stall", time.monotonic(), flush=True)
                    time.sleep(60)  # the source stops delivering; the writer just waits
    """
)


@pytest.mark.parametrize("mode", ["streaming", "stall"])
def test_sigkill_mid_write_leaves_earlier_frames_readable(tmp_path, mode):
    """Kill a real writer process with SIGKILL while it streams (or while its source has
    stalled after 60 frames): every frame written more than a second before is readable."""
    path = tmp_path / "crash.h5"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path), mode], stdout=subprocess.PIPE, text=True
    )
    written: list[tuple[int, float]] = []
    try:
        start = None
        for line in proc.stdout:
            i, t = line.split()
            if i == "stall":
                time.sleep(1.1)
                break
            written.append((int(i), float(t)))
            start = start or float(t)
            if float(t) - start > 1.6:
                break
    finally:
        kill_time = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    # every frame written more than a second before the kill must be readable
    must_have = max(i for i, t in written if t < kill_time - 1.0) + 1
    with open_session(path) as s:
        assert not s.closed_cleanly
        assert any("not closed cleanly" in w for w in s.warnings)
        assert s.subject_id == "crash" and s.background.complete and s.background.verify()
        trial = s.trials["trial"]
        n = trial.n_frames
        assert not trial.complete
        if mode == "stall":
            assert n == must_have == 60
        assert must_have <= trial.n_frames <= len(written) + 1
        for i in range(trial.n_frames):
            assert np.all(trial.depth(i) == i)
        np.testing.assert_allclose(trial.times_s, np.arange(trial.n_frames) / 100)
    with pytest.raises(FormatError, match="not closed cleanly"):
        append_to_session(path)
    from legmocap.pipeline.info import describe_file

    text = describe_file(path)
    assert "INCOMPLETE" in text and "not closed cleanly" in text
    # a clean copy that can be appended to, with the same frames
    fixed = recover_session(path, tmp_path / "fixed.h5")
    with open_session(fixed) as s:
        assert s.closed_cleanly and s.background.verify()
        trial = s.trials["trial"]
        assert not trial.complete and trial.n_frames == n and "recovered_utc" in trial.attrs
        assert np.all(trial.depth(n - 1) == n - 1)
    with append_to_session(fixed) as s, s.add_recording("again") as rec:
        rec.append(DepthFrame(np.zeros((48, 64), np.uint16), 0.0, 0))
