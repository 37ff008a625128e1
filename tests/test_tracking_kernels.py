"""Compiled solver kernels against numpy statements of the same quantities: the chain's
poses and joint axes (``chain.chain_state`` / ``chain_state_reference``), and the
data-to-model term (``kernels.data_rows``: edge matches dropped, per-segment and robust
weights, point-to-plane and point-to-point rows through the chain's Jacobian) and the
visibility rows (``kernels.visibility_rows``: free space, silhouette, coverage)."""

from __future__ import annotations

import numpy as np
import pytest
from _tracking_fixtures import make_model, pose

from legmocap.tracking import terms
from legmocap.tracking.chain import MOVES, chain_state, chain_state_reference, point_jacobian
from legmocap.tracking.kernels import (
    ROBUST_KERNELS,
    data_rows,
    nearest_set_pixels,
    visibility_rows,
)


def _reference(st, points, seg, idx, dist, xm, nw, pw, max_tan, left_w, kernels, scales, alpha):
    """The term in numpy, row by row (what data_to_model computed before it was compiled);
    kernels (names) and scales per segment."""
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
    r = np.linalg.norm(e, axis=1)
    robust = np.zeros(len(s))
    for k, (name, scale) in enumerate(zip(kernels, scales, strict=True)):
        robust[s == k] = terms.robust_weights(r[s == k], name, scale)
    base = seg_w[s] * robust * pw[idx[ok]]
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
    # the pelvis has a kernel and scale of its own (``pelvis_robust_kernel``)
    kernels = [ROBUST_KERNELS[(ROBUST_KERNELS.index(kernel) + 1) % 4]] + [kernel] * (n_seg - 1)
    scales = np.r_[0.005, np.full(n_seg - 1, 0.01)]
    want = _reference(st, points, seg, idx, dist, xm, nw, pw, 0.012, 0.5, kernels, scales, alpha)
    H, g, wsum, seg_out, dist_out = data_rows(
        points, seg, idx, dist, xm, nw, pw, 0.012, True, 0.5,
        np.array([ROBUST_KERNELS.index(k) for k in kernels]), scales, alpha, st.axes, st.centres,
        MOVES, n_seg,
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


def _visibility_reference(st, x, s, pw, u, v, d, fg, mask, crop, fx, fy, tau, near, kernel,
                          scale):  # fmt: skip
    """The visibility rows in numpy (what model_to_data computed before it was compiled)."""
    z = x[:, 2]
    occluded = fg & (d > 0) & (d < z - near)
    tested = (d > 0) & ~occluded
    explained = fg & (np.abs(z - d) <= near)
    leg = s < 4
    cover = (np.bincount(s[explained & leg], minlength=4)[:4],
             np.bincount(s[tested & leg], minlength=4)[:4])  # fmt: skip
    rows = []  # (x, segment, D, r, weight)
    front = fg & (d > 0) & (z < d - tau)
    D = np.zeros((int(front.sum()), 3))
    D[:, 2] = 1.0
    rows.append((x[front], s[front], D, z[front] - (d[front] - tau), pw[front]))
    free = ~fg & (d > 0) & (d > z + tau)
    r0, r1, c0, c1 = crop
    rr, cc = np.round(v[free]).astype(int), np.round(u[free]).astype(int)
    ok = (rr >= r0) & (rr < r1) & (cc >= c0) & (cc < c1)
    tr, tc = nearest_set_pixels(mask, rr[ok], cc[ok], crop)
    xf, zf, sf, wf = x[free][ok], z[free][ok], s[free][ok], pw[free][ok]
    one, zero = np.ones(len(xf)), np.zeros(len(xf))
    rows.append((xf, sf, np.column_stack([one, zero, -xf[:, 0] / zf]),
                 (u[free][ok] - tc) * zf / fx, wf))  # fmt: skip
    rows.append((xf, sf, np.column_stack([zero, one, -xf[:, 1] / zf]),
                 (v[free][ok] - tr) * zf / fy, wf))  # fmt: skip
    n = len(st.q)
    H, g, sq = np.zeros((n, n)), np.zeros(n), 0.0
    for xs, ss, Ds, rs, ws in rows:
        w = terms.robust_weights(rs, kernel, scale) * ws
        A = np.einsum("mi,mij->mj", Ds, point_jacobian(st, xs, ss))
        H += A.T @ (A * w[:, None])
        g += A.T @ (w * rs)
        sq += float(np.sum(rs**2))
    return H, g, sq, cover


@pytest.mark.parametrize("kernel", ROBUST_KERNELS)
@pytest.mark.parametrize("left_thigh", [False, True])
def test_compiled_visibility_rows_match_numpy(kernel: str, left_thigh: bool) -> None:
    model, _ = make_model(left_thigh=left_thigh)
    q = pose(model, hip_deg=(20, -5, 10), knee_deg=30, ankle_deg=-5)
    if left_thigh:
        q = np.r_[q, np.radians([10.0, -3.0, 0.0])]
    st = chain_state(model, q)
    rng = np.random.default_rng(7)
    m, (H_px, W_px) = 500, (60, 80)
    mask = np.zeros((H_px, W_px), bool)
    mask[20:45, 30:50] = True
    u, v = rng.uniform(0, W_px - 1, m), rng.uniform(0, H_px - 1, m)
    x = np.column_stack([rng.normal(0, 0.2, m), rng.normal(0, 0.2, m), rng.uniform(1.2, 1.8, m)])
    s = rng.integers(0, len(st.poses), m)
    fg = mask[np.round(v).astype(int), np.round(u).astype(int)]
    d = x[:, 2] + rng.normal(0, 0.03, m)
    d[rng.random(m) < 0.1] = 0.0  # no reading
    pw = rng.random(m)
    crop = (10, 55, 20, 70)
    args = (0.01, 0.02, kernel, 0.01)
    want = _visibility_reference(st, x, s, pw, u, v, d, fg, mask, crop, 365.0, 365.0, *args)
    H, g, sq, explained, tested = visibility_rows(
        x, s, pw, u, v, d, fg, mask, crop, 365.0, 365.0, 0.01, 0.02, ROBUST_KERNELS.index(kernel),
        0.01, st.axes, st.centres, MOVES, len(st.poses),
    )  # fmt: skip
    assert want[0].any() and tested.sum() > explained.sum() > 0
    np.testing.assert_allclose(terms.normal_equations(H), want[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g, want[1], rtol=1e-10, atol=1e-12)
    assert sq == pytest.approx(want[2], rel=1e-12)
    np.testing.assert_array_equal(explained, want[3][0])
    np.testing.assert_array_equal(tested, want[3][1])
