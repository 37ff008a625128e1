"""``legmocap export`` through click's CliRunner and as a real subprocess."""

from __future__ import annotations

import subprocess
import sys

import pytest
from _export_fixtures import make_result
from click.testing import CliRunner

from legmocap.cli.main import cli


def test_cli_rejects_unknown_kind(tmp_path):
    fake = tmp_path / "r.h5"
    fake.write_bytes(b"")
    res = CliRunner().invoke(cli, ["export", str(fake), "-o", str(tmp_path / "o"),
                                   "--only", "trc,bogus"])  # fmt: skip
    assert res.exit_code == 1
    assert "legmocap: error: unknown export kind(s) bogus" in res.output
    assert not (tmp_path / "o").exists()


def test_cli_help_as_subprocess():
    out = subprocess.run([sys.executable, "-m", "legmocap", "export", "--help"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0
    assert "--only" in out.stdout and "--body-mass" in out.stdout


@pytest.fixture
def result_file(tmp_path):
    rf = pytest.importorskip("legmocap.formats.result_file")
    path = tmp_path / "result.h5"
    rf.write_result(path, make_result(n_frames=20, untracked=(3, 4), body_mass_kg=None))
    return path


def test_cli_exports_a_result_file(result_file, tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(
        cli, ["export", str(result_file), "-o", str(out), "--only", "trc,mot,angles",
              "--body-mass", "81"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "18 of 20 frames exported, 2 not tracked and left out" in res.output
    assert "81 kg, command line" in res.output
    assert {p.name for p in out.iterdir()} == {"walk.trc", "walk.mot", "walk_angles.csv",
                                               "export.json"}  # fmt: skip


def test_cli_export_subprocess(result_file, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "legmocap", "-q", "export", str(result_file), "-o", str(out),
         "--only", "trc,anybody"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert (out / "walk.trc").exists() and (out / "anybody" / "walk.c3d").exists()
    assert "configuration default" in proc.stdout
