"""``legmocap track --workers N``: trials of one session in parallel equal a serial run."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.cli.main import cli
from legmocap.config import Config
from legmocap.formats.result_file import read_result
from legmocap.pipeline.model_build import build_model_file
from legmocap.pipeline.simulate import SimulationRequest, simulate_session
from legmocap.pipeline.track import track_session


@pytest.fixture(scope="module")
def two_trials(tmp_path_factory):
    d = tmp_path_factory.mktemp("par")
    cfg = Config()
    sim = simulate_session(
        d / "sim",
        SimulationRequest(
            motions=("flex90", "abduction"),
            level="clean",
            fps=15.0,
            seconds=0.3,
            background_frames=5,
        ),
        cfg,
    )
    model = build_model_file([sim.scan_ply], [sim.scan_pp], d / "model.h5", cfg)
    return d, sim.session, model


def test_workers_equal_serial(two_trials):
    d, session, model = two_trials
    serial = track_session(session, model, d / "serial.h5", Config())
    res = CliRunner().invoke(
        cli, ["track", str(session), "--model", str(model), "-o", str(d / "par.h5"),
              "--workers", "2"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "2 workers" in res.output
    a, b = read_result(serial), read_result(d / "par.h5")
    assert sorted(a.trials) == sorted(b.trials) == ["abduction", "flex90"]
    for name in a.trials:
        x, y = a.trials[name], b.trials[name]
        np.testing.assert_array_equal(x.q, y.q)
        np.testing.assert_array_equal(x.status, y.status)
        np.testing.assert_array_equal(x.angles_rad, y.angles_rad)
    assert not list(d.glob(".par.h5*")), "temporary files left behind"
