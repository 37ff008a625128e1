"""Depth decoder end to end on raw frames from the independent forward model."""

from __future__ import annotations

import numpy as np
import pytest

from legmocap.capture.kinect2 import synthetic as S
from legmocap.capture.kinect2.decoder import (
    DecoderParams,
    DepthDecoder,
    sensor_intrinsics,
    unpack_codes,
)
from legmocap.capture.kinect2.tables import lut11to16, undistort, xz_tables

PARAMS = S.EXAMPLE_DEPTH_PARAMS


@pytest.fixture(scope="module")
def p0():
    return S.synthetic_p0_tables(3)


@pytest.fixture(scope="module")
def decoders(p0):
    return {
        "numpy": DepthDecoder(PARAMS, p0, backend="numpy"),
        "numba": DepthDecoder(PARAMS, p0, backend="numba"),
    }


@pytest.fixture(scope="module")
def cam():
    return sensor_intrinsics(PARAMS)


def test_lut_matches_the_companding_law():
    lut = lut11to16()
    assert lut[0] == 0 and lut[1024] == 32767
    assert lut[255] == 255 and lut[256] == 256 and lut[257] == 258
    assert lut[1023] == 256 + 128 * (2 + 4 + 8 + 16 + 32) + 127 * 64
    np.testing.assert_array_equal(lut[1025:], -lut[1:1024])
    assert np.all(np.diff(lut[:1024].astype(int)) > 0)


def test_unpack_inverts_pack(rng):
    codes = rng.integers(0, 2048, size=(9, 424, 512)).astype(np.uint16)
    raw = S.pack_codes(codes)
    assert len(raw) == 9 * 298_496
    back = unpack_codes(raw)
    np.testing.assert_array_equal(back[:, :, 1:511], codes[:, :, 1:511])
    assert not back[:, :, [0, 511]].any()


def test_unpack_bit_layout_by_hand():
    # value k of a stream row sits at bit 11 k, LSB first; column c is value
    # (c >> 2) + 128 (c & 3); output row 300 is stream row 335
    codes = np.zeros((1, 424, 512), np.uint16)
    codes[0, 300, 6] = 0x5A5  # column 6 -> value 1 + 256 = 257 -> bit 2827
    raw = np.frombuffer(S.pack_codes(codes), np.uint8)
    row = raw[335 * 704 : 336 * 704]
    bits = np.unpackbits(row, bitorder="little")
    assert bits.sum() == bin(0x5A5).count("1")
    value = sum(int(bits[2827 + i]) << i for i in range(11))
    assert value == 0x5A5


def test_xz_tables_follow_the_pinhole(cam):
    x_table, z_table = xz_tables(PARAMS)
    # libfreenect2's orientation is mirrored: its column c is our column 511 - c
    rays = cam.pixel_rays()
    np.testing.assert_allclose(x_table[:, ::-1] / 8192.0, -rays[..., 0], atol=2e-6)
    np.testing.assert_allclose(
        z_table[:, ::-1], 2083.333 / np.sqrt(1 + (rays**2).sum(-1)), rtol=1e-5
    )
    xp, zp = xz_tables(PARAMS, rows="processing")
    np.testing.assert_array_equal(zp, z_table[::-1])
    xu, yu = undistort(PARAMS, np.array([0.3]), np.array([-0.2]))
    assert np.isfinite(xu).all()


@pytest.mark.parametrize("distance_mm", [600.0, 1200.0, 2500.0, 3600.0, 4400.0])
def test_flat_walls(decoders, cam, p0, distance_mm):
    truth = S.plane_depth(cam, [0.0, 0.0, 1.0], distance_mm)
    raw = S.encode_raw_frame(truth, PARAMS, p0)
    for backend in ("numpy", "numba"):
        depth, ir = decoders[backend].decode(raw)
        valid = depth > 0
        assert valid.mean() > 0.99
        err = np.abs(depth - truth)[valid]
        assert np.median(err) < 1.0
        assert np.percentile(err, 99) < 2.0
        assert np.median(ir[valid]) == pytest.approx(300 * 16 * 4 / 3, rel=0.35)


def test_tilted_wall_with_noise(decoders, cam, p0):
    truth = S.plane_depth(cam, [0.3, -0.2, 1.0], 2000.0)
    raw = S.encode_raw_frame(
        truth, PARAMS, p0, noise_counts=6.0, amplitude=400.0, rng=np.random.default_rng(1)
    )
    depth, _ = decoders["numba"].decode(raw)
    valid = (depth > 0) & (truth > 500) & (truth < 4500)
    assert valid.sum() / ((truth > 500) & (truth < 4500)).sum() > 0.95
    assert np.median(np.abs(depth - truth)[valid]) < 1.0


