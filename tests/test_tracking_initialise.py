"""The global registration's compiled placement score equals its numpy statement."""

from __future__ import annotations

import numpy as np
from _tracking_fixtures import INTRINSICS, make_model, pose, render_cloud

from legmocap.config import TrackConfig
from legmocap.tracking.initialise import placement_score, placement_score_reference
from legmocap.tracking.terms import frame_data


def test_compiled_placement_score_equals_the_numpy_statement():
    model, dense = make_model()
    cloud = render_cloud(model, dense, pose(model, (20, 3, 0), 30, 5), noise_m=0.002,
                         rng=np.random.default_rng(1))  # fmt: skip
    frame = frame_data(cloud, TrackConfig(), np.random.default_rng(0))
    points = frame.points[:: max(1, len(frame.points) // 150)]
    grid = np.arange(-0.3, 0.31, 0.05)
    offsets = np.array([[a, b, c] for a in grid for b in grid for c in (-0.1, 0.0, 0.1)])
    view = points.mean(0) / np.linalg.norm(points.mean(0))
    # placements on and off the cloud, some outside the image; shifted onto the depth
    args = (points, offsets, view, frame.depth_m, frame.foreground, INTRINSICS)
    score, shift = placement_score(*args, rounds=2)
    ref_score, ref_shift = placement_score_reference(*args, rounds=2)
    assert score.max() > 0.9 and score.min() < -0.9  # the cloud itself, and free space
    np.testing.assert_allclose(score, ref_score, rtol=0, atol=1e-12)
    np.testing.assert_allclose(shift, ref_shift, rtol=0, atol=1e-9)
    assert np.any(np.abs(shift) > 0.01)  # the rounds moved placements onto the depth
    unshifted, zero = placement_score(*args, rounds=0)
    np.testing.assert_array_equal(zero, 0.0)
    np.testing.assert_allclose(unshifted, placement_score_reference(*args, rounds=0)[0], atol=1e-12)
