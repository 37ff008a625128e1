"""build_model on a synthetic labelled scan: scan pose, chain, frames, segmentation, checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from test_model_synth import LEFT_LEG, random_pose, synthetic_leg_scan

from legmocap.config import ModelConfig
from legmocap.errors import ModelBuildError
from legmocap.geometry.rotations import make_transform, rot_z, transform_points
from legmocap.kinematics.angles import angles_from_landmarks
from legmocap.kinematics.landmarks import JOINT_CENTRE_SEGMENT, LANDMARKS, joint_centres
from legmocap.models.articulated import SEGMENTS, forward_kinematics, marker_positions
from legmocap.models.build import build_model, scan_labels

CFG = ModelConfig()


@pytest.fixture(scope="module")
def scan():
    T = random_pose(np.random.default_rng(7))
    return synthetic_leg_scan(T_scan_canonical=T)


@pytest.fixture(scope="module")
def model(scan):
    points, normals, _, landmarks = scan
    return build_model(points, normals, landmarks, CFG, subject_id="S01")


def test_forward_kinematics_at_q_scan_reproduces_the_scan(model):
    poses = forward_kinematics(model, model.q_scan)
    for k, seg in enumerate(model.segments):
        np.testing.assert_allclose(poses[k], seg.T_scan_segment, atol=1e-12)


def test_markers_at_q_scan_are_the_scan_landmarks_and_centres(model, scan):
    _, _, _, landmarks = scan
    names, xyz = marker_positions(model, forward_kinematics(model, model.q_scan))
    truth = {**landmarks, **joint_centres(landmarks)}
    assert set(names) == set(LANDMARKS) | set(JOINT_CENTRE_SEGMENT)
    for name, x in zip(names, xyz, strict=True):
        np.testing.assert_allclose(x, truth[name], atol=1e-12)
    for centre, segment in JOINT_CENTRE_SEGMENT.items():
        assert centre in model.segment(segment).landmarks_m


def test_scan_pose_coordinates_are_the_reported_angles(model, scan):
    _, _, _, landmarks = scan
    angles = angles_from_landmarks(landmarks, use_given_centres=False)
    np.testing.assert_allclose(model.q_scan[6:11], angles, atol=1e-12)
    assert model.knee_ref_rad == pytest.approx(angles[3])
    assert model.ankle_ref_rad == pytest.approx(angles[4])


def test_segment_frames_are_right_handed_orthonormal(model):
    for seg in model.segments:
        r = seg.T_scan_segment[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    for name in ("knee_axis_thigh", "ankle_axis_shank"):
        assert np.linalg.norm(getattr(model, name)) == pytest.approx(1.0)


def test_origins_are_the_thesis_origins(model, scan):
    _, _, _, lm = scan
    jc = joint_centres(lm)
    expected = {
        "pelvis": 0.5 * (lm["RASI"] + lm["LASI"]),
        "thigh": 0.5 * (jc["RHJC"] + jc["RKJC"]),
        "shank": 0.5 * (jc["RKJC"] + jc["RAJC"]),
        "foot": 0.5 * (jc["RAJC"] + 0.5 * (lm["RMT1"] + lm["RMT5"])),
    }
    for seg in model.segments:
        np.testing.assert_allclose(seg.T_scan_segment[:3, 3], expected[seg.name], atol=1e-12)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(q=st.lists(st.floats(-1.5, 1.5, allow_nan=False), min_size=11, max_size=11).map(np.array))
def test_joint_constraints_hold_for_any_q(model, q):
    poses = forward_kinematics(model, q)
    pelvis, thigh, shank, foot = poses

    def world(T, x):
        return T[:3, :3] @ x + T[:3, 3]

    np.testing.assert_allclose(
        world(pelvis, model.hip_in_pelvis_m), world(thigh, model.hip_in_thigh_m), atol=1e-12
    )
    np.testing.assert_allclose(
        world(thigh, model.knee_in_thigh_m), world(shank, model.knee_in_shank_m), atol=1e-12
    )
    np.testing.assert_allclose(
        world(shank, model.ankle_in_shank_m), world(foot, model.ankle_in_foot_m), atol=1e-12
    )
    # hinges: the axis is the same line in both segments, and is the only relative motion
    knee_axis_world = thigh[:3, :3] @ model.knee_axis_thigh
    rel = thigh[:3, :3].T @ shank[:3, :3] @ model.R0_thigh_shank.T
    np.testing.assert_allclose(rel @ model.knee_axis_thigh, model.knee_axis_thigh, atol=1e-12)
    assert np.linalg.norm(knee_axis_world) == pytest.approx(1.0)
    rel = shank[:3, :3].T @ foot[:3, :3] @ model.R0_shank_foot.T
    np.testing.assert_allclose(rel @ model.ankle_axis_shank, model.ankle_axis_shank, atol=1e-12)
    for T in poses:
        r = T[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)


def test_hip_coordinates_are_the_hip_angles_for_any_q(model, rng):
    from legmocap.kinematics.angles import angles_from_frames

    q = np.tile(model.q_scan, (50, 1))
    q[:, 6:9] = rng.uniform(-1.0, 1.0, (50, 3))
    poses = forward_kinematics(model, q)
    frames = {name: poses[:, k, :3, :3] for k, name in enumerate(SEGMENTS)}
    np.testing.assert_allclose(angles_from_frames(frames)[:, :3], q[:, 6:9], atol=1e-9)


def test_segmentation_agrees_with_the_truth(scan):
    points, _, truth, landmarks = scan
    labels = scan_labels(points, landmarks, CFG)
    kept = labels >= 0
    agree = np.mean(labels[kept] == truth[kept])
    assert agree >= 0.95, agree
    assert not np.any(labels[truth == LEFT_LEG] == 1)  # the left leg is never the thigh
    assert 0.3 < kept.mean() < 0.9


def test_point_counts_are_sensible_and_points_stay_inside_their_cuts(model):
    counts = {s.name: len(s.points_m) for s in model.segments}
    assert all(c >= CFG.min_segment_points for c in counts.values())
    assert counts["thigh"] > max(counts["shank"], counts["foot"])  # the largest leg segment
    knee, ankle = CFG.knee_plane_margin_m, CFG.ankle_plane_margin_m
    for seg in model.segments:
        assert len(seg.cut_planes) >= 1
        for plane in seg.cut_planes:
            margin = {"thigh": knee, "shank": min(knee, ankle), "foot": ankle}.get(
                plane.neighbour, CFG.hip_plane_margin_m
            )
            beyond = seg.points_m @ plane.normal - plane.offset_m
            if seg.name == "pelvis" and plane.neighbour == "thigh":
                assert beyond.max() < 1e-9  # the transverse hip plane (margins: below)
            elif plane.neighbour in SEGMENTS:  # the margins are dropped on both sides
                assert beyond.max() < -0.5 * margin
            else:
                assert beyond.max() < 1e-9


def test_the_lateral_hip_plane_keeps_the_lateral_hip_with_the_pelvis(scan):
    """The oblique hip plane rises laterally; with ``hip_lateral_plane`` (the default) the
    transverse one keeps the lateral hip (what a sensor at the subject's side sees of the
    pelvis) with the pelvis, and the model's points stay inside their cuts."""
    points, normals, _, landmarks = scan
    cfg = dataclasses.replace(CFG, hip_lateral_plane=True)
    oblique = scan_labels(points, landmarks, dataclasses.replace(CFG, hip_lateral_plane=False))
    labels = scan_labels(points, landmarks, cfg)
    model = build_model(points, normals, landmarks, cfg)
    T = model.segment("pelvis").T_scan_segment
    local = transform_points(np.linalg.inv(T), points)  # pelvis frame: Y up, Z right
    hjc = transform_points(np.linalg.inv(T), joint_centres(landmarks)["RHJC"][None])[0]
    height = local[:, 1] - hjc[1]
    lateral_hip = (local[:, 2] > hjc[2] + 0.04) & (height > 0.06) & (height < 0.09)
    assert lateral_hip.sum() > 200
    assert np.mean(oblique[lateral_hip] == 0) < 0.1  # the thigh's margin
    assert np.all(labels[lateral_hip] == 0)
    # nothing else changes but the thigh's top and the groin below the transverse plane
    changed = labels != oblique
    assert np.all(local[changed, 1] > hjc[1] - CFG.hip_plane_margin_m - 0.01)
    # the pelvis is cut by the transverse plane only, the thigh by both (margins dropped)
    pelvis, thigh = model.segment("pelvis"), model.segment("thigh")
    assert [c.neighbour for c in pelvis.cut_planes] == ["thigh", "trunk"]
    assert [c.neighbour for c in thigh.cut_planes] == ["pelvis", "pelvis", "shank"]
    for seg in (pelvis, thigh, model.left_thigh):
        for c in seg.cut_planes:
            assert (seg.points_m @ c.normal - c.offset_m).max() < 1e-9
    for c in thigh.cut_planes[:2]:
        assert (thigh.points_m @ c.normal - c.offset_m).max() < -0.5 * CFG.hip_plane_margin_m
    # the pelvis lies above one of the thigh's two hip planes by the pelvis-side margin
    local = transform_points(
        np.linalg.inv(thigh.T_scan_segment) @ pelvis.T_scan_segment, pelvis.points_m
    )
    above = np.max([local @ c.normal - c.offset_m for c in thigh.cut_planes[:2]], axis=0)
    assert above.min() > 0.5 * CFG.hip_plane_pelvis_margin_m
    assert [c.neighbour for c in model.left_thigh.cut_planes] == ["pelvis", "left_shank", "pelvis"]


