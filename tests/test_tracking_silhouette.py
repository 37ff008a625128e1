"""The knee placed by a blurred shank's image-plane silhouette (``tracking/silhouette.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import INTRINSICS, blur_cloud, make_model, pose, render_cloud

from legmocap.config import TrackConfig
from legmocap.models.articulated import KNEE_COORDINATE
from legmocap.tracking.closest import config_index
from legmocap.tracking.silhouette import hinge_from_silhouette
from legmocap.tracking.terms import JOINT_LIMITS_RAD

KNEE_LIMITS = tuple(JOINT_LIMITS_RAD[KNEE_COORDINATE - 6])


@pytest.fixture(scope="module")
def leg():
    return make_model(seed=3)


@pytest.mark.parametrize("start_off_deg", [-40.0, 25.0])
def test_the_sweep_finds_the_knee_of_an_unread_shank(leg, start_off_deg):
    """With every shank and foot pixel unread, the background around them puts the knee
    within 3 deg of the truth from a start 25-40 deg off."""
    model, dense = leg
    q = pose(model, (35.0, 3.0, 4.0), 50.0, 5.0)
    cloud = render_cloud(model, dense, q, time_s=0.0, noise_m=0.0015,
                         rng=np.random.default_rng(2))  # fmt: skip
    blurred = blur_cloud(model, dense, q, cloud, segments=(2, 3))  # every pixel unread
    index = config_index(model, TrackConfig())
    start = q.copy()
    start[KNEE_COORDINATE] += np.radians(start_off_deg)
    sweep = hinge_from_silhouette(model, index, blurred.depth_m, blurred.foreground, INTRINSICS,
                                  start, KNEE_COORDINATE, (2, 3), KNEE_LIMITS, 0.015)  # fmt: skip
    assert sweep is not None
    assert abs(np.degrees(sweep.value - q[KNEE_COORDINATE])) < 3.0, sweep
    assert sweep.violations <= 0.25 * sweep.n_samples, sweep


def test_a_limb_outside_the_image_gives_no_sweep(leg):
    """No sample of the swept segments in the image: None (the caller keeps its value)."""
    model, dense = leg
    q = pose(model, (35.0, 3.0, 4.0), 50.0, 5.0)
    cloud = render_cloud(model, dense, q, time_s=0.0, noise_m=0.0015,
                         rng=np.random.default_rng(2))  # fmt: skip
    far = q.copy()
    far[:3] += np.array([5.0, 0.0, 0.0])  # 5 m to the side: out of the field of view
    index = config_index(model, TrackConfig())
    sweep = hinge_from_silhouette(model, index, cloud.depth_m, cloud.foreground, INTRINSICS,
                                  far, KNEE_COORDINATE, (2, 3), KNEE_LIMITS, 0.015)  # fmt: skip
    assert sweep is None
