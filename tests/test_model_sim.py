"""Models built from the simulator's scans against its truth (legmocap.simulate.scan)."""

from __future__ import annotations

import numpy as np
import pytest

from legmocap.config import ModelConfig
from legmocap.models.articulated import SEGMENTS
from legmocap.models.build import build_model, scan_labels

scan_module = pytest.importorskip("legmocap.simulate.scan")


@pytest.fixture(scope="module", params=["ideal", "realistic"])
def simulated(request):
    from legmocap.simulate.body import build_body
    from legmocap.simulate.effects import effects_preset

    body = build_body("medium")
    scan = scan_module.simulate_scan(body, effects_preset(request.param), seed=3)
    return request.param, scan


def _joint_centres(model):
    out = {}
    for seg in model.segments:
        T = seg.T_scan_segment
        for name in ("RHJC", "RKJC", "RAJC"):
            if name in seg.landmarks_m:
                out[name] = T[:3, :3] @ seg.landmarks_m[name] + T[:3, 3]
    return out


def test_joint_centres_against_the_truth(simulated):
    level, scan = simulated
    model = build_model(scan.points_m, scan.normals, scan.placed_landmarks, ModelConfig())
    jc = _joint_centres(model)
    # exact landmarks give the exact centres; placed ones (palpation error, 4 mm sigma per
    # tangent axis) move them by about that much (RHJC: a regression of four landmarks)
    tol = 1e-6 if level == "ideal" else 0.015
    for name, truth in scan.truth.joint_centres_m.items():
        assert np.linalg.norm(jc[name] - truth) < tol, (name, jc[name], truth)
    for seg in model.segments:
        r = seg.T_scan_segment[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_segmentation_agrees_with_the_simulator(simulated):
    _, scan = simulated
    labels = scan_labels(scan.points_m, scan.placed_landmarks, ModelConfig())
    truth = scan.truth.segment_ids
    kept = labels >= 0
    agree = float(np.mean(labels[kept] == truth[kept]))
    assert agree >= 0.95, agree
    # every segment keeps a sensible share of the scan's points of that segment
    for k, name in enumerate(SEGMENTS):
        share = np.sum((labels == k) & (truth == k)) / np.sum(truth == k)
        assert 0.2 < share < 0.95, (name, share)


def test_point_counts_are_sensible(simulated):
    _, scan = simulated
    model = build_model(scan.points_m, scan.normals, scan.placed_landmarks, ModelConfig())
    counts = {s.name: len(s.points_m) for s in model.segments}
    assert all(1000 < c < 50_000 for c in counts.values()), counts
    assert counts["thigh"] > counts["shank"] > counts["foot"], counts


def test_a_mesh_scan_is_sampled_on_its_triangles(tmp_path):
    from legmocap.formats.landmarks import write_pp
    from legmocap.formats.model_file import read_model
    from legmocap.formats.ply import write_ply
    from legmocap.pipeline.model_build import build_model_file
    from legmocap.simulate.body import build_body

    body = build_body("medium")  # a closed triangle mesh, vertices 1-2 cm apart
    write_ply(tmp_path / "mesh.ply", body.vertices_m, triangles=body.triangles)
    write_pp(tmp_path / "mesh.pp", body.landmarks_m)
    model = read_model(build_model_file(tmp_path / "mesh.ply", tmp_path / "mesh.pp",
                                        tmp_path / "m.h5"))  # fmt: skip
    counts = [len(s.points_m) for s in model.segments]
    assert min(counts) > 3000, counts
    for name, truth in body.joint_centres_m.items():
        np.testing.assert_allclose(_joint_centres(model)[name], truth, atol=1e-6)