def test_hip_margin_on_the_pelvis_side_is_separate(scan):
    points, _, _, landmarks = scan
    narrow = dataclasses.replace(CFG, hip_plane_pelvis_margin_m=0.02)
    base = scan_labels(points, landmarks, CFG)
    labels = scan_labels(points, landmarks, narrow)
    np.testing.assert_array_equal(labels[labels != 0], base[labels != 0])  # the rest as is
    assert np.all(labels[base == 0] == 0)  # the pelvis only grows, toward the hip plane
    assert np.sum(labels == 0) > np.sum(base == 0)


def test_voxel_grid_spacing(model):
    for seg in model.segments:
        d, _ = cKDTree(seg.points_m).query(seg.points_m, k=2)
        # averaged voxels: no two points closer than a fraction of the voxel edge
        assert np.median(d[:, 1]) > 0.5 * CFG.voxel_size_m


@pytest.mark.parametrize("given_normals", [True, False])
def test_normals_point_outward(scan, given_normals):
    points, normals, _, landmarks = scan
    m = build_model(points, normals if given_normals else None, landmarks, CFG)
    tree = cKDTree(points)
    for seg in m.segments:
        world = transform_points(seg.T_scan_segment, seg.points_m)
        _, i = tree.query(world)
        n_world = seg.normals @ seg.T_scan_segment[:3, :3].T
        agree = np.mean(np.sum(n_world * normals[i], axis=1) > 0.5)
        assert agree > 0.9, (seg.name, agree)


