"""Writing simulated sessions, folders, scans and truth; the simulate CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import open3d as o3d
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.formats.landmarks import read_landmarks
from legmocap.formats.ply import read_scan
from legmocap.formats.recording_folder import read_recording_folder
from legmocap.formats.session import open_session
from legmocap.formats.sim_truth import read_scan_truth, read_trial_truth
from legmocap.kinematics.landmarks import LANDMARKS
from legmocap.pipeline.simulate import SimulationRequest, simulate_session


def test_session_with_scan_and_truth(tmp_path):
    req = SimulationRequest(
        motions=("kick", "kick"), level="realistic", fps=15.0, seconds=0.7, seed=4,
        background_frames=3, scan_recording_frames=2, scan_spacing_m=0.005,
    )  # fmt: skip
    out = simulate_session(tmp_path / "sim", req, Config())
    assert out.trials == ("kick", "kick_2")
    with open_session(out.session) as s:
        assert s.background is not None and s.background.n_frames == 3
        assert set(s.trials) == {"kick", "kick_2"}
        assert len(s.scans) == 1 and next(iter(s.scans.values())).n_frames == 2
        rec = s.trials["kick"]
        truth = read_trial_truth(tmp_path / "sim" / "truth" / "kick.npz")
        # the session holds the frames that were not dropped, at their nominal times
        kept = np.setdiff1d(np.arange(len(truth.times_s)), truth.dropped_frames)
        assert rec.n_frames == len(kept) >= 7
        np.testing.assert_allclose(rec.times_s, truth.times_s[kept])
        assert s.sensor.intrinsics.fx == 365.456
        assert s.body_mass_kg == 72.0
        for z in truth.zero_frames:
            assert not rec.depth(int(np.searchsorted(kept, z))).any()
    assert truth.landmarks_m.shape == (10, 11, 3) and truth.names == LANDMARKS
    scan = read_scan(out.scan_ply)
    st = read_scan_truth(tmp_path / "sim" / "truth" / "scan.npz")
    assert scan.normals is not None and len(st.segment_ids) == len(scan.points_m) > 5000
    assert st.camera_poses.shape == (2, 4, 4)
    placed = read_landmarks(out.scan_pp)
    err = [np.linalg.norm(placed[k] - st.landmarks_m[k]) for k in LANDMARKS]
    assert 0.0005 < np.mean(err) < 0.012  # a palpating person's error, about 5 mm
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        st.surface_vertices_m.astype(np.float32), st.surface_triangles.astype(np.uint32)
    )
    d = scene.compute_distance(o3d.core.Tensor(scan.points_m.astype(np.float32))).numpy()
    assert np.median(d) < 0.0015 and np.quantile(d, 0.99) < 0.006  # smoothed, noisy, close
    counts = np.bincount(st.segment_ids, minlength=5)
    assert np.all(counts[:4] > 400)


def test_folders_mode(tmp_path):
    req = SimulationRequest(motions=("stand",), level="clean", fps=30.0, seconds=0.2, folders=True,
                            background_frames=2, scan=False)  # fmt: skip
    out = simulate_session(tmp_path / "f", req, Config())
    assert out.session is None
    intr, times, frames = read_recording_folder(tmp_path / "f" / "stand")
    assert len(times) == 6 and intr.fx == 365.456
    d = next(iter(frames))
    assert d.dtype == np.uint16 and (d > 0).mean() > 0.9


def test_cli_simulate_in_process_and_errors(tmp_path):
    r = CliRunner().invoke(
        cli, ["simulate", "-o", str(tmp_path / "a"), "--motion", "still", "--level", "ideal",
              "--fps", "15", "--seconds", "0.3", "--body", "small", "--no-scan"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "session.h5" in r.output and (tmp_path / "a" / "truth" / "still.npz").exists()
    r = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path / "a")])
    assert r.exit_code == 1
    assert "legmocap: error:" in r.output and "not empty" in r.output


def test_cli_simulate_subprocess(tmp_path):
    out = tmp_path / "sub"
    p = subprocess.run(
        [sys.executable, "-m", "legmocap", "-q", "simulate", "-o", str(out), "--motion", "gait",
         "--fps", "15", "--seconds", "0.3", "--folders", "--level", "clean", "--no-scan"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert (out / "gait" / "depth.txt").exists() and (out / "background" / "depth.txt").exists()
    assert "simulated gait" in p.stdout
