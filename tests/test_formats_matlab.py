"""MATLAB recordings: v5 and v7.3, depth and point-cloud layouts, fitted intrinsics, errors."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from legmocap.errors import FormatError
from legmocap.formats.matlab import fit_intrinsics_from_cloud, open_mat_recording
from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics

SMALL = CameraIntrinsics(40, 30, 30.0, 31.0, 19.5, 14.5, (0.05, -0.1, 0.0, 0.0, 0.0), 1000.0)
SMALL_STRUCT = {
    "fx": 30.0, "fy": 31.0, "cx": 19.5, "cy": 14.5, "width": 40, "height": 30,
    "distortion": np.array([0.05, -0.1, 0.0, 0.0, 0.0]),
}  # fmt: skip


def _depth(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """(n, h, w) uint16 smooth depth in mm with holes."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    d = np.stack([1500 + 3 * u + 2 * v + 40 * i for i in range(n)]).astype(np.uint16)
    d[:, rng.random((h, w)) < 0.05] = 0
    return d


def _cloud(depth: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    """(n, h, w, 3) metres, NaN where depth is 0."""
    rays = k.pixel_rays()
    z = depth.astype(float) / 1000.0
    c = np.stack([rays[..., 0] * z, rays[..., 1] * z, z], axis=-1)
    c[depth == 0] = np.nan
    return c


def _save_v73(path: Path, variables: dict) -> Path:
    """A MATLAB v7.3 file: HDF5 with a 512-byte user block, arrays stored transposed."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, value in variables.items():
            if isinstance(value, dict):
                g = f.create_group(name)
                g.attrs["MATLAB_class"] = np.bytes_("struct")
                for k, v in value.items():
                    g.create_dataset(k, data=np.atleast_2d(np.asarray(v, float)).T)
            else:
                ds = f.create_dataset(name, data=np.asarray(value).T)
                ds.attrs["MATLAB_class"] = np.bytes_(str(np.asarray(value).dtype))
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Sat Dec 12 2026")
    return path


@pytest.mark.parametrize(
    "layout",
    ["HWT", "THW", "WHT", "single", "cell", "metres", "v73_HWT", "v73_THW"],
)
def test_depth_layouts(tmp_path, layout):
    d = _depth(3 if layout != "single" else 1, 30, 40)
    arr = {
        "HWT": np.moveaxis(d, 0, -1), "THW": d, "WHT": np.moveaxis(d, 0, -1).transpose(1, 0, 2),
        "single": d[0], "cell": np.array([*d, None], dtype=object)[:-1],
        "metres": np.where(d > 0, d / 1000.0, np.nan).transpose(1, 2, 0),
        "v73_HWT": np.moveaxis(d, 0, -1), "v73_THW": d,
    }[layout]  # fmt: skip
    variables = {"Depth": arr, "intrinsics": SMALL_STRUCT, "times_ms": np.arange(len(d)) * 66.0}
    path = tmp_path / "rec.mat"
    if layout.startswith("v73"):
        _save_v73(path, variables)
    else:
        scipy.io.savemat(path, variables)
    rec = open_mat_recording(path)
    assert rec.intrinsics == SMALL and rec.intrinsics_source == "file"
    np.testing.assert_allclose(rec.times_s, np.arange(len(d)) * 0.066)
    np.testing.assert_array_equal(np.stack(list(rec.iter_depth())), d)


@pytest.mark.parametrize("version", ["v5", "v73"])
@pytest.mark.parametrize("orientation", ["WH3T", "HW3T", "THW3"])
def test_point_cloud_frames_with_fitted_intrinsics(tmp_path, version, orientation):
    k = KINECT_V2_DEPTH
    d = _depth(2, 424, 512)
    c = _cloud(d, k)  # (T, H, W, 3)
    arr = {
        "WH3T": np.moveaxis(c, 0, -1).transpose(1, 0, 2, 3),  # the thesis recorder: 512x424x3
        "HW3T": np.moveaxis(c, 0, -1),
        "THW3": c,
    }[orientation]
    path = tmp_path / "cloud.mat"
    variables = {"ptCloud": arr.astype(np.float32), "fps": 15.0}
    _save_v73(path, variables) if version == "v73" else scipy.io.savemat(path, variables)
    rec = open_mat_recording(path)
    assert rec.intrinsics_source == "fitted"
    got = rec.intrinsics
    assert (got.width, got.height) == (512, 424)
    np.testing.assert_allclose(
        [got.fx, got.fy, got.cx, got.cy], [k.fx, k.fy, k.cx, k.cy], atol=0.05
    )
    np.testing.assert_allclose(got.distortion, k.distortion, atol=2e-3)
    np.testing.assert_allclose(rec.times_s, [0, 1 / 15])
    back = np.stack(list(rec.iter_depth())).astype(int)
    assert np.abs(back - d).max() <= 1  # float32 metres -> mm


def test_mirrored_millimetre_cloud_with_given_intrinsics(tmp_path):
    d = _depth(2, 30, 40)
    c = _cloud(d, SMALL)[:, :, ::-1] * 1000.0  # mirrored left-right, millimetres
    path = tmp_path / "c.mat"
    scipy.io.savemat(path, {"points": np.moveaxis(c, 0, -1), "t": [0.0, 0.1]})
    rec = open_mat_recording(path, intrinsics=SMALL)
    assert rec.intrinsics_source == "given" and "mirrored" in rec.layout
    np.testing.assert_array_equal(np.stack(list(rec.iter_depth())), d)


def test_fit_recovers_flipped_camera():
    d = _depth(1, 30, 40)
    k, flip_u, flip_v, rms = fit_intrinsics_from_cloud(_cloud(d, SMALL)[0, ::-1])
    assert flip_v and not flip_u and rms < 1e-6
    assert k.fx == pytest.approx(30.0) and k.cy == pytest.approx(14.5)


@pytest.mark.parametrize(
    ("variables", "message"),
    [
        ({"depth": np.zeros((10, 10, 2), np.uint16)}, "variable depth has shape 10x10x2"),
        ({"foo": np.zeros(3), "bar": np.ones(2)},
         r"no depth or point-cloud frames found \(variables: bar, foo"),
        ({"depth": np.zeros((30, 40, 2), np.uint16), "intrinsics": SMALL_STRUCT, "t": [0.0, 1, 2]},
         "variable t has 3 timestamps for 2 frames"),
        ({"depth": np.zeros((30, 40, 2), np.uint16), "intrinsics": SMALL_STRUCT, "t": [1.0, 1.0]},
         "timestamps in t do not increase"),
        ({"depth": np.zeros((30, 40, 2), np.uint16), "intrinsics": {"fx": 1.0}}, "lacks field fy"),
        ({"depth": np.zeros((424, 512, 1), np.uint16), "K": np.eye(2)}, "3 x 3 camera matrix"),
    ],
)  # fmt: skip
def test_malformed(tmp_path, variables, message):
    path = tmp_path / "bad.mat"
    scipy.io.savemat(path, variables)
    with pytest.raises(FormatError, match=message) as info:
        open_mat_recording(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_not_a_mat_file(tmp_path):
    path = tmp_path / "x.mat"
    path.write_bytes(b"\x00\x01garbage" * 50)
    with pytest.raises(FormatError, match="not a readable MATLAB"):
        open_mat_recording(path)
    with pytest.raises(FormatError, match="not found"):
        open_mat_recording(tmp_path / "none.mat")


def test_camera_matrix_in_matlab_form(tmp_path, caplog):
    d = _depth(1, 424, 512)
    k = KINECT_V2_DEPTH
    path = tmp_path / "k.mat"
    scipy.io.savemat(path, {"depth": d[0], "IntrinsicMatrix": k.matrix.T})  # MATLAB's transpose
    rec = open_mat_recording(path)
    assert (rec.intrinsics.fx, rec.intrinsics.cx) == (k.fx, k.cx) and rec.n_frames == 1
    scipy.io.savemat(path, {"depth": d[0]})
    assert open_mat_recording(path).intrinsics_source == "assumed"
    assert "assuming a typical Kinect v2" in caplog.text
