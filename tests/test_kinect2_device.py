"""Start/stop sequences and the live source against a fake Kinect v2."""

from __future__ import annotations

import numpy as np
import pytest

from legmocap.capture.kinect2 import protocol as P
from legmocap.capture.kinect2 import synthetic as S
from legmocap.capture.kinect2.decoder import sensor_intrinsics
from legmocap.capture.kinect2.device import Kinect2Device, open_kinect2_source
from legmocap.capture.kinect2.fake import FakeKinect
from legmocap.config import Config
from legmocap.errors import CaptureError
from legmocap.pipeline.sources import open_source
from legmocap.sensor import DepthSource

PAGE = P.CMD_READ_DATA_PAGE
STATUS = ("cmd", P.CMD_READ_STATUS, (0x090000,))
MODE_ON_64 = ("cmd", P.CMD_SET_MODE, (1, 0x00640064, 0, 0))
MODE_ON = ("cmd", P.CMD_SET_MODE, (1, 0, 0, 0))
MODE_OFF = ("cmd", P.CMD_SET_MODE, (0, 0, 0, 0))

# libfreenect2.cpp startStreams (891-985), with two not-ready status polls
GOLDEN_START = [
    ("cmd", P.CMD_READ_FIRMWARE_VERSIONS, ()),
    ("cmd", P.CMD_READ_HARDWARE_INFO, ()),
    ("cmd", PAGE, (1,)),
    ("cmd", PAGE, (3,)),
    ("cmd", PAGE, (2,)),
    ("cmd", PAGE, (4,)),
    MODE_ON_64,
    MODE_OFF,
    STATUS,
    STATUS,
    STATUS,
    ("cmd", P.CMD_INIT_STREAMS, ()),
    ("alt", 1, 1),
    STATUS,
    ("cmd", P.CMD_SET_STREAMING, (1,)),
]
# libfreenect2.cpp stop (987-1028)
GOLDEN_STOP = [
    ("alt", 1, 0),
    MODE_ON_64,
    MODE_OFF,
    ("cmd", P.CMD_STOP, ()),
    ("cmd", P.CMD_SET_STREAMING, (0,)),
    MODE_ON,
    MODE_OFF,
    MODE_ON,
    MODE_OFF,
]
GOLDEN_CLOSE = GOLDEN_STOP + [MODE_ON_64, MODE_OFF]


def started(fake: FakeKinect) -> Kinect2Device:
    dev = Kinect2Device(fake, sleep=lambda s: None)
    dev.open()
    dev.start()
    return dev


def test_open_start_stop_close_follow_libfreenect2():
    fake = FakeKinect()
    dev = Kinect2Device(fake, sleep=lambda s: None)
    dev.open()
    controls = [e[1] for e in fake.log if e[0] == "control"]
    assert controls == [
        "SET_ISOCH_DELAY",
        "SET_FEATURE U1_ENABLE",
        "SET_FEATURE U2_ENABLE",
        "SET_SEL",
        "SET_FEATURE FUNCTION_SUSPEND",
    ]
    assert ("alt", 1, 0) in fake.log
    fake.log.clear()
    dev.start()
    assert fake.commands() == GOLDEN_START
    assert fake.log[0] == ("control", "SET_FEATURE FUNCTION_SUSPEND", 0, 0x0000)
    assert dev.serial == "031084540347" and dev.firmware == "2.3.3913.0"
    assert set(dev.blobs) == {
        "kinect2_firmware",
        "kinect2_hardware_info",
        "kinect2_serial",
        "kinect2_depth_params",
        "kinect2_p0_tables",
        "kinect2_color_params",
    }
    fake.log.clear()
    dev.stop()
    assert fake.commands() == GOLDEN_STOP
    assert fake.log[-1] == ("control", "SET_FEATURE FUNCTION_SUSPEND", 0, 0x0300)
    fake.log.clear()
    dev.close()
    assert fake.commands() == [MODE_ON_64, MODE_OFF]
    assert fake.closed


def test_sequence_numbers_increase_by_one():
    fake = FakeKinect()
    dev = started(fake)
    dev.stop()
    assert dev.channel.next_sequence() == len(GOLDEN_START) - 1 + len(GOLDEN_STOP) - 1


def test_stall_during_start_is_retried():
    fake = FakeKinect(stall_once={P.CMD_INIT_STREAMS})
    started(fake)
    assert fake.halts_cleared == [0x02, 0x81]
    assert fake.streaming


@pytest.mark.parametrize(
    "fault",
    [
        {"premature": {P.CMD_READ_HARDWARE_INFO}},
        {"wrong_sequence": {P.CMD_SET_MODE: 999}},
        {"timeout": {P.CMD_INIT_STREAMS}},
    ],
)
def test_start_faults_raise_capture_errors(fault):
    fake = FakeKinect(**fault)
    dev = Kinect2Device(fake, sleep=lambda s: None)
    dev.open()
    with pytest.raises(CaptureError):
        dev.start()
    dev.close()
    assert fake.closed


