"""legmocap report: the HTML page, its embedded images and the PNGs beside it."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from legmocap.analysis.report import Section, flatten, image_html, render_html, table_html
from legmocap.cli.main import cli

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_html_building_blocks() -> None:
    png = PNG_MAGIC + b"fake"
    img = image_html(png, 'a "quoted" alt', caption="Figure 1 <b>")
    assert base64.b64encode(png).decode() in img
    assert "&quot;quoted&quot;" in img and "Figure 1 &lt;b&gt;" in img
    t = table_html(["a", "b"], [["x<y", 1.23456], ["n", float("nan")]])
    assert "x&lt;y" in t and "1.235" in t and "–" in t
    assert flatten({"a": {"b": 1, "c": [1, 2]}}) == [("a.b", 1), ("a.c", "[1, 2]")]
    page = render_html("T & T", [Section("S", "<p>x</p>", children=(Section("C", "", 3),))])
    assert page.startswith("<!DOCTYPE html>") and "<h1>T &amp; T</h1>" in page
    assert "<h3>C</h3>" in page and "http" not in page  # no external resources


def _compare_cli():
    """The result-file helpers of test_compare_cli (skips until the result file exists)."""
    return pytest.importorskip("test_compare_cli")


def _embedded_pngs(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


@pytest.fixture(scope="module")
def result_with_session(tmp_path_factory) -> dict[str, Path]:
    """A 40-frame result and the session it names, with depth frames of the model."""
    from legmocap.formats.session import create_session
    from legmocap.sensor import DepthFrame, SensorInfo

    compare_cli = _compare_cli()
    tf = compare_cli.tf
    d = tmp_path_factory.mktemp("report")
    t, ang = compare_cli.movement(40)
    session = d / "session.h5"
    res = compare_cli.write_result(d / "result.h5", {"flex90": (t, ang)}, session=str(session))
    model, dense = tf.make_model(spacing_m=0.012)
    sensor = SensorInfo(model="simulated Kinect v2", serial="0", intrinsics=tf.INTRINSICS)
    with create_session(session, sensor, subject_id="S01") as s, s.add_recording("flex90") as rec:
        # depth only at the frames the report draws: first, largest knee flexion, last
        drawn = {0, int(np.argmax(ang[:, 3])), len(t) - 1}
        empty = np.zeros((tf.INTRINSICS.height, tf.INTRINSICS.width), np.uint16)
        for i, a in enumerate(ang):
            depth = empty
            if i in drawn:
                q = tf.pose(model, hip_deg=a[:3], knee_deg=a[3], ankle_deg=a[4])
                cloud = tf.render_cloud(model, dense, q, background_m=0.0)
                depth = np.round(1000 * cloud.depth_m).astype(np.uint16)
            rec.append(DepthFrame(depth=depth, timestamp_s=float(t[i]), sequence=i))
    mot = compare_cli.write_reference_mot(d / "flex90_truth.mot", t, ang + 1.0)
    return {"dir": d, "result": res, "mot": mot, "session": session}


def test_report_with_reference_and_session(result_with_session) -> None:
    f = result_with_session
    out = f["dir"] / "report.html"
    r = CliRunner().invoke(
        cli, ["report", str(f["result"]), "--reference", str(f["mot"]), "-o", str(out)],
        catch_exceptions=False,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    page = out.read_text()
    pngs = _embedded_pngs(page)
    assert len(pngs) == 3 and all(p.startswith(PNG_MAGIC) for p in pngs)
    for kind in ("angles", "fit", "model"):
        png = f["dir"] / f"report_flex90_{kind}.png"
        assert png.read_bytes().startswith(PNG_MAGIC)
        assert png.read_bytes() in pngs
    assert "Point cloud from" in page and str(f["session"]) in page
    assert "knee_flexion" in page and "Configuration" in page and "Provenance" in page
    assert "max_rmse_m" in page  # the configuration table
    assert "failed" in page and "reinitialised" in page.replace("re-initialised", "")


def test_report_without_reference_or_session(result_with_session, tmp_path: Path) -> None:
    from legmocap.pipeline.report import make_report

    compare_cli = _compare_cli()
    f = result_with_session
    t, ang = compare_cli.movement(40)
    res = compare_cli.write_result(
        tmp_path / "r.h5", {"a": (t, ang), "b": (t, ang)}, session="/nonexistent/s.h5"
    )
    out = make_report(res, tmp_path / "page.html")
    page = out.read_text()
    assert len(_embedded_pngs(page)) == 6  # two trials, three figures each
    assert "drawn alone" in page and "No reference given" in page
    assert sorted(p.name for p in tmp_path.glob("page_*.png")) == [
        "page_a_angles.png", "page_a_fit.png", "page_a_model.png",
        "page_b_angles.png", "page_b_fit.png", "page_b_model.png",
    ]  # fmt: skip
    r = CliRunner().invoke(cli, ["report", str(f["result"]), "-o", str(tmp_path / "no/x.html")])
    assert r.exit_code == 1 and "output folder does not exist" in r.output


def test_fit_quality_figure_draws_each_segments_coverage():
    import numpy as np

    from legmocap.analysis.plots import SEGMENT_COLOURS, plot_fit_quality

    t = np.arange(10) / 30
    cov = np.tile([0.4, 0.95, 0.9, 0.8], (10, 1))
    cov[3:6, 0] = np.nan  # too few pelvis points to test: a gap, not a zero
    fig = plot_fit_quality(t, np.full(10, 0.003), np.full(10, 0.85), ["tracked"] * 10,
                           min_inlier_ratio=0.5, segment_coverage=cov)  # fmt: skip
    labels = [line.get_label() for line in fig.axes[1].get_lines()]
    assert labels[:1] == ["all segments"] and set(SEGMENT_COLOURS) <= set(labels)
    plain = plot_fit_quality(t, np.full(10, 0.003), np.full(10, 0.85), ["tracked"] * 10)
    assert [line.get_label() for line in plain.axes[1].get_lines()] == ["inliers"]


def test_report_counts_frames_without_the_ankle(tmp_path: Path) -> None:
    import dataclasses

    from legmocap.formats.result_file import read_result, write_result
    from legmocap.pipeline.report import make_report

    compare_cli = _compare_cli()
    t, ang = compare_cli.movement(40)
    res = compare_cli.write_result(tmp_path / "r.h5", {"a": (t, ang)}, session="/none/s.h5")
    result = read_result(res)
    trial = result.trials["a"]
    seen = np.ones((40, 4), bool)
    seen[np.flatnonzero(trial.tracked)[10:13], 3] = False
    seen[np.flatnonzero(trial.tracked)[20:25], 0] = False
    seen[np.flatnonzero(trial.tracked)[30:32], 2:] = False
    trial = dataclasses.replace(trial, segment_observed=seen)
    write_result(res, dataclasses.replace(result, trials={"a": trial}))
    page = make_report(res, tmp_path / "page.html").read_text()
    assert "the ankle not measured in 5" in page
    assert "the hip rotation and knee not measured in 2" in page
    assert "the pelvis not seen in 5" in page


def test_report_shows_the_model_fit_and_warns_of_a_loose_segment(tmp_path: Path) -> None:
    import dataclasses

    from legmocap.formats.result_file import read_result, write_result
    from legmocap.pipeline.report import make_report

    compare_cli = _compare_cli()
    t, ang = compare_cli.movement(40)
    res = compare_cli.write_result(tmp_path / "r.h5", {"a": (t, ang)}, session="/none/s.h5")
    result = read_result(res)
    rms = np.tile([3.6e-3, 2.8e-3, 2.6e-3, 3.1e-3], (40, 1))
    trial = dataclasses.replace(result.trials["a"], segment_rmse_m=rms,
                                segment_observed=np.ones((40, 4), bool))  # fmt: skip
    write_result(res, dataclasses.replace(result, trials={"a": trial}))
    page = make_report(res, tmp_path / "good.html").read_text()
    assert "pelvis 3.6, thigh 2.8, shank 2.6, foot 3.1" in page
    assert "Warning:" not in page
    loose = rms.copy()
    loose[:, 3] = 7.0e-3
    trial = dataclasses.replace(trial, segment_rmse_m=loose)
    write_result(res, dataclasses.replace(result, trials={"a": trial}))
    page = make_report(res, tmp_path / "loose.html").read_text()
    assert "foot 7.0" in page
    assert "the foot fits far worse" in page and "RANK, RANM, RHEE, RMT1, RMT5" in page
