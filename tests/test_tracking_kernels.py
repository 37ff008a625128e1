"""Compiled solver kernels against numpy statements of the same quantities: the chain's
poses and joint axes (``chain.chain_state`` / ``chain_state_reference``), and the
data-to-model term (``kernels.data_rows``: edge matches dropped, per-segment and robust
weights, point-to-plane and point-to-point rows through the chain's Jacobian)."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import make_model, pose

from legmocap.tracking import terms
from legmocap.tracking.chain import MOVES, chain_state, chain_state_reference, point_jacobian
from legmocap.tracking.kernels import ROBUST_KERNELS, data_rows


def _reference(st, points, seg, idx, dist, xm, nw, pw, max_tan, left_w, kernel, scale, alpha):
    """The term in numpy, row by row (what data_to_model computed before it was compiled)."""
    e = xm - points
    ok = seg >= 0
    if max_tan > 0:
        dn = np.einsum("ij,ij->i", e, nw)
        edge = ok & (np.einsum("ij,ij->i", e, e) - dn * dn > max_tan**2)
        ok &= ~edge
        seg = np.where(edge, -1, seg)
        dist = np.where(edge, np.inf, dist)
    s, e, x, n_ = seg[ok], e[ok], xm[ok], nw[ok]
    counts = np.bincount(s, minlength=len(st.poses)).astype(float)
    seg_w = len(s) / max(np.count_nonzero(counts), 1) / np.maximum(counts, 20.0)
    seg_w[4:] *= left_w
    base = seg_w[s] * terms.robust_weights(np.linalg.norm(e, axis=1), kernel, scale)
    base *= pw[idx[ok]]
    J = point_jacobian(st, x, s)  # (m, 3, n)
    rows = [(np.einsum("mi,mij->mj", n_, J), np.einsum("mi,mi->m", n_, e), alpha * base)]
    rows += [(J[:, a], e[:, a], (1 - alpha) * base) for a in range(3)]
    H = sum(A.T @ (A * w[:, None]) for A, _, w in rows)
    g = sum(A.T @ (w * r) for A, r, w in rows)
    return H, g, base.sum(), seg, dist


@pytest.mark.parametrize("kernel", ROBUST_KERNELS)
@pytest.mark.parametrize("alpha", [1.0, 0.7])
@pytest.mark.parametrize("left_thigh", [False, True])
def test_compiled_data_term_matches_numpy(kernel: str, alpha: float, left_thigh: bool) -> None:
    model, _ = make_model(left_thigh=left_thigh)
    q = pose(model, hip_deg=(30, 5, -10), knee_deg=40, ankle_deg=10)
    if left_thigh:
        q = np.r_[q, np.radians([-15.0, 4.0, 0.0])]
    st = chain_state(model, q)
    n_seg = len(st.poses)
    rng = np.random.default_rng(3)
    m = 400
    points = rng.normal(size=(m, 3)) * 0.1 + [0.0, 0.0, 1.5]
    seg = rng.integers(-1, n_seg, m)
    seg[:5] = 1  # a segment with few matches weighs by max(count, 20)
    xm = points + rng.normal(size=(m, 3)) * 0.01
    nw = rng.normal(size=(m, 3))
    nw /= np.linalg.norm(nw, axis=1, keepdims=True)
    idx = rng.integers(0, 50, m)
    pw = rng.random(50)
    dist = np.linalg.norm(xm - points, axis=1)
    args = (0.012, 0.5, kernel, 0.01, alpha)
    want = _reference(st, points, seg, idx, dist, xm, nw, pw, *args)
    H, g, wsum, seg_out, dist_out = data_rows(
        points, seg, idx, dist, xm, nw, pw, 0.012, True, 0.5, ROBUST_KERNELS.index(kernel),
        0.01, alpha, st.axes, st.centres, MOVES, n_seg,
    )  # fmt: skip
    assert (seg_out < 0).sum() > (seg < 0).sum()  # some matches were dropped as edges
    np.testing.assert_array_equal(seg_out, want[3])
    np.testing.assert_array_equal(dist_out, want[4])
    np.testing.assert_allclose(terms.normal_equations(H), want[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g, want[1], rtol=1e-10, atol=1e-12)
    assert wsum == pytest.approx(want[2], rel=1e-12)


@pytest.mark.parametrize("left_thigh", [False, True])
def test_compiled_chain_matches_numpy(left_thigh: bool) -> None:
    model, _ = make_model(left_thigh=left_thigh)
    rng = np.random.default_rng(5)
    for _ in range(50):
        hip, pelvis = tuple(rng.normal(0, 30, 3)), tuple(rng.normal(0, 20, 3))
        q = pose(model, hip_deg=hip, knee_deg=rng.uniform(0, 110), ankle_deg=rng.normal(0, 15),
                 pelvis_rot_deg=pelvis)  # fmt: skip
        if left_thigh:
            q = np.r_[q, rng.normal(0, 0.4, 3)]
        got, want = chain_state(model, q), chain_state_reference(model, q)
        for a in ("poses", "axes", "centres"):
            np.testing.assert_allclose(getattr(got, a), getattr(want, a), atol=1e-14)
