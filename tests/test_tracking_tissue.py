"""The trial's soft-tissue offset of a segment's surface (tracking/tissue.py)."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import INTRINSICS, make_model, pose, render_cloud

from legmocap.config import TrackConfig
from legmocap.tracking import Tracker
from legmocap.tracking.tissue import surface_offset_m, tissue_profile, with_surface_offset

FLOOR = np.array([0.0, -1.0, 0.0, 0.65])


def _limb(radius_m: float, shift_m: np.ndarray, n: int = 4000, seed: int = 0):
    """The camera-facing half of a vertical cylinder 1.5 m in front of the camera (camera
    at the origin looking along +z): points (n, 3) and outward normals (n, 3)."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(-0.45 * np.pi, 0.45 * np.pi, n)  # 0: facing the camera
    y = rng.uniform(-0.2, 0.2, n)
    normal = np.column_stack([np.sin(phi), np.zeros(n), -np.cos(phi)])
    axis = np.array([0.0, 0.0, 1.5])
    return axis + shift_m + radius_m * normal + np.column_stack([0 * y, y, 0 * y]), normal


@pytest.mark.parametrize("growth_mm", [-3.0, 0.0, 2.0])
def test_a_growth_is_told_from_a_shift_toward_the_sensor(growth_mm):
    model, normals = _limb(0.07, np.zeros(3))
    shift = np.array([0.002, -0.001, -0.003])  # the fit's pose error, toward the sensor
    rng = np.random.default_rng(2)
    # each datum on the grown, shifted limb beside its model point, with Kinect-like noise
    data = model + 1e-3 * growth_mm * normals + shift + rng.normal(0, 0.001, model.shape)
    seg = np.ones(len(data), int)
    dist = np.linalg.norm(data - model, axis=1)
    off, used = surface_offset_m(data, seg, dist, model, normals, 1, TrackConfig())
    assert used > 3000
    assert 1e3 * off == pytest.approx(growth_mm, abs=0.25)
    # a plain mean of the residuals would have taken the shift for tissue
    naive = np.mean(np.einsum("ij,ij->i", normals, data - model))
    assert abs(1e3 * naive - growth_mm) > 1.5


def test_too_few_matches_give_no_offset():
    model, normals = _limb(0.07, np.zeros(3), n=50)
    seg = np.ones(50, int)
    off, used = surface_offset_m(model, seg, np.zeros(50), model, normals, 1, TrackConfig())
    assert np.isnan(off) and used == 0


@pytest.fixture(scope="module")
def leg():
    return make_model(seed=3)


def test_the_offset_moves_only_the_named_segments_surface(leg):
    model, _ = leg
    moved = with_surface_offset(model, {"thigh": 0.003})
    for a, b in zip(model.segments, moved.segments, strict=True):
        if a.name == "thigh":
            share = tissue_profile(model, "thigh", a.points_m)
            expect = a.points_m + 0.003 * share[:, None] * a.normals
        else:
            expect = a.points_m
        np.testing.assert_allclose(b.points_m, expect)
        np.testing.assert_array_equal(b.normals, a.normals)
        assert b.landmarks_m.keys() == a.landmarks_m.keys()
    assert moved.hip_in_pelvis_m is model.hip_in_pelvis_m


def test_the_tissue_profile_is_bone_at_the_joints_and_full_mid_segment(leg):
    model, _ = leg
    hip, knee = model.hip_in_thigh_m, model.knee_in_thigh_m
    ends = np.stack([hip, knee, hip - 0.05 * (knee - hip), 0.5 * (hip + knee)])
    np.testing.assert_allclose(tissue_profile(model, "thigh", ends), [0, 0, 0, 1], atol=1e-12)


def _thicker_thigh(model, dense, growth_m: float = 0.003) -> dict:
    """The rendering surfaces with the thigh grown by growth_m mid-thigh (the profile of
    ``tissue_profile``; the dense points are in the thigh's frame, as the model's)."""
    pts, nrm = dense["thigh"]
    share = tissue_profile(model, "thigh", pts)[:, None]
    return {**dense, "thigh": (pts + growth_m * share * nrm, nrm)}


def test_the_tracker_takes_a_thicker_thigh_from_its_first_frame(leg):
    """The trial's thigh 3 mm thicker mid-thigh than the scan's: with
    ``tissue_offset_segments`` the first good frame measures it and the frames are fitted
    with the grown thigh (what that buys is measured on the simulator: docs/tracking.md,
    session 16). The test renderer keeps the nearest of the 1.5 mm samples in each pixel,
    which reads every surface about 2.5 mm toward the sensor: the offsets are compared with
    the same renderer's unchanged thigh."""
    model, dense = leg
    thick = _thicker_thigh(model, dense)
    qs = [pose(model, hip_deg=(10 * i, -3, 2), knee_deg=15 * i) for i in range(4)]

    def track(surfaces, config):
        rng = np.random.default_rng(4)
        tracker = Tracker(model, config, INTRINSICS, floor_plane=FLOOR)
        fits = [tracker.step(render_cloud(model, surfaces, q, time_s=i / 30, noise_m=0.0015,
                                          rng=rng)) for i, q in enumerate(qs)]  # fmt: skip
        assert all(f.tracked for f in fits)
        return tracker

    on, off = TrackConfig(), TrackConfig(tissue_offset_segments="")
    assert on.tissue_offset_segments == "thigh"  # the default
    same, grown, kept = track(dense, on), track(thick, on), track(thick, off)
    growth = grown.tissue_offsets_m["thigh"] - same.tissue_offsets_m["thigh"]
    assert 1e3 * growth == pytest.approx(3.0, abs=0.5)
    assert grown.model.segment("thigh").points_m is not model.segment("thigh").points_m
    assert kept.tissue_offsets_m == {} and kept.model is model


def test_a_resumed_trial_keeps_its_adapted_thigh(leg):
    """``pipeline.track`` checkpoints the tracker's state and puts it back on a new tracker
    when a run resumes: the grown thigh must come back with it."""
    from legmocap.pipeline.track import _restore_tracker, _tracker_state

    model, dense = leg
    thick = _thicker_thigh(model, dense)
    rng = np.random.default_rng(5)
    clouds = [render_cloud(model, thick, pose(model, hip_deg=(8 * i, -3, 2), knee_deg=12 * i),
                           time_s=i / 30, noise_m=0.0015, rng=rng) for i in range(5)]  # fmt: skip
    whole = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    q_whole = [whole.step(c).q for c in clouds]
    first = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    for c in clouds[:2]:
        first.step(c)
    state = _tracker_state(first)
    assert state is not None
    resumed = _restore_tracker(Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR), state)
    assert resumed.tissue_offsets_m == whole.tissue_offsets_m and whole.tissue_offsets_m["thigh"]
    np.testing.assert_array_equal(
        resumed.model.segment("thigh").points_m, whole.model.segment("thigh").points_m
    )
    for c, q in zip(clouds[2:], q_whole[2:], strict=True):
        np.testing.assert_allclose(resumed.step(c).q, q, atol=1e-9)