def test_model_does_not_depend_on_the_scan_frame(scan):
    points, normals, _, landmarks = scan
    a = build_model(points, normals, landmarks, CFG)
    T = make_transform(rot_z(0.7), np.array([0.3, -1.0, 2.0]))
    moved = {k: transform_points(T, v[None])[0] for k, v in landmarks.items()}
    b = build_model(transform_points(T, points), normals @ T[:3, :3].T, moved, CFG)
    for sa, sb in zip(a.segments, b.segments, strict=True):
        assert abs(len(sa.points_m) - len(sb.points_m)) < 0.05 * len(sa.points_m)
        np.testing.assert_allclose(T @ sa.T_scan_segment, sb.T_scan_segment, atol=1e-9)
    np.testing.assert_allclose(a.q_scan[6:], b.q_scan[6:], atol=1e-9)
    np.testing.assert_allclose(a.hip_in_thigh_m, b.hip_in_thigh_m, atol=1e-9)


def test_navel_landmark_and_height_set_the_pelvis_top(scan):
    points, normals, _, landmarks = scan
    base = build_model(points, normals, landmarks, CFG)
    top = base.segment("pelvis").points_m[:, 1].max()
    assert top == pytest.approx(CFG.pelvis_top_above_asis_m, abs=0.004)
    lower = build_model(points, normals, landmarks, CFG, navel_height=0.02)
    assert lower.segment("pelvis").points_m[:, 1].max() == pytest.approx(0.02, abs=0.004)
    T = base.segment("pelvis").T_scan_segment
    local = transform_points(np.linalg.inv(T), points)
    near = np.flatnonzero((np.abs(local[:, 1] - 0.04) < 0.001) & (np.abs(local[:, 2]) < 0.02))
    navel = points[near[np.argmax(local[near, 0])]]
    with_navel = build_model(points, normals, {**landmarks, "NAVEL": navel}, CFG)
    assert with_navel.segment("pelvis").points_m[:, 1].max() == pytest.approx(0.04, abs=0.004)
    assert "NAVEL" in with_navel.segment("pelvis").landmarks_m
    assert with_navel.provenance["navel_cut"] == "NAVEL"


def test_rper_tilts_the_hip_plane(scan):
    points, normals, _, landmarks = scan
    T = build_model(points, normals, landmarks, CFG).segment("pelvis").T_scan_segment
    # RPER straight medial of RHJC: a plane through RHJC perpendicular to the pelvis Y axis
    hjc = joint_centres(landmarks)["RHJC"]
    rper = hjc - 0.08 * T[:3, 2]
    cfg = dataclasses.replace(CFG, max_landmark_distance_m=0.2)  # RPER here is inside
    m = build_model(points, normals, {**landmarks, "RPER": rper}, cfg)
    plane = next(p for p in m.segment("pelvis").cut_planes if p.neighbour == "thigh")
    np.testing.assert_allclose(plane.normal, [0, -1, 0], atol=1e-9)
    assert m.provenance["hip_plane"] == "RPER"


