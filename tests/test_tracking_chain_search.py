"""The articulated grid search of failure recovery finds a leg that swung far between frames."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import INTRINSICS, make_model, pose, render_cloud

from legmocap.config import TrackConfig
from legmocap.tracking import Tracker
from legmocap.tracking.chain_search import (
    HIP_FLEXION_DEG,
    KNEE_FLEXION_DEG,
    chain_hypotheses,
    score_postures,
    score_postures_reference,
)
from legmocap.tracking.closest import model_index
from legmocap.tracking.terms import frame_data

FLOOR = np.array([0.0, -1.0, 0.0, 0.65])


@pytest.fixture(scope="module")
def leg():
    return make_model()


def test_grid_search_finds_a_posture_far_from_the_reference(leg):
    model, dense = leg
    truth = pose(model, (55, 3, 4), 20, 5)
    cloud = render_cloud(model, dense, truth, noise_m=0.002, rng=np.random.default_rng(3))
    cfg = TrackConfig()
    index = model_index(model, model_samples=cfg.model_samples)
    frame = frame_data(cloud, cfg, np.random.default_rng(0))
    ref = pose(model, (5, 3, 4), 70, 5)  # 50 deg of hip and knee flexion away
    hyps = chain_hypotheses(model, index, frame, INTRINSICS, ref)
    assert 1 <= len(hyps) <= 4
    best = np.degrees(hyps[0][[6, 9]])
    step = np.array([np.diff(HIP_FLEXION_DEG)[0], np.diff(KNEE_FLEXION_DEG)[0]])
    assert np.all(np.abs(best - [55, 20]) <= step), best
    # the pelvis, hip adduction/rotation and ankle are the reference's
    np.testing.assert_array_equal(
        hyps[0][[0, 1, 2, 3, 4, 5, 7, 8, 10]], ref[[0, 1, 2, 3, 4, 5, 7, 8, 10]]
    )
    # the true posture scores better than the reference
    s = score_postures(model, index, frame, INTRINSICS, np.stack([truth, ref]))
    assert s[0] > s[1] + 0.3


def test_without_a_depth_image_there_are_no_hypotheses(leg):
    model, dense = leg
    cfg = TrackConfig()
    cloud = render_cloud(model, dense, pose(model), noise_m=0.0)
    frame = frame_data(cloud, cfg, np.random.default_rng(0))
    frame = type(frame)(frame.points, frame.n_points_total, None, None, None)
    index = model_index(model, model_samples=cfg.model_samples)
    assert chain_hypotheses(model, index, frame, INTRINSICS, pose(model)) == []


def test_tracker_recovers_a_fast_swing_within_one_frame(leg):
    """Hip extension by 27 deg and knee flexion by 88 deg in one frame (a kick's wind-up at
    15 Hz): ICP from the prediction cannot follow (the perturbations and the global search of
    recovery found nothing either before the grid search existed), the grid search does."""
    model, dense = leg
    rng = np.random.default_rng(5)
    tracker = Tracker(model, TrackConfig(), INTRINSICS, floor_plane=FLOOR)
    qs = [
        pose(model, (0, 0, 0), 10, 0),
        pose(model, (2, 0, 0), 12, 0),
        pose(model, (-25, 0, 0), 100, 0),
    ]
    fits = [tracker.step(render_cloud(model, dense, q, time_s=i / 15, noise_m=0.002, rng=rng))
            for i, q in enumerate(qs)]  # fmt: skip
    assert [f.status for f in fits] == ["tracked", "tracked", "reinitialised"]
    err = np.degrees(fits[-1].q[6:] - qs[-1][6:])
    assert np.abs(err).max() < 2.5, err


def test_compiled_scores_equal_the_numpy_statement(leg):
    model, dense = leg
    truth = pose(model, (40, 5, -3), 60, 10)
    cloud = render_cloud(model, dense, truth, noise_m=0.003, rng=np.random.default_rng(5))
    cfg = TrackConfig()
    index = model_index(model, model_samples=cfg.model_samples)
    frame = frame_data(cloud, cfg, np.random.default_rng(0))
    hip, knee = np.meshgrid(np.radians(HIP_FLEXION_DEG), np.radians(KNEE_FLEXION_DEG))
    q = np.tile(pose(model, (0, 5, -3), 0, 10), (hip.size, 1))
    q[:, 6], q[:, 9] = hip.ravel(), knee.ravel()
    fast = score_postures(model, index, frame, INTRINSICS, q)
    reference = score_postures_reference(model, index, frame, INTRINSICS, q)
    assert np.ptp(reference) > 0.5  # the grid spans good and bad postures
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-12)
