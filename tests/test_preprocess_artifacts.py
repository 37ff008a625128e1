"""Motion artifacts: pixels amid many without a reading are no reading (``artifacts.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view
from test_preprocess_processor import CAM, _box_mask, _config, _render

from legmocap.preprocess.artifacts import hole_dense_mask
from legmocap.preprocess.processor import FrameProcessor


def _window_counts(depth: np.ndarray, r: int) -> np.ndarray:
    """Pixels without a reading in each (2r+1)^2 window; beyond the border counts as read."""
    padded = np.pad((depth == 0).astype(int), r)
    return sliding_window_view(padded, (2 * r + 1, 2 * r + 1)).sum(axis=(-1, -2))


@pytest.mark.parametrize("r", [1, 2, 3])
@pytest.mark.parametrize("holes", [0.05, 0.3, 0.6])
@pytest.mark.parametrize("fraction", [0.1, 0.25, 0.5])
def test_mask_is_the_window_count_definition(r, holes, fraction) -> None:
    rng = np.random.default_rng(int(100 * holes) + r)
    depth = np.where(rng.random((37, 53)) < holes, 0, 1500).astype(np.uint16)
    need = np.ceil(fraction * (2 * r + 1) ** 2 - 1e-9)
    expected = _window_counts(depth, r) >= need
    assert np.array_equal(hole_dense_mask(depth, r, fraction), expected)


def test_radius_zero_marks_nothing() -> None:
    depth = np.zeros((8, 9), np.uint16)
    assert not hole_dense_mask(depth, 0, 0.25).any()


def _smeared_box(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The box frame with a motion-blurred band along its left edge: half of the band's
    pixels without a reading, the rest at a mixed depth between the box and the wall.
    Returns (depth, band mask)."""
    depth = _render(True, 0.0015, seed).astype(float)
    wall = _render(False).astype(float)
    box = _box_mask()
    cols = np.flatnonzero(box.any(axis=0))
    rows = np.flatnonzero(box.any(axis=1))
    band = np.zeros_like(box)
    band[rows[0] : rows[-1] + 1, cols[0] - 6 : cols[0] + 2] = True
    rng = np.random.default_rng(seed)
    near = np.median(depth[box])  # the box during a third of the exposure, the wall after
    depth = np.where(band, (near + 2 * wall) / 3, depth)
    depth[band & (rng.random(box.shape) < 0.5)] = 0
    return depth.astype(np.uint16), band


def test_processor_drops_a_motion_blurred_band_and_keeps_a_still_subject() -> None:
    background = np.stack([_render(False, 0.0015, s) for s in range(3)])
    on = FrameProcessor(CAM, background, _config())
    off = FrameProcessor(CAM, background, _config(motion_artifact_radius_px=0))
    depth, band = _smeared_box(7)
    mixed = band & (depth > 0) & ~_box_mask()  # mixed depths off the box: in front of the wall
    assert off.process(depth, 0.0).foreground[mixed].sum() > 20  # without it they are subject
    cloud = on.process(depth, 0.0)
    inner = np.zeros_like(band)  # the band less 2 px along its edges
    inner[2:-2, 2:-2] = band[:-4, :-4] & band[4:, 4:] & band[:-4, 4:] & band[4:, :-4]
    assert inner.sum() > 100
    assert not cloud.foreground[inner].any()
    assert np.all(cloud.depth_m[inner] == 0)  # no reading for the visibility terms either
    # along the band's edges a window holds fewer of its holes: most still go
    assert cloud.foreground[mixed].sum() < 0.15 * mixed.sum()
    # the box's own pixels away from the band are all kept
    far = _box_mask().copy()
    far[:, : np.flatnonzero(band.any(axis=0))[-1] + 4] = False
    assert cloud.foreground[far].all()
    # a still frame with a few scattered holes loses nothing
    still = _render(True, 0.0015, 8)
    rng = np.random.default_rng(3)
    still[rng.random(still.shape) < 0.02] = 0
    a, b = on.process(still, 0.0), off.process(still, 0.0)
    assert np.array_equal(a.foreground, b.foreground)
    assert np.array_equal(a.points_m, b.points_m)