# ---- checks ---------------------------------------------------------------------------


def _moved(landmarks, name, delta):
    return {**landmarks, name: landmarks[name] + np.asarray(delta)}


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda lm, T: {k: v for k, v in lm.items() if k not in ("RANK", "RHEE")},
         ["missing", "RANK", "RHEE"]),
        (lambda lm, T: {**lm, "RKNM": lm["RKNE"] + 0.001}, ["RKNE", "RKNM", "duplicated", "mm"]),
        (lambda lm, T: _moved(lm, "RMT1", 0.1 * T[:3, 1]), ["RMT1", "from the scan surface", "mm"]),
        (lambda lm, T: {**lm, "RKNE": lm["RASI"] + 0.03 * T[:3, 1],
                        "RKNM": lm["LASI"] + 0.03 * T[:3, 1]}, ["knee above hip"]),
        (lambda lm, T: {**lm, "LASI": lm["RASI"] - 0.45 * T[:3, 2]}, ["RASI-LASI", "0.450 m"]),
        (lambda lm, T: {**lm, "RKNE": lm["RKNM"], "RKNM": lm["RKNE"]}, ["RKNE", "medial", "RKNM"]),
        (lambda lm, T: {**lm, "XYZ": lm["RASI"]}, ["unknown landmark", "XYZ"]),
        (lambda lm, T: {**lm, "RASI": np.array([np.nan, 0, 0])}, ["RASI", "finite"]),
    ],
)  # fmt: skip
def test_bad_landmarks_are_named_with_their_value(scan, change, words):
    points, normals, _, landmarks = scan
    T = build_model(points, normals, landmarks, CFG).segment("pelvis").T_scan_segment
    cfg = (
        dataclasses.replace(CFG, max_landmark_distance_m=1.0)
        if "knee above hip" in words or ("RASI-LASI" in words)
        else CFG
    )
    with pytest.raises(ModelBuildError) as info:
        build_model(points, normals, change(landmarks, T), cfg)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_segment_with_too_few_points_is_an_error(scan):
    points, normals, truth, landmarks = scan
    keep = truth != 3  # no foot in the scan
    lm = landmarks
    cfg = dataclasses.replace(CFG, max_landmark_distance_m=0.2)
    with pytest.raises(ModelBuildError, match="too few points.*foot has"):
        build_model(points[keep], normals[keep], lm, cfg)


def test_bad_point_arrays(scan):
    points, normals, _, landmarks = scan
    with pytest.raises(ModelBuildError, match="shape"):
        build_model(points[:, :2], None, landmarks, CFG)
    with pytest.raises(ModelBuildError, match="only"):
        build_model(points[:100], None, landmarks, CFG)
    with pytest.raises(ModelBuildError, match="normals"):
        build_model(points, normals[:-1], landmarks, CFG)


def test_left_thigh_is_the_other_legs_top_in_a_frame_at_the_mirrored_hip_centre(scan, model):
    points, _, labels, landmarks = scan
    left = model.left_thigh
    assert left is not None and len(left.points_m) >= CFG.min_segment_points
    T = left.T_scan_segment
    world = transform_points(T, left.points_m)
    _, i = cKDTree(points).query(world)
    assert np.mean(labels[i] == LEFT_LEG) > 0.98  # the scan's left leg, nothing else
    # frame: the pelvis's axes at LHJC, RHJC mirrored about the midsagittal plane
    pelvis = model.segments[0].T_scan_segment
    np.testing.assert_allclose(T[:3, :3], pelvis[:3, :3], atol=1e-12)
    rhjc = joint_centres(landmarks)["RHJC"]
    z = pelvis[:3, 2]
    mid_asis = 0.5 * (landmarks["RASI"] + landmarks["LASI"])
    lhjc = rhjc - 2 * np.dot(rhjc - mid_asis, z) * z
    np.testing.assert_allclose(T[:3, 3], lhjc, atol=1e-9)
    # bounded by the mirrored hip plane (toward the pelvis) and knee plane, and by the
    # transverse hip plane (its own mirror image), margins dropped
    assert [p.neighbour for p in left.cut_planes] == ["pelvis", "left_shank", "pelvis"]
    for plane in left.cut_planes:
        assert (left.points_m @ plane.normal - plane.offset_m).max() < -0.02
    # the left thigh changes nothing of the leg
    no_left = synthetic_leg_scan(T_scan_canonical=random_pose(np.random.default_rng(7)),
                                 with_left_leg=False)  # fmt: skip
    m2 = build_model(no_left[0], no_left[1], no_left[3], CFG)
    assert m2.left_thigh is None
    np.testing.assert_allclose(m2.q_scan, model.q_scan, atol=1e-9)
