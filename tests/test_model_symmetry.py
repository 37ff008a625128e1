"""The scan's midsagittal plane and the symmetrised pelvis landmarks (legmocap.models.symmetry)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from legmocap.config import ModelConfig
from legmocap.errors import ModelBuildError
from legmocap.geometry.rotations import rot_x, rot_y, unit
from legmocap.kinematics.landmarks import pelvis_frame
from legmocap.models.symmetry import (
    midsagittal_plane,
    pelvis_asymmetry,
    symmetrised_pelvis_landmarks,
)


def _ellipsoid(centre, axes, n, rng):
    """n points (n, 3) and outward normals on an ellipsoid."""
    d = unit(rng.standard_normal((n, 3)))
    p = d * axes
    return centre + p, unit(p / np.asarray(axes) ** 2)


def _body(rng):
    """A pelvis-like surface mirror-symmetric about z = 0 only (X forward, Y up, Z right):
    a trunk ellipsoid, two iliac crests in front, a buttock bulge behind and below."""
    parts = [
        _ellipsoid(np.zeros(3), (0.10, 0.16, 0.17), 30000, rng),
        _ellipsoid(np.array([0.06, 0.03, 0.11]), (0.04, 0.03, 0.03), 3000, rng),
        _ellipsoid(np.array([0.06, 0.03, -0.11]), (0.04, 0.03, 0.03), 3000, rng),
        _ellipsoid(np.array([-0.07, -0.06, 0.0]), (0.05, 0.06, 0.14), 6000, rng),
    ]
    return np.concatenate([p for p, _ in parts]), np.concatenate([n for _, n in parts])


TRUE_LANDMARKS = {
    "RASI": np.array([0.10, 0.03, 0.11]),
    "LASI": np.array([0.10, 0.03, -0.11]),
    "RPSI": np.array([-0.10, 0.05, 0.04]),
    "LPSI": np.array([-0.10, 0.05, -0.04]),
}


@pytest.fixture
def posed(rng):
    """The surface and landmarks turned (6 deg about X, -4 about Y) and moved."""
    pts, nrm = _body(rng)
    r = rot_y(np.radians(-4.0)) @ rot_x(np.radians(6.0))
    t = np.array([0.3, 0.9, -0.2])
    truth = {k: r @ v + t for k, v in TRUE_LANDMARKS.items()}
    normal = r @ np.array([0.0, 0.0, 1.0])
    return pts @ r.T + t, nrm @ r.T, truth, r, t, normal


def test_the_plane_is_found_from_misplaced_landmarks(posed):
    pts, nrm, truth, r, t, normal = posed
    placed = dict(truth)
    placed["RASI"] = truth["RASI"] + r @ np.array([0.0, 0.012, 0.0])  # 12 mm high
    placed["LPSI"] = truth["LPSI"] + r @ np.array([0.006, 0.0, 0.0])
    plane = midsagittal_plane(pts, pts, nrm, placed)
    assert np.degrees(np.arccos(plane.normal @ normal)) < 0.1
    assert abs(plane.offset_m - normal @ t) < 5e-4
    assert plane.turned_deg > 2.0  # it moved from the ASIS line's plane
    assert plane.rms_m < 1e-3 and plane.n_paired > 0.9 * len(pts)


def test_symmetrised_pairs_keep_the_symmetric_part_of_the_error(posed):
    pts, nrm, truth, r, t, normal = posed
    up = pelvis_frame(truth)[0][:, 1]
    placed = dict(truth)
    placed["RASI"] = truth["RASI"] + 0.012 * up
    plane = midsagittal_plane(pts, pts, nrm, placed)
    asym = pelvis_asymmetry(placed, plane)
    # 12 mm over a 220 mm ASIS distance, the right one higher
    assert asym.list_deg == pytest.approx(np.degrees(np.arctan2(0.012, 0.22)), abs=0.2)
    assert abs(asym.yaw_deg) < 0.2
    assert asym.mismatch_m["RASI"] == pytest.approx(0.012, abs=5e-4)
    out = symmetrised_pelvis_landmarks(placed, plane)
    np.testing.assert_allclose(out["LASI"], plane.reflect(out["RASI"]), atol=1e-12)
    # half the error stays on each side: both 6 mm high, the frame level again
    for name in ("RASI", "LASI"):
        np.testing.assert_allclose(out[name] - truth[name], 0.006 * up, atol=5e-4)
    # no list or yaw left: the frame's Z is the true one (the tilt of mid-ASIS 6 mm high stays)
    z = pelvis_frame(out)[0][:, 2]
    assert np.degrees(np.arccos(z @ pelvis_frame(truth)[0][:, 2])) < 0.1
    # a pair placed symmetrically stays where it was
    for name in ("RPSI", "LPSI"):
        np.testing.assert_allclose(out[name], placed[name], atol=5e-4)


def test_one_side_missing_is_an_error(posed):
    pts, nrm, truth, _, t, normal = posed
    right = pts @ normal > normal @ t + 0.03
    with pytest.raises(ModelBuildError, match="both sides"):
        midsagittal_plane(pts[right], pts[right], nrm[right], truth)


scan_module = pytest.importorskip("legmocap.simulate.scan")


@pytest.fixture(scope="module")
def small_scan():
    """The small body's realistic scan at the benchmark's seed 0, whose palpated ASIS and
    PSIS list the pelvis frame -2.7 deg, yaw it -1.2 and tilt it 4.3."""
    from legmocap.simulate.body import build_body
    from legmocap.simulate.effects import effects_preset

    return scan_module.simulate_scan(build_body("small"), effects_preset("realistic"), seed=0)


def _model_pelvis_frame(model):
    seg = model.segments[0]
    T = seg.T_scan_segment
    lm = {k: T[:3, :3] @ v + T[:3, 3] for k, v in seg.landmarks_m.items()}
    return pelvis_frame(lm)[0]


def _turn_deg(a, b):
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _placed_errors_deg(scan):
    """The placed ASIS and PSIS's pelvis frame against the true one, deg: (list, yaw) as the
    build reports them (the frame's Z, RASI - LASI, rising and going anterior) and the
    tilt (the turn about the true Z)."""
    truth = pelvis_frame(scan.truth.landmarks_m)[0]
    placed = pelvis_frame(scan.placed_landmarks)[0]
    zx, zy, zz = truth.T @ placed[:, 2]
    x = truth.T @ placed[:, 0]
    tilt = np.degrees(np.arctan2(x[1], x[0]))
    return np.degrees(np.arctan2(zy, zz)), np.degrees(np.arctan2(zx, zz)), tilt


def test_a_symmetrised_model_has_the_true_pelvis_frame(small_scan):
    from legmocap.models.build import build_model

    scan = small_scan
    truth = pelvis_frame(scan.truth.landmarks_m)[0]
    placed = build_model(scan.points_m, scan.normals, scan.placed_landmarks, ModelConfig())
    cfg = dataclasses.replace(ModelConfig(), symmetric_pelvis_landmarks=True)
    sym = build_model(scan.points_m, scan.normals, scan.placed_landmarks, cfg)
    list_deg, yaw_deg, tilt_deg = _placed_errors_deg(scan)
    assert max(abs(list_deg), abs(yaw_deg)) > 2.5  # this draw's placement: list -2.7 deg
    assert _turn_deg(_model_pelvis_frame(placed), truth) > 3.0
    # the list and yaw go (the frame's Z back on the true one); the tilt's error stays
    z_err = np.degrees(np.arccos(_model_pelvis_frame(sym)[:, 2] @ truth[:, 2]))
    assert z_err < 0.3
    assert _turn_deg(_model_pelvis_frame(sym), truth) == pytest.approx(abs(tilt_deg), abs=0.3)
    warn = placed.provenance["pelvis_symmetry"]["warning"]
    found = re.search(r"list the pelvis frame ([+-][\d.]+) deg and yaw it ([+-][\d.]+)", warn)
    # measured against the scan's midsagittal plane, not the true one: within 0.25 deg
    assert float(found.group(1)) == pytest.approx(list_deg, abs=0.25)
    assert float(found.group(2)) == pytest.approx(yaw_deg, abs=0.25)
    assert "symmetric_pelvis_landmarks = true" in warn
    entry = sym.provenance["pelvis_symmetry"]
    assert entry["symmetrised"] and "warning" not in entry
    assert entry["shift_mm"]["RASI"] == pytest.approx(entry["shift_mm"]["LASI"])
    # every other landmark is the placed one
    knee = sym.segments[1]
    T = knee.T_scan_segment
    np.testing.assert_allclose(T[:3, :3] @ knee.landmarks_m["RKNE"] + T[:3, 3],
                               scan.placed_landmarks["RKNE"], atol=1e-9)  # fmt: skip
    # the segmentation is the placed landmarks': the same surfaces, in the scan frame
    pairs = zip(placed.segments + (placed.left_thigh,), sym.segments + (sym.left_thigh,),
                strict=True)  # fmt: skip
    for a, b in pairs:
        assert len(a.points_m) == len(b.points_m), a.name
        Ta, Tb = a.T_scan_segment, b.T_scan_segment
        np.testing.assert_allclose(a.points_m @ Ta[:3, :3].T + Ta[:3, 3],
                                   b.points_m @ Tb[:3, :3].T + Tb[:3, 3], atol=1e-9)  # fmt: skip
    # while the hip joint is the symmetrised landmarks' (Harrington et al.'s regression)
    hip = [m.segments[0].T_scan_segment[:3, :3] @ m.hip_in_pelvis_m
           + m.segments[0].T_scan_segment[:3, 3] for m in (placed, sym)]  # fmt: skip
    assert np.linalg.norm(hip[0] - hip[1]) > 1e-4


def test_the_check_can_be_switched_off(small_scan):
    from legmocap.models.build import build_model

    cfg = dataclasses.replace(ModelConfig(), max_pelvis_frame_asymmetry_deg=0.0)
    m = build_model(small_scan.points_m, small_scan.normals, small_scan.placed_landmarks, cfg)
    assert "pelvis_symmetry" not in m.provenance


def test_model_build_warns_and_symmetrises_on_request(small_scan, tmp_path):
    from click.testing import CliRunner

    from legmocap.cli.main import cli
    from legmocap.formats.landmarks import write_landmarks_csv
    from legmocap.formats.ply import write_ply

    scan = write_ply(tmp_path / "scan.ply", small_scan.points_m, small_scan.normals)
    marks = write_landmarks_csv(tmp_path / "marks.csv", small_scan.placed_landmarks)
    list_deg = _placed_errors_deg(small_scan)[0]
    run = CliRunner().invoke(cli, ["model", "build", str(scan), "-l", str(marks),
                                   "-o", str(tmp_path / "placed.h5")])  # fmt: skip
    assert run.exit_code == 0, run.output
    found = re.search(r"warning: the pelvis landmarks list the pelvis frame ([+-][\d.]+) deg",
                      run.stderr)  # fmt: skip
    assert found and float(found.group(1)) == pytest.approx(list_deg, abs=0.25)
    assert "pelvis landmarks: as placed" in run.stdout
    config = tmp_path / "sym.toml"
    config.write_text("[model]\nsymmetric_pelvis_landmarks = true\n")
    run = CliRunner().invoke(cli, ["--config", str(config), "model", "build", str(scan), "-l",
                                   str(marks), "-o", str(tmp_path / "sym.h5")])  # fmt: skip
    assert run.exit_code == 0, run.output
    assert "warning" not in run.stderr
    assert "pelvis landmarks: made mirror images; the placed ones list" in run.stdout


def test_a_scan_of_one_side_only_fails_with_the_option_and_skips_the_check_without():
    from test_model_synth import synthetic_leg_scan

    from legmocap.models.build import build_model

    pts, nrm, _, lm = synthetic_leg_scan(with_left_leg=False)
    near_left = np.min([np.linalg.norm(pts - lm[k], axis=1) for k in ("LASI", "LPSI")], axis=0)
    keep = (pts[:, 2] > 0.0) | (near_left < 0.03)  # the right half, and the left landmarks
    pts, nrm = pts[keep], nrm[keep]
    m = build_model(pts, nrm, lm, ModelConfig())
    assert "both sides" in m.provenance["pelvis_symmetry"]["not_found"]
    cfg = dataclasses.replace(ModelConfig(), symmetric_pelvis_landmarks=True)
    with pytest.raises(ModelBuildError, match="both sides of the pelvis"):
        build_model(pts, nrm, lm, cfg)


def test_the_model_warning_is_printed_once_by_track():
    import click
    import click.testing

    from legmocap.cli.track_cmd import _print_summaries
    from legmocap.pipeline.track import TrialSummary

    text = "the pelvis landmarks list the pelvis frame +3.6 deg"
    runs = [TrialSummary(n, 10, 10, 0, 0, 0, 20.0, model_warnings=(text,)) for n in "ab"]

    @click.command()
    def show() -> None:
        _print_summaries(runs)

    out = click.testing.CliRunner().invoke(show, [])
    assert out.stderr.count(f"warning: model: {text}") == 1


@pytest.mark.slow
def test_a_listed_pelvis_is_reported_by_build_track_info_and_report(tmp_path):
    """The small body's realistic scan (its ASIS list the frame 3.6 deg): ``model build``
    warns, and so do ``track``, ``info`` on the result and the report."""
    from click.testing import CliRunner

    from legmocap.cli.main import cli

    runner = CliRunner()
    sim = tmp_path / "sim"
    args = ["--motion", "still", "--seconds", "0.3", "--body", "small", "--level", "realistic"]
    res = runner.invoke(cli, ["-q", "simulate", "-o", str(sim), *args])
    assert res.exit_code == 0, res.output
    model, result = tmp_path / "model.h5", tmp_path / "result.h5"
    res = runner.invoke(cli, ["-q", "model", "build", str(sim / "scan.ply"), "-l",
                              str(sim / "scan.pp"), "-o", str(model)])  # fmt: skip
    assert res.exit_code == 0 and "warning: the pelvis landmarks list" in res.stderr
    res = runner.invoke(cli, ["-q", "track", str(sim / "session.h5"), "--model", str(model),
                              "-o", str(result)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert res.stderr.count("warning: model: the pelvis landmarks list") == 1
    res = runner.invoke(cli, ["info", str(result)])
    assert "warning: model: the pelvis landmarks list" in res.stdout
    res = runner.invoke(cli, ["report", str(result), "-o", str(tmp_path / "report.html")])
    assert res.exit_code == 0, res.output
    assert (
        "Warning (model):</strong> the pelvis landmarks list"
        in (tmp_path / "report.html").read_text()
    )
