"""Depth recording folders: round trip, the sample recording, malformed folders."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from legmocap.errors import FormatError
from legmocap.formats.recording_folder import (
    open_recording_folder,
    read_intrinsics_json,
    read_recording_folder,
    write_recording_folder,
)
from legmocap.geometry.camera import CameraIntrinsics

K = CameraIntrinsics(20, 10, 15.0, 16.0, 9.5, 4.5, (0.09, -0.27, 0.001, -0.002, 0.09), 1000.0)


def make_folder(path: Path, n: int = 3, seed: int = 0, k: CameraIntrinsics = K) -> Path:
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 65536, (n, k.height, k.width), dtype=np.uint16)
    return write_recording_folder(path, k, 100.0 + np.arange(n) / 15.0, frames)


@settings(max_examples=10, deadline=None)
@given(n=st.integers(1, 4), seed=st.integers(0, 1000), scale=st.sampled_from([1000.0, 5000.0]))
def test_round_trip(n, seed, scale):
    k = CameraIntrinsics(7, 5, 3.0, 4.0, 3.0, 2.0, (0.1, 0.0, 0.0, 0.0, -0.1), scale)
    frames = np.random.default_rng(seed).integers(0, 65536, (n, 5, 7), dtype=np.uint16)
    times = np.cumsum(np.random.default_rng(seed).uniform(0.01, 1, n))
    with tempfile.TemporaryDirectory() as tmp:
        write_recording_folder(Path(tmp) / "rec", k, times, frames)
        intr, t, it = read_recording_folder(Path(tmp) / "rec")
        back = np.stack(list(it))
    assert intr == k
    np.testing.assert_allclose(t, times, atol=1e-6)
    np.testing.assert_array_equal(back, frames)


def test_sample_recording(shared):
    rec = open_recording_folder(shared / "data/sample/flex90")
    assert rec.n_frames == 90 and rec.intrinsics.fx == 365.5 and rec.intrinsics.cx == 256.5
    assert rec.intrinsics.distortion == (0.09, -0.27, 0.0, 0.0, 0.09)
    assert 1 / np.median(np.diff(rec.times_s)) == pytest.approx(15.0, abs=1e-3)
    assert rec.depth(0).shape == (424, 512) and rec.depth(0).dtype == np.uint16


def _break(path: Path, what: str) -> None:
    if what == "no index":
        (path / "depth.txt").unlink()
    elif what == "missing image":
        (path / "depth/000001.png").unlink()
    elif what == "bad json":
        (path / "intrinsics.json").write_text("{width: 3")
    elif what == "row-major matrix":
        data = json.loads((path / "intrinsics.json").read_text())
        data["intrinsic_matrix"] = [15.0, 0, 9.5, 0, 16.0, 4.5, 0, 0, 1]
        (path / "intrinsics.json").write_text(json.dumps(data))
    elif what == "no width":
        data = json.loads((path / "intrinsics.json").read_text())
        del data["width"]
        (path / "intrinsics.json").write_text(json.dumps(data))
    elif what == "timestamps":
        (path / "depth.txt").write_text("# x\n1.0 depth/000000.png\n0.5 depth/000001.png\n")
    elif what == "bad line":
        (path / "depth.txt").write_text("1.0\n")
    elif what == "empty index":
        (path / "depth.txt").write_text("# nothing\n")


@pytest.mark.parametrize(
    ("what", "message"),
    [
        ("no index", "depth.txt: file not found"),
        ("missing image", "line 4 names a missing image depth/000001.png"),
        ("bad json", "intrinsics.json: not valid JSON"),
        ("row-major matrix", "column-major"),
        ("no width", "lacks 'width'"),
        ("timestamps", "line 3 timestamp 0.5 is not after"),
        ("bad line", "line 1 is not 'timestamp filename'"),
        ("empty index", "lists no depth images"),
    ],
)
def test_malformed_folder(tmp_path, what, message):
    path = make_folder(tmp_path / "rec")
    _break(path, what)
    with pytest.raises(FormatError, match=message) as info:
        open_recording_folder(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (Image.fromarray(np.zeros((10, 20), np.uint8)), "mode L, expected 16-bit"),
        (Image.fromarray(np.zeros((11, 20), np.uint16)), "is 20x11, intrinsics say 20x10"),
        (None, "not an image file"),
    ],
)
def test_bad_images(tmp_path, image, message):
    path = make_folder(tmp_path / "rec")
    target = path / "depth/000002.png"
    if image is None:
        target.write_bytes(b"garbage")
    else:
        image.save(target)
    rec = open_recording_folder(path)
    rec.depth(0)
    with pytest.raises(FormatError, match=message) as info:
        rec.depth(2)
    assert "000002.png" in str(info.value)


def test_writer_is_atomic(tmp_path):
    with pytest.raises(FormatError, match="frame 1 must be"):
        write_recording_folder(
            tmp_path / "rec", K, [0.0, 1.0], [np.zeros((10, 20), np.uint16), np.zeros((2, 2))]
        )
    assert not list(tmp_path.iterdir())
    make_folder(tmp_path / "rec")
    with pytest.raises(FormatError, match="exists already"):
        make_folder(tmp_path / "rec")
    assert read_intrinsics_json(tmp_path / "rec/intrinsics.json") == K
