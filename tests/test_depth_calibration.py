"""The sensor's depth offset from a wall: estimate, correction in frame processing, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import Config, PreprocessConfig, load_config
from legmocap.errors import FormatError
from legmocap.pipeline.simulate import SimulationRequest, simulate_session
from legmocap.preprocess.depth_calibration import depth_offset_from_wall
from legmocap.preprocess.processor import FrameProcessor
from legmocap.simulate.body import build_body
from legmocap.simulate.effects import effects_preset
from legmocap.simulate.simulator import TrialSimulator


def _background(level: str, n: int = 4, **effects) -> TrialSimulator:
    sim = TrialSimulator(build_body("medium"), None, fps=15.0, duration_s=n / 15,
                         effects=effects_preset(level, **effects), seed=1)  # fmt: skip
    return sim


def test_offset_of_the_simulated_sensor_is_found():
    clean = _background("clean")
    frames = np.stack([clean.render(i) for i in range(len(clean))])
    cal = depth_offset_from_wall(frames, clean.intrinsics, clean.wall_distance_m)
    assert abs(cal.offset_m) < 0.0005
    assert cal.plane_rms_m < 0.003 and 4.0 < cal.wall_tilt_deg < 6.0  # the camera tilts 5 deg
    biased = _background("clean", depth_offset=True)
    frames = np.stack([biased.render(i) for i in range(len(biased))])
    cal = depth_offset_from_wall(frames, biased.intrinsics, biased.wall_distance_m)
    fx = biased.effects
    z = biased.wall_distance_m
    expected = fx.offset_m + fx.wiggle_amplitude_m * np.sin(2 * np.pi * z / fx.wiggle_period_m)
    assert cal.offset_m == pytest.approx(expected, abs=0.0005)


def test_processing_subtracts_the_offset_from_every_reading():
    sim = TrialSimulator(build_body("medium"), "flex90", fps=15.0, duration_s=0.2,
                         effects=effects_preset("clean"), seed=2)  # fmt: skip
    bg = _background("clean", n=2)
    background = np.stack([bg.render(i) for i in range(len(bg))])
    depth = sim.render(1)
    plain = FrameProcessor(sim.intrinsics, background, PreprocessConfig(outlier_removal=False,
                           voxel_size_m=1e-6))  # fmt: skip
    shifted = FrameProcessor(sim.intrinsics, background, PreprocessConfig(
        outlier_removal=False, voxel_size_m=1e-6, depth_offset_m=0.02))  # fmt: skip
    a, b = plain.process(depth, 0.0), shifted.process(depth, 0.0)
    # the background test is on the readings; only pixels at the floor margin may differ
    # (the floor plane is refitted from the corrected background)
    both = a.foreground & b.foreground
    assert (a.foreground ^ b.foreground).sum() < 0.01 * both.sum()
    za = np.zeros(a.foreground.shape)
    zb = np.zeros(a.foreground.shape)
    za[a.foreground] = a.points_m[:, 2]  # points in pixel order (no outlier removal, no voxels)
    zb[b.foreground] = b.points_m[:, 2]
    np.testing.assert_allclose(zb[both], za[both] - 0.02, atol=1e-6)
    seen = a.depth_m > 0
    np.testing.assert_allclose(b.depth_m[seen], a.depth_m[seen] - 0.02, atol=1e-6)
    assert np.all(b.depth_m[~seen] == 0)
    # the floor is fitted to the corrected background: each point moved along its ray
    fa, fb = plain.floor_plane, shifted.floor_plane
    assert np.degrees(np.arccos(fa[:3] @ fb[:3])) < 0.5
    assert 0 < abs(fb[3] - fa[3]) < 0.02


def test_bad_walls_and_distances_are_clear_errors():
    clean = _background("clean", n=1)
    frame = clean.render(0)
    with pytest.raises(FormatError, match="check the distance"):
        depth_offset_from_wall(frame, clean.intrinsics, clean.wall_distance_m + 0.5)
    with pytest.raises(FormatError, match="positive"):
        depth_offset_from_wall(frame, clean.intrinsics, -1.0)
    empty = np.zeros_like(frame)
    with pytest.raises(FormatError, match="aim the sensor at a wall"):
        depth_offset_from_wall(empty, clean.intrinsics, 2.8)
    steps = frame.copy()
    steps[:, ::2] = (steps[:, ::2] * 0.8).astype(frame.dtype)  # not a plane
    with pytest.raises(FormatError, match="not a flat wall"):
        depth_offset_from_wall(steps, clean.intrinsics, 2.8)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    req = SimulationRequest(motions=("still",), level="clean", fps=15.0, seconds=0.2,
                            background_frames=3, scan=False,
                            effects_overrides={"depth_offset": True})  # fmt: skip
    out = simulate_session(tmp_path_factory.mktemp("cal") / "sim", req, Config())
    meta = json.loads(out.manifest.read_text())
    return out.session, meta["wall_distance_m"]


def test_cli_writes_the_offset_into_a_config_keeping_other_values(session, tmp_path):
    path, wall_m = session
    cfg = tmp_path / "lab.toml"
    cfg.write_text("[track]\nmax_iterations = 12\n")
    r = CliRunner().invoke(cli, ["calibrate-depth", str(path), "--wall-distance-m",
                                 f"{wall_m:.3f}", "-o", str(cfg)])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "depth offset: +6." in r.output  # 8 mm offset, -1.9 mm wiggle at 2.8 m
    loaded = load_config(cfg)
    assert loaded.track.max_iterations == 12
    assert 0.0055 < loaded.preprocess.depth_offset_m < 0.0068


def test_cli_errors_are_one_line_and_write_nothing(session, tmp_path):
    path, wall_m = session
    out = tmp_path / "depth.toml"
    r = CliRunner().invoke(cli, ["calibrate-depth", str(path), "--wall-distance-m", "1.0",
                                 "-o", str(out)])  # fmt: skip
    assert r.exit_code == 1 and r.output.count("\n") == 1 and "check the distance" in r.output
    assert not out.exists()
    r = CliRunner().invoke(cli, ["calibrate-depth", str(tmp_path / "nope.h5"),
                                 "--wall-distance-m", "2.8"])  # fmt: skip
    assert r.exit_code == 1 and r.output.startswith("legmocap: error:")