def test_sphere_and_step_edge(decoders, cam, p0):
    sphere = S.sphere_depth(cam, [150.0, 0.0, 1500.0], 250.0)
    wall = S.plane_depth(cam, [0, 0, 1], 3000.0)
    truth = np.where(sphere > 0, sphere, wall)
    truth[:, :120] = 1000.0  # a step edge 2 m in front of the wall
    raw = S.encode_raw_frame(truth, PARAMS, p0)
    for backend in ("numpy", "numba"):
        depth, _ = decoders[backend].decode(raw)
        valid = depth > 0
        assert np.median(np.abs(depth - truth)[valid]) < 1.0
        on_sphere = valid & (sphere > 0)
        assert on_sphere.sum() > 5000
        assert np.median(np.abs(depth - truth)[on_sphere]) < 1.0
        # the edge-aware filter removes the mixed pixels next to the step, nothing flies
        assert np.abs(depth - truth)[valid].max() < 60.0


def test_numba_equals_numpy(decoders, cam, p0):
    truth = np.where(
        S.sphere_depth(cam, [0, 0, 1200.0], 200.0) > 0,
        S.sphere_depth(cam, [0, 0, 1200.0], 200.0),
        2600.0,
    )
    raw = S.encode_raw_frame(truth, PARAMS, p0, noise_counts=10.0, rng=np.random.default_rng(2))
    d1, i1 = decoders["numpy"].decode(raw)
    d2, i2 = decoders["numba"].decode(raw)
    assert ((d1 > 0) != (d2 > 0)).sum() < 20
    both = (d1 > 0) & (d2 > 0)
    assert np.percentile(np.abs(d1 - d2)[both], 99.9) < 0.01
    np.testing.assert_allclose(i1, i2, rtol=1e-4, atol=0.01)


def test_low_amplitude_saturation_and_range(decoders, cam, p0):
    truth = S.plane_depth(cam, [0, 0, 1], 2000.0)
    amplitude = np.full(truth.shape, 300.0)
    amplitude[:, 200:260] = 1.0  # too dark to measure
    truth[300:340, 100:140] = 300.0  # nearer than min depth
    sat = np.zeros(truth.shape, bool)
    sat[50:80, 400:450] = True
    raw = S.encode_raw_frame(truth, PARAMS, p0, amplitude=amplitude, saturated=sat)
    depth, ir = decoders["numba"].decode(raw)
    assert not depth[:, 202:258].any()
    assert not depth[302:338, 102:138].any()
    assert not depth[52:78, 402:448].any()
    assert np.all(ir[52:78, 402:448] == 65535)
    assert np.median(np.abs(depth - truth)[depth > 0]) < 1.0


def test_filters_off_and_mirror_and_processing_rows(cam, p0):
    truth = S.plane_depth(cam, [0, 0, 1], 1800.0)
    truth[:, :256] = 1000.0
    for params in (
        DecoderParams(bilateral_filter=False, edge_aware_filter=False),
        DecoderParams(table_rows="processing"),
        DecoderParams(mirror=True),
    ):
        raw = S.encode_raw_frame(
            truth[:, ::-1] if params.mirror else truth,
            PARAMS,
            p0,
            mirror=params.mirror,
            table_rows=params.table_rows,
        )
        depth, _ = DepthDecoder(PARAMS, p0, params, backend="numba").decode(raw)
        if params.mirror:
            depth = depth[:, ::-1]
        valid = depth > 0
        assert np.median(np.abs(depth - truth)[valid]) < 1.0
    # the wrong orientation is visible: up to ~2 % at the top and bottom rows
    raw = S.encode_raw_frame(
        S.plane_depth(cam, [0, 0, 1], 4000.0), PARAMS, p0, table_rows="processing"
    )
    depth, _ = DepthDecoder(PARAMS, p0, backend="numba").decode(raw)
    rows = np.nanmedian(np.where(depth > 0, depth, np.nan), axis=1)
    assert np.nanmax(np.abs(rows - 4000.0)) > 20.0


def test_sensor_intrinsics_unmirror():
    k = sensor_intrinsics(PARAMS)
    assert k.cx == pytest.approx(511.5 - PARAMS.cx)
    assert k.cy == pytest.approx(PARAMS.cy - 0.5)
    assert sensor_intrinsics(PARAMS, mirror=True).cx == pytest.approx(PARAMS.cx - 0.5)
