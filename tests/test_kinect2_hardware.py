"""Tests that need a real Kinect v2 (``pytest -m hardware``; skipped by default).

``LEGMOCAP_KINECT2_RAW=FOLDER`` also checks a raw recording of a flat wall made with
``legmocap devices --record-raw`` (docs/kinect2-first-contact.md).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from legmocap.config import Config

pytestmark = pytest.mark.hardware


@pytest.fixture(scope="module")
def sensor():
    from legmocap.capture.kinect2.transport import list_sensors

    sensors = list_sensors(probe=True)
    if not sensors:
        pytest.skip("no Kinect v2 connected")
    return sensors[0]


def test_sensor_is_usable(sensor):
    assert sensor.usable, sensor.problems
    assert sensor.speed >= 4
    assert sensor.serial and sensor.firmware


def test_record_two_seconds_of_raw_frames(sensor, tmp_path):
    from legmocap.capture.kinect2.first_contact import record_raw
    from legmocap.capture.kinect2.replay import list_raw_frames, read_raw_blobs

    summary = record_raw(tmp_path / "raw", seconds=2.0, serial=sensor.serial)
    assert summary.frames >= 50
    assert summary.dropped_frames <= 0.05 * summary.frames
    blobs = read_raw_blobs(tmp_path / "raw")
    assert len(blobs["kinect2_p0_tables"]) >= 1_302_572
    assert len(list_raw_frames(tmp_path / "raw")) == summary.frames


def test_live_source_streams_decoded_frames(sensor):
    from legmocap.pipeline.sources import open_source

    with open_source(f"kinect2:{sensor.serial}", Config(), raw=True) as src:
        frames = []
        for frame in src.frames():
            frames.append(frame)
            if len(frames) == 60:
                break
    times = np.array([f.timestamp_s for f in frames])
    assert 25 < (len(times) - 1) / (times[-1] - times[0]) < 32
    assert np.mean([(f.depth > 0).mean() for f in frames]) > 0.3
    assert frames[0].raw is not None and len(frames[0].raw) == 2_984_960


@pytest.mark.skipif(not os.environ.get("LEGMOCAP_KINECT2_RAW"), reason="no raw wall folder")
def test_recorded_wall_is_flat():
    from legmocap.capture.kinect2.first_contact import check_flat_wall

    report = check_flat_wall(os.environ["LEGMOCAP_KINECT2_RAW"])
    best = report.flattest
    assert best.valid_fraction > 0.9
    assert best.rms_mm < 0.01 * best.distance_mm
