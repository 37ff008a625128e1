"""Rendered depth: plane noise statistics (Fankhauser 2015), agreement with the mesh, effects."""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import pytest

from legmocap.geometry.camera import KINECT_V2_DEPTH
from legmocap.geometry.rotations import make_transform, rot_y
from legmocap.simulate import noise
from legmocap.simulate.body import build_body
from legmocap.simulate.effects import EFFECT_SWITCHES, effects_preset
from legmocap.simulate.render import Room
from legmocap.simulate.scan import simulate_scan
from legmocap.simulate.simulator import TrialSimulator

INTR = KINECT_V2_DEPTH


@pytest.fixture(scope="module")
def body():
    return build_body("medium")


def _wall_camera(distance_m: float, yaw_deg: float = 0.0) -> np.ndarray:
    """T_body_camera looking at the wall (z = -1.2), high above the floor so that only the
    wall is seen, the optical axis meeting it at ``distance_m`` under ``yaw_deg``."""
    r = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]) @ rot_y(np.radians(yaw_deg))
    return make_transform(r, np.array([0.0, 50.0, -1.2 + distance_m * np.cos(np.radians(yaw_deg))]))


@pytest.mark.parametrize(
    ("distance_m", "yaw_deg"), [(1.0, 0.0), (2.0, 0.0), (3.0, 0.0), (2.0, 60.0)]
)
def test_plane_noise_matches_fankhauser(distance_m, yaw_deg):
    fx = effects_preset("ideal", axial_noise=True)
    sim = TrialSimulator(
        "small", None, fps=30.0, duration_s=0.2, effects=fx, seed=3,
        T_body_camera=_wall_camera(distance_m, yaw_deg), room=Room(),
    )  # fmt: skip
    truth = sim.render_geometry(0)
    theta = noise.incidence_angle(truth.normals, sim._unit_rays())
    sl = (slice(162, 262), slice(206, 306))
    z_true = truth.z_m[sl]
    sigma = noise.axial_sigma_m(z_true, theta[sl])
    err = np.concatenate([(sim.render(i)[sl] / 1000.0 - z_true).ravel() for i in range(len(sim))])
    expected = np.sqrt(np.mean(sigma**2) + 1e-6 / 12)  # + 1 mm quantisation
    assert abs(err.mean()) < 0.1 * expected + 5e-5
    assert err.std() == pytest.approx(expected, rel=0.05)
    if yaw_deg == 0:
        # the formula's value facing the camera: 1.3 / 1.7 / 2.7 mm at 1 / 2 / 3 m
        assert np.median(sigma) * 1000 == pytest.approx(
            {1.0: 1.3, 2.0: 1.7, 3.0: 2.7}[distance_m], abs=0.06
        )


def test_rendered_subject_agrees_with_the_mesh(body):
    sim = TrialSimulator(body, "flex90", effects=effects_preset("ideal"), fps=15.0)
    for i in (0, 24):
        depth = sim.render(i)
        ren = sim._renderer(float(sim.times_s[i]))
        label = sim.render_geometry(i).label
        pts = INTR.depth_to_points(depth, mask=(label >= 0) & (label <= 4))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            ren.vertices_camera.astype(np.float32), body.triangles.astype(np.uint32)
        )
        d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        assert len(pts) > 5000
        assert np.quantile(d, 0.999) < 1e-3
        assert d.max() < 2e-3


def _frame_of(sim: TrialSimulator, i: int) -> np.ndarray:
    return sim.render(i).astype(np.int32)


