"""The fast statistical outlier removal gives exactly the k-d tree definition's verdict."""

from __future__ import annotations

import glob

import numpy as np
import pytest

from legmocap.geometry.camera import CameraIntrinsics
from legmocap.preprocess.outliers import (
    mean_neighbour_distance,
    outlier_thresholds,
    statistical_inlier_mask,
)
from legmocap.preprocess.voxel import voxel_average


def _brute_mean(points: np.ndarray, k: int) -> np.ndarray:
    """The definition with a full distance matrix (no k-d tree)."""
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    kk = min(k, len(points) - 1)
    return np.sort(d, axis=1)[:, :kk].mean(axis=1)


def _surface_cloud(seed: int, n_speckle: int = 60, z0: float = 1.4) -> np.ndarray:
    """A wavy surface sampled like a depth camera at 1-2 m, a nearer strip, speckles."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:90, 0:110].astype(float)
    x, y = (u - 55) / 365.0, (v - 45) / 365.0
    z = z0 + 0.15 * np.sin(8 * x) + 0.3 * y + rng.normal(0, 0.0015, x.shape)
    z[30:40, 20:90] -= 0.25  # a nearer strip (an occluding limb)
    keep = rng.random(x.shape) > 0.1  # holes
    pts = np.column_stack([(x * z)[keep], (y * z)[keep], z[keep]])
    speck = rng.uniform([-0.3, -0.2, 1.0], [0.3, 0.2, 2.5], size=(n_speckle, 3))
    return np.vstack([pts, speck])


def test_reference_matches_brute_force() -> None:
    p = _surface_cloud(0)[::7]
    assert np.allclose(mean_neighbour_distance(p, 20), _brute_mean(p, 20))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(
    ("k", "fixed_m", "px", "z0"),
    [(150, 0.01, 0.0, 0.6), (150, 0.01, 8.0, 1.4), (150, 0.005, 6.0, 1.4), (30, 0.007, 0.0, 1.0)],
)
def test_fast_equals_definition(seed: int, k: int, fixed_m: float, px: float, z0: float) -> None:
    p = _surface_cloud(seed, z0=z0)
    tau = outlier_thresholds(p, fixed_m, px, 365.0)
    mean = mean_neighbour_distance(p, k)
    ref = mean <= tau
    fast = statistical_inlier_mask(p, k, tau, cell_size=1 / 365.0)
    differ = fast != ref
    # a disagreement is allowed only where the mean equals the threshold to rounding
    assert np.all(np.abs(mean[differ] - tau[differ]) < 1e-12 * tau[differ])
    assert 0 < ref.sum() < len(p)  # both verdicts occur


@pytest.mark.parametrize("cell", [1 / 100.0, 1 / 365.0, 1 / 2000.0])
def test_fast_is_exact_for_any_cell_size_and_small_clouds(cell: float) -> None:
    p = _surface_cloud(5)[::3]
    tau = outlier_thresholds(p, 0.01, 8.0, 365.0)
    assert np.array_equal(
        statistical_inlier_mask(p, 150, tau, cell_size=cell), mean_neighbour_distance(p, 150) <= tau
    )
    small = p[:40]  # fewer points than k: the mean over all n - 1 others
    assert np.array_equal(
        statistical_inlier_mask(small, 150, 0.05), mean_neighbour_distance(small, 150) <= 0.05
    )
    mean = mean_neighbour_distance(p, 150)
    for tau in (1.0, 0.001, np.median(mean)):  # the whole cloud in range, nothing, half
        assert np.array_equal(statistical_inlier_mask(p, 150, tau), mean <= tau)
    assert statistical_inlier_mask(p[:1], 150, 1.0).tolist() == [False]
    assert statistical_inlier_mask(p[:0], 150, 1.0).shape == (0,)


def test_fast_equals_definition_on_the_shared_sample(shared) -> None:
    from PIL import Image

    folder = shared / "data" / "sample" / "flex90"
    cam = CameraIntrinsics(512, 424, 365.5, 365.5, 256.5, 207.5, (0.09, -0.27, 0, 0, 0.09))
    back = np.stack(
        [np.array(Image.open(f)) for f in sorted(glob.glob(str(folder / "background/depth/*")))]
    ).astype(float)
    back[back == 0] = np.inf
    depth = np.array(Image.open(folder / "depth" / "000040.png"))
    points = cam.depth_to_points(depth, (depth > 0) & (depth < back.min(axis=0) - 10))
    for px in (0.0, 8.0):
        tau = outlier_thresholds(points, 0.01, px, cam.fx)
        ref = mean_neighbour_distance(points, 150) <= tau
        assert np.array_equal(statistical_inlier_mask(points, 150, tau), ref)
    assert ref.mean() > 0.85  # the depth-scaled threshold keeps the subject
    # the thesis's fixed 1 cm removes everything at this distance (1.4 m)
    assert not (mean_neighbour_distance(points, 150) <= 0.01).any()


def test_voxel_average_is_the_mean_per_voxel() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.02, 0.02, (500, 3)) + [0, 0, 1.5]
    nrm = rng.normal(size=(500, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    out, nout = voxel_average(p, 0.01, nrm)
    keys = {tuple(k) for k in np.floor(p / 0.01).astype(int)}
    assert len(out) == len(keys) and nout is not None
    for key in keys:
        sel = np.all(np.floor(p / 0.01).astype(int) == key, axis=1)
        mean = p[sel].mean(axis=0)
        j = np.argmin(np.linalg.norm(out - mean, axis=1))
        assert np.allclose(out[j], mean)
        nm = nrm[sel].sum(axis=0)
        assert np.allclose(nout[j], nm / np.linalg.norm(nm))
    # points already in distinct voxels are unchanged (as a set)
    grid = np.array([[0.005, 0.005, 1.005], [0.015, 0.005, 1.005]])
    same, none = voxel_average(grid, 0.01)
    assert none is None and np.allclose(np.sort(same, axis=0), grid)
    assert voxel_average(np.zeros((0, 3)), 0.01)[0].shape == (0, 3)