def test_refused_iso_interface_explains_bandwidth():
    fake = FakeKinect(refuse_alt1=True)
    dev = Kinect2Device(fake, sleep=lambda s: None)
    dev.open()
    with pytest.raises(CaptureError, match="USB 3 host controller"):
        dev.start()
    fake.log.clear()
    dev.close()  # a half-started sensor still gets the stop sequence
    assert fake.commands()[: len(GOLDEN_STOP)] == GOLDEN_STOP


def test_status_never_ready_is_bounded():
    fake = FakeKinect(not_ready_polls=10**6)
    dev = Kinect2Device(fake, sleep=lambda s: None, status_polls=5)
    dev.open()
    dev.start()
    assert fake.commands().count(STATUS) == 5 + 1


def test_stop_attempts_every_step_and_reports_the_first_failure():
    fake = FakeKinect(timeout={P.CMD_STOP})
    dev = started(fake)
    fake.log.clear()
    with pytest.raises(CaptureError, match="stop sequence"):
        dev.stop()
    assert fake.commands() == GOLDEN_STOP
    assert fake.log[-1][1] == "SET_FEATURE FUNCTION_SUSPEND"


# --------------------------------------------------------------------------- live source


@pytest.fixture(scope="module")
def raw_frames():
    p0 = S.synthetic_p0_tables(0)
    cam = sensor_intrinsics(S.EXAMPLE_DEPTH_PARAMS)
    truth = S.plane_depth(cam, [0, 0, 1], 2000.0)
    return truth, [S.encode_raw_frame(truth, S.EXAMPLE_DEPTH_PARAMS, p0)] * 3


def test_live_source_decodes_and_stops(raw_frames):
    truth, frames = raw_frames
    fakes = []

    def factory():
        fakes.append(FakeKinect(frames=frames, skip_sequences={101}))
        return fakes[-1]

    src = open_source(
        "kinect2",
        Config(),
        transport_factory=factory,
        raw=True,
        device_options={"sleep": lambda s: None},
    )
    with src:
        assert isinstance(src, DepthSource)
        assert src.sensor.serial == "031084540347"
        assert len(src.sensor.extra["kinect2_p0_tables"]) == 1_302_572
        assert src.sensor.intrinsics.width == 512
        it = src.frames()
        got = [next(it) for _ in range(3)]
    fake = fakes[0]
    assert fake.commands()[-len(GOLDEN_CLOSE) :] == GOLDEN_CLOSE  # stop ran on exit
    assert [f.sequence for f in got] == [100, 102, 103]
    assert got[1].timestamp_s == pytest.approx(2 * 267 * 0.000125)
    assert got[0].raw == frames[0]
    assert got[0].depth.dtype == np.uint16
    valid = got[0].depth > 0
    assert np.median(np.abs(got[0].depth[valid] - truth[valid])) <= 1.0
    assert src.dropped_frames == 1


def test_ctrl_c_runs_the_stop_sequence(raw_frames):
    _, frames = raw_frames
    fake = FakeKinect(frames=frames)
    src = open_kinect2_source(
        None, Config(), transport_factory=lambda: fake, device_options={"sleep": lambda s: None}
    )
    with pytest.raises(KeyboardInterrupt), src:
        for _ in src.frames():
            raise KeyboardInterrupt
    assert fake.commands()[-len(GOLDEN_CLOSE) :] == GOLDEN_CLOSE
    assert fake.log[-1] == ("close",)


def test_stream_timeout_is_a_capture_error(raw_frames):
    fake = FakeKinect(frames=[])
    src = open_kinect2_source(
        None,
        Config(),
        transport_factory=lambda: fake,
        frame_timeout_s=0.01,
        device_options={"sleep": lambda s: None},
    )
    with pytest.raises(CaptureError, match="no depth frame"), src:
        list(src.frames())
    assert fake.closed


def test_failed_start_closes_the_sensor():
    fake = FakeKinect(premature={P.CMD_READ_DATA_PAGE})
    src = open_kinect2_source(
        None, Config(), transport_factory=lambda: fake, device_options={"sleep": lambda s: None}
    )
    with pytest.raises(CaptureError):
        src.__enter__()
    assert fake.closed


def test_capture_pipeline_records_a_fake_kinect_into_a_session(tmp_path, raw_frames):
    # integration with engineer B's capture pipeline and A's session file (contracts)
    capture = pytest.importorskip("legmocap.pipeline.capture")
    session_mod = pytest.importorskip("legmocap.formats.session")
    truth, frames = raw_frames
    summary = capture.capture_recording(
        tmp_path / "s.h5",
        "wall",
        Config(),
        source="kinect2",
        frames=3,
        source_options={
            "transport_factory": lambda: FakeKinect(frames=frames),
            "raw": True,
            "device_options": {"sleep": lambda s: None},
        },
    )
    assert summary.recording == "wall"
    with session_mod.open_session(tmp_path / "s.h5") as s:
        rec = s.recordings["wall"]
        assert rec.n_frames == 3
        assert s.sensor.serial == "031084540347"
        depth = rec.depth(0)
        valid = depth > 0
        assert np.median(np.abs(depth[valid] - truth[valid])) <= 1.0
        assert rec.raw(0) == frames[0]
        # the sensor's responses (P0 tables, parameters) are kept so the capture re-decodes
        blobs = s.sensor_blobs
        assert blobs and all(isinstance(v, bytes) and v for v in blobs.values())