@pytest.mark.parametrize("switch", EFFECT_SWITCHES)
def test_each_effect_changes_the_output(body, switch):
    base = effects_preset("clean", **{switch: False})
    on = dataclasses.replace(base, **{switch: True})
    kw = {"fps": 15.0, "seed": 5}
    if switch in ("scan_tissue_mismatch", "scan_fusion_smoothing", "landmark_error"):
        a = simulate_scan(body, base, seed=1, spacing_m=0.008)
        b = simulate_scan(body, on, seed=1, spacing_m=0.008)
        if switch == "landmark_error":
            diff = max(
                np.linalg.norm(a.placed_landmarks[k] - b.placed_landmarks[k])
                for k in a.placed_landmarks
            )
            assert 1e-4 < diff < 0.03
        else:
            assert len(a.points_m) != len(b.points_m) or not np.allclose(a.points_m, b.points_m)
        return
    if switch in ("dropped_frames", "zero_frame"):
        a = TrialSimulator(body, "kick", effects=base, duration_s=0.6, **kw)
        b = TrialSimulator(body, "kick", effects=on, duration_s=0.6, **kw)
        assert len(a.dropped) + len(a.zero) == 0 and len(b.dropped) + len(b.zero) >= 1
        if switch == "zero_frame":
            assert not b.render(int(b.zero[0])).any()
        else:
            assert len(list(b.frames())) == len(b) - len(b.dropped)
        return
    motion, frame = ("kick", 12) if switch in ("motion_smear", "wobbling_mass") else ("flex90", 24)
    if switch == "range_clip":  # a camera close enough to see depth below 0.5 m
        cam = make_transform(
            np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]), [0.3, 0.75, 0.5]
        )
        kw["T_body_camera"] = cam
    a = TrialSimulator(body, motion, effects=base, **kw)
    b = TrialSimulator(body, motion, effects=on, **kw)
    da, db = _frame_of(a, frame), _frame_of(b, frame)
    assert np.count_nonzero(da != db) > 20, switch


def test_clean_frame_is_mostly_valid_and_in_range(body):
    sim = TrialSimulator(body, "gait", effects=effects_preset("realistic"), fps=15.0, seed=2)
    d = sim.render(5)
    assert d.dtype == np.uint16 and d.shape == (424, 512)
    v = d[d > 0]
    assert (d > 0).mean() > 0.9
    assert v.min() >= 500 and v.max() <= 4500


def test_the_body_is_wound_outward_and_its_tissue_fields_act_outward(body):
    """Every part encloses a positive volume (triangles counter-clockwise seen from outside),
    so the vertex normals point out: a radial growth thickens the thigh, a muscle bulge
    moves its side of the leg away from the bone, and the scan's normals point outward."""
    from legmocap.simulate.body import _BONE

    v, t = body.vertices_m, body.triangles
    for k, name in enumerate(body.part_names):
        tk = t[body.part[t[:, 0]] == k]
        volume = np.einsum("ij,ij->i", v[tk[:, 0]], np.cross(v[tk[:, 1]], v[tk[:, 2]])).sum()
        assert volume > 0, name
    tb = body.T_body_bone[_BONE["thigh"]]
    axis, origin = tb[:3, 1], tb[:3, 3]

    def radius(x):
        d = x - origin
        return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)

    for field, side in (("radial_thigh", None), ("thigh_ant", 1.0), ("thigh_post", -1.0)):
        f = body.tissue[field]
        moved = np.linalg.norm(f, axis=1) > 0.5 * np.linalg.norm(f, axis=1).max()
        grow = radius(v[moved] + 0.003 * f[moved]) - radius(v[moved])
        assert np.all(grow > 0.001), field  # 3 mm outward, more than 1 mm of it radial
        if side is not None:  # the quadriceps in front of the bone, the hamstrings behind
            assert np.all(side * ((v[moved] - origin) @ tb[:3, 0]) > 0), field
    scan = simulate_scan(body, effects_preset("clean"), seed=1, spacing_m=0.008)
    thigh = scan.truth.segment_ids == 1
    p, n = scan.points_m[thigh], scan.normals[thigh]
    d = p - origin
    out = d - np.outer(d @ axis, axis)
    assert np.mean(np.einsum("ij,ij->i", out, n) > 0) > 0.99
