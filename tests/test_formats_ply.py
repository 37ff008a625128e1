"""PLY scans: round trips (binary/ASCII, cloud/mesh), the sample scan, malformed files."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from legmocap.errors import FormatError
from legmocap.formats.ply import read_scan, write_ply

coords = st.floats(-10, 10, allow_nan=False, width=64)


@settings(max_examples=25, deadline=None)
@given(
    points=arrays(np.float64, st.tuples(st.integers(3, 40), st.just(3)), elements=coords),
    binary=st.booleans(),
    with_normals=st.booleans(),
    n_triangles=st.integers(0, 5),
    seed=st.integers(0, 1000),
)
def test_round_trip(points, binary, with_normals, n_triangles, seed):
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=points.shape) if with_normals else None
    if normals is not None:
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    triangles = rng.integers(0, len(points), (n_triangles, 3)) if n_triangles else None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.ply"
        write_ply(path, points, normals, triangles, binary=binary)
        scan = read_scan(path)
    np.testing.assert_array_equal(scan.points_m, points)
    if with_normals:
        np.testing.assert_allclose(scan.normals, normals, atol=1e-12)
    else:
        assert scan.normals is None
    if n_triangles:
        np.testing.assert_array_equal(scan.triangles, triangles)
        assert scan.is_mesh
    else:
        assert scan.triangles is None


def test_sample_scan(shared):
    scan = read_scan(shared / "data/sample/subject/scan.ply")
    assert scan.points_m.shape == (120393, 3) and scan.normals is not None
    assert np.allclose(np.linalg.norm(scan.normals, axis=1), 1, atol=1e-3)


def test_float_big_endian_without_open3d_support(tmp_path):
    # a layout Open3D rejects (big endian, extra uchar property) is read by the fallback
    pts = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]])
    header = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty float x\n"
        b"property float y\nproperty float z\nproperty uchar quality\nend_header\n"
    )
    rec = np.zeros(2, dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("q", "u1")])
    rec["x"], rec["y"], rec["z"] = pts.T
    path = tmp_path / "be.ply"
    path.write_bytes(header + rec.tobytes())
    np.testing.assert_array_equal(read_scan(path).points_m, pts)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"hello world\n", "not a PLY file"),
        (b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n", "no vertices"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n0 0 0\nnan 1 2\n", "NaN"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n",
         "no x, y, z"),
        (b"ply\nformat ascii 1.0\nelement vertex 3\n", "no end_header"),
        (b"ply\nformat weird 1.0\nend_header\n", "unknown PLY format"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\n"
         b"property float y\nproperty float z\nend_header\n\x00\x00", "truncated"),
    ],
)  # fmt: skip
def test_malformed(tmp_path, content, message):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(FormatError, match=message) as info:
        read_scan(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_and_write_errors(tmp_path):
    with pytest.raises(FormatError, match="not found"):
        read_scan(tmp_path / "none.ply")
    with pytest.raises(FormatError, match="NaN"):
        write_ply(tmp_path / "x.ply", np.array([[np.nan, 0, 0]]))
    with pytest.raises(FormatError, match="do not exist"):
        write_ply(tmp_path / "x.ply", np.zeros((3, 3)), triangles=[[0, 1, 5]])
    assert not list(tmp_path.iterdir())
