"""Where the sensor stood (``kinematics.placement``, ``pipeline.placement_check``) and the
simulator's ``--camera``: the warnings of ``legmocap track`` and the report."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.track_cmd import _print_summaries
from legmocap.config import Config
from legmocap.errors import SimulationError
from legmocap.formats.result_file import read_result
from legmocap.geometry.rotations import make_transform, rot_y
from legmocap.kinematics.placement import SensorPlacement, sensor_placement
from legmocap.pipeline.placement_check import placement_text, placement_warnings, trial_placement
from legmocap.pipeline.simulate import SimulationRequest
from legmocap.pipeline.track import TrialSummary


def test_placement_is_the_camera_in_the_lab_frame_relative_to_the_hip():
    # a camera 1.5 m to the right of the hip, 0.2 m in front, 0.8 m high; the lab frame
    # turned 30 deg about its vertical against the camera's axes
    camera_lab = np.array([0.25, 0.8, 1.6])
    hip_lab = np.array([0.05, 0.9, 0.1])
    T_lab_camera = make_transform(rot_y(np.radians(30.0)), camera_lab)
    hip_camera = np.linalg.inv(T_lab_camera) @ np.r_[hip_lab, 1.0]
    hips = np.tile(hip_camera[:3], (12, 1))
    hips[0] = np.nan  # an untracked frame
    tracked = np.ones(12, bool)
    tracked[0] = False
    p = sensor_placement(T_lab_camera, hips, tracked)
    assert p.lateral_m == pytest.approx(1.5) and p.forward_m == pytest.approx(0.2)
    assert p.height_m == pytest.approx(0.8)
    assert p.distance_m == pytest.approx(np.linalg.norm(camera_lab - hip_lab))
    assert p.azimuth_deg == pytest.approx(np.degrees(np.arctan2(0.2, 1.5)))
    assert sensor_placement(T_lab_camera, hips, np.zeros(12, bool)) is None


def _placed(distance_m: float, azimuth_deg: float) -> SensorPlacement:
    a = np.radians(azimuth_deg)
    return SensorPlacement(distance_m, distance_m * np.cos(a), distance_m * np.sin(a), 0.76,
                           azimuth_deg)  # fmt: skip


def test_warnings_where_the_simulated_trials_tracked_worse():
    assert placement_warnings(_placed(1.54, 4.8)) == ()  # the protocol's place
    assert placement_warnings(_placed(1.58, 14.1)) == ()  # in front: as good
    assert placement_warnings(None) == ()
    (far,) = placement_warnings(_placed(1.94, 3.7))
    assert "1.94 m from the right hip" in far and "nearer" in far
    (near,) = placement_warnings(_placed(1.15, 6.9))
    assert "1.15 m" in near and "back" in near
    (behind,) = placement_warnings(_placed(1.55, -8.7))
    assert "9 deg behind" in behind
    assert len(placement_warnings(_placed(2.24, -9.0))) == 2
    assert "not been validated" in placement_warnings(_placed(1.6, 30.0))[0]
    assert placement_text(_placed(1.54, 4.8)) == (
        "1.54 m from the right hip, 5 deg in front of the side view, 0.76 m high"
    )


def test_track_prints_the_placement_warnings(capsys):
    texts = placement_warnings(_placed(2.24, -9.0))
    summary = TrialSummary("gait", 31, 30, 0, 0, 1, 20.0, placement_warnings=texts)
    _print_summaries([summary])
    err = capsys.readouterr().err
    assert err.count("warning: trial gait: the sensor stood") == 2
    _print_summaries([dataclasses.replace(summary, placement_warnings=())])
    assert "warning" not in capsys.readouterr().err


def test_simulated_camera_place_is_checked_and_used():
    assert SimulationRequest().camera_pose() is None
    T = SimulationRequest(camera=(2.3, 0.75, -0.3, 5.0)).camera_pose()
    assert np.allclose(T[:3, 3], [-0.3, 0.75, 2.3])
    for bad in ((0.2, 0.75, 0.0, 5.0), (1.6, 3.0, 0.0, 5.0), (1.6, 0.75, 3.0, 5.0),
                (1.6, 0.75, 0.0, 60.0)):  # fmt: skip
        with pytest.raises(SimulationError):
            SimulationRequest(camera=bad).camera_pose()


@pytest.mark.slow
def test_a_far_sensor_behind_the_subject_is_reported_end_to_end(tmp_path):
    """Simulated with ``--camera 2.3 0.75 -0.3 5``, built and tracked with the real tracker:
    the placement read from the result is the simulated one, and ``track`` warns twice."""
    from legmocap.cli.main import cli

    runner = CliRunner()
    sim = tmp_path / "sim"
    camera = ["--camera", "2.3", "0.75", "-0.3", "5"]
    res = runner.invoke(cli, ["-q", "simulate", "-o", str(sim), "--motion", "still",
                              "--seconds", "0.4", *camera])  # fmt: skip
    assert res.exit_code == 0, res.output
    model, result = tmp_path / "model.h5", tmp_path / "result.h5"
    res = runner.invoke(cli, ["-q", "model", "build", str(sim / "scan.ply"), "-l",
                              str(sim / "scan.pp"), "-o", str(model)])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["-q", "track", str(sim / "session.h5"), "--model", str(model),
                              "-o", str(result)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "the sensor stood 2.2" in res.output and "deg behind the side view" in res.output
    p = trial_placement(read_result(result).trials["still"])
    # the simulated camera: 2.3 m right of the midline, 0.3 m behind the body's origin
    assert 2.15 < p.distance_m < 2.3 and -12 < p.azimuth_deg < -6
    assert p.height_m == pytest.approx(0.75, abs=0.03)
    assert Config().track.filter_cutoff_hz == 2.0
    assert "low-pass" not in res.output  # a stationary trial: nothing for the filter to take
