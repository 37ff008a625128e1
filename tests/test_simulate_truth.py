"""The simulator's ground truth: angles, landmarks on the surface, joint centres, bodies."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from legmocap.kinematics.landmarks import LANDMARKS, harrington_rhjc
from legmocap.simulate.body import BODY_SIZES, BONES, build_body
from legmocap.simulate.motions import MOTIONS, motion_times, pose_track
from legmocap.simulate.rig import bone_poses, landmark_positions, skin_vertices
from legmocap.simulate.simulator import TrialSimulator


@pytest.fixture(scope="module")
def body():
    return build_body("medium")


def _distance(vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(vertices.astype(np.float32), triangles.astype(np.uint32))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


@pytest.mark.parametrize("motion", sorted(MOTIONS))
def test_angles_from_truth_landmarks_equal_commanded(body, motion):
    sim = TrialSimulator(body, motion, fps=15.0)
    truth = sim.truth()
    assert truth.angles_deg.shape == (len(sim), 5)
    np.testing.assert_allclose(truth.angles_deg, truth.commanded_angles_deg, atol=1e-6)
    # RHJC is the Harrington centre of the truth landmarks in every frame
    lm = {n: truth.landmarks_m[:, k] for k, n in enumerate(truth.names)}
    np.testing.assert_allclose(harrington_rhjc(lm), truth.joint_centres_m[:, 0], atol=1e-9)
    np.testing.assert_allclose(
        truth.joint_centres_m[:, 1], 0.5 * (lm["RKNE"] + lm["RKNM"]), atol=1e-9
    )
    # q: pelvis origin is mid-ASIS; joint coordinates are the commanded angles
    np.testing.assert_allclose(truth.q[:, :3], 0.5 * (lm["RASI"] + lm["LASI"]), atol=1e-9)
    np.testing.assert_allclose(np.degrees(truth.q[:, 6:]), truth.commanded_angles_deg, atol=1e-9)
    r = truth.segment_poses[..., :3, :3]
    np.testing.assert_allclose(
        r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-9
    )
    assert np.all(np.linalg.det(r) > 0.999)


def test_thesis_motion_reaches_90_degrees(body):
    t = motion_times(4.0, 30.0)
    a = np.degrees(pose_track("flex90", t, body).angles_rad)
    assert a[:, 0].max() == pytest.approx(90.0, abs=0.1)
    assert a[:, 3].max() == pytest.approx(90.0, abs=0.1)
    assert abs(a[0, 0] - a[-1, 0]) < 1e-6  # returns to the standing pose


def test_gait_feet_touch_but_never_enter_the_floor(body):
    """The stance foot carries the body: the lowest point of the feet stays at its standing
    height (4 mm, the sole's rounding) in every frame, heel or toes; no foot goes below."""
    track = pose_track("gait", motion_times(2.2, 30.0), body)
    feet = np.isin(body.part, [body.part_names.index(p) for p in ("right_foot", "left_foot")])
    low = [skin_vertices(body, p)[feet, 1].min() for p in bone_poses(body, track)]
    rest_low = body.vertices_m[feet, 1].min()
    np.testing.assert_allclose(low, rest_low, atol=1e-6)


def test_landmarks_sit_on_the_surface(body):
    v, tri = body.vertices_m, body.triangles
    rest = np.stack([body.landmarks_m[n] for n in LANDMARKS])
    assert _distance(v, tri, rest).max() < 1e-4
    # moving with their bones they stay on the skinned skin (sub-mm at the hinges)
    times = np.array([0.0, 1.5, 2.0])
    track = pose_track("flex90", times, body)
    poses = bone_poses(body, track)
    lm = landmark_positions(body, poses)
    for k in range(len(times)):
        posed = skin_vertices(body, poses[k])
        d = _distance(posed, tri, np.stack([lm[n][k] for n in LANDMARKS]))
        assert d.max() < 1.5e-3, dict(zip(LANDMARKS, d.round(4), strict=True))


@pytest.mark.parametrize("size", sorted(BODY_SIZES))
def test_body_sizes_are_closed_and_anthropometric(size):
    b = build_body(size)
    h = b.size.height_m
    # every part is a closed surface: each undirected edge is shared by exactly 2 triangles
    for k, name in enumerate(b.part_names):
        t = b.triangles[b.part[b.triangles[:, 0]] == k]
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        _, counts = np.unique(e, axis=0, return_counts=True)
        assert np.all(counts == 2), name
    np.testing.assert_allclose(b.weights.sum(axis=1), 1.0, atol=1e-12)
    jc = b.joint_centres_m
    assert np.linalg.norm(jc["RHJC"] - jc["RKJC"]) == pytest.approx(0.2425 * h, rel=0.02)
    assert np.linalg.norm(jc["RKJC"] - jc["RAJC"]) == pytest.approx(0.2493 * h, rel=0.02)
    pw = np.linalg.norm(b.landmarks_m["RASI"] - b.landmarks_m["LASI"])
    assert 0.15 < pw < 0.40
    assert b.landmarks_m["RKNE"][2] > b.landmarks_m["RKNM"][2]  # lateral is +Z (right)
    assert len(b.vertices_m) < 40000
    assert b.T_body_bone.shape == (len(BONES), 4, 4)


def test_truth_file_scores_like_the_shared_sample(tmp_path, shared, body):
    """The truth file has sample.npz's keys, and the independent ISB code of ../shared gives
    the same angles from its landmarks."""
    import importlib.util

    from legmocap.formats.sim_truth import write_trial_truth

    spec = importlib.util.spec_from_file_location("isb", shared / "data" / "isb.py")
    isb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(isb)
    sim = TrialSimulator(body, "rotation", fps=15.0)
    path = write_trial_truth(tmp_path / "t.npz", sim.truth())
    with np.load(shared / "data" / "truth" / "sample.npz") as ref, np.load(path) as ours:
        assert set(ref.files) <= set(ours.files)
        names = [str(n) for n in ours["names"]] + [str(n) for n in ours["jc_names"]]
        markers = np.concatenate([ours["landmarks"], ours["joint_centres"]], axis=1)
        angles = isb.angles(isb.as_dict(names, markers))  # degrees
        np.testing.assert_allclose(angles, ours["angles"], atol=1e-6)


@pytest.mark.parametrize("size", ["small", "large"])
def test_exact_angles_for_other_sizes(size):
    truth = TrialSimulator(size, "flex90", fps=15.0).truth()
    np.testing.assert_allclose(truth.angles_deg, truth.commanded_angles_deg, atol=1e-6)


def test_landmarks_lie_on_the_outer_surface_of_the_scan(body):
    """No landmark is hidden inside another part: each has a scan point (outer surface only,
    4 mm spacing) within 6 mm."""
    from scipy.spatial import cKDTree

    from legmocap.simulate.effects import effects_preset
    from legmocap.simulate.scan import simulate_scan

    scan = simulate_scan(body, effects_preset("clean"), spacing_m=0.004)
    d, _ = cKDTree(scan.points_m).query(np.stack(list(body.landmarks_m.values())))
    assert d.max() < 0.006, dict(zip(body.landmarks_m, d.round(4), strict=True))
    # the scan holds pelvis, thigh, shank and foot points in sensible proportions
    counts = np.bincount(scan.truth.segment_ids, minlength=5)
    assert counts[1] > counts[3] and counts[2] > counts[3] > 0 and counts[0] > 0
