"""Procedural closed surfaces: swept generalised cylinders with rounded caps.

A sweep is a centre line ``c(s)`` with two unit directions ``e1(s)``, ``e2(s)`` across it and
four half-widths per station (``+e1``, ``-e1``, ``+e2``, ``-e2``). Each quadrant of a cross
section is a quarter ellipse, so neighbouring quadrants meet with a common tangent (C1).
Both ends are closed by elliptic caps ending in a pole vertex, so the mesh is a closed,
consistently oriented (outward) triangle surface. With ``n_around`` = 48 the chord error of
a 9 cm radius is 0.2 mm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

__all__ = ["Sweep", "sweep_mesh", "ellipsoid_mesh", "profile", "merge_meshes"]


def profile(stations: list[tuple[float, ...]]) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth (monotone-preserving cubic, PCHIP) profile through ``(s, v1, v2, ...)`` rows.

    Returns f(s) -> (len(s), n_values).
    """
    table = np.asarray(stations, float)
    interp = PchipInterpolator(table[:, 0], table[:, 1:], axis=0, extrapolate=True)

    def f(s: np.ndarray) -> np.ndarray:
        return interp(np.clip(s, table[0, 0], table[-1, 0]))

    return f


@dataclass(frozen=True)
class Sweep:
    """A swept surface between stations s0 < s1 (metres along the centre line).

    centre(s) -> (n, 3); axes(s) -> (e1 (n, 3), e2 (n, 3)) unit, perpendicular to the
    centre line; widths(s) -> (n, 4) half-widths along +e1, -e1, +e2, -e2 (metres);
    cap0_m / cap1_m : lengths of the rounded end caps; step_m : station spacing.
    ``e1 x e2`` must point along increasing s for outward-facing triangles.
    """

    centre: Callable[[np.ndarray], np.ndarray]
    axes: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    widths: Callable[[np.ndarray], np.ndarray]
    s0: float
    s1: float
    cap0_m: float
    cap1_m: float
    step_m: float = 0.008
    n_around: int = 48
    n_cap: int = 10


def _stations(sw: Sweep) -> tuple[np.ndarray, np.ndarray]:
    """Stations s and their width scale (cos u on the caps, 1 on the body)."""
    a, b = sw.s0 + sw.cap0_m, sw.s1 - sw.cap1_m
    n_body = 1 if b - a < 1e-9 else max(2, int(np.ceil((b - a) / sw.step_m)) + 1)
    body = np.linspace(a, b, n_body)
    u = np.linspace(0.0, np.pi / 2, sw.n_cap + 1)[1:-1]  # tip excluded (pole)
    cap0 = sw.s0 + sw.cap0_m * (1 - np.sin(u))[::-1]
    cap1 = sw.s1 - sw.cap1_m * (1 - np.sin(u))
    s = np.concatenate([cap0, body, cap1])
    scale = np.concatenate([np.cos(u)[::-1], np.ones(n_body), np.cos(u)])
    return s, scale


def sweep_mesh(sw: Sweep) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and outward triangles (m, 3) of a closed swept surface."""
    s, scale = _stations(sw)
    c = sw.centre(s)
    e1, e2 = sw.axes(s)
    w = sw.widths(s) * scale[:, None]
    phi = np.linspace(0.0, 2 * np.pi, sw.n_around, endpoint=False)
    cos, sin = np.cos(phi), np.sin(phi)
    ra = np.where(cos[None, :] >= 0, w[:, 0:1], w[:, 1:2]) * cos[None, :]
    rb = np.where(sin[None, :] >= 0, w[:, 2:3], w[:, 3:4]) * sin[None, :]
    rings = c[:, None, :] + ra[..., None] * e1[:, None, :] + rb[..., None] * e2[:, None, :]
    k, n = rings.shape[:2]
    pole0 = sw.centre(np.array([sw.s0]))[0]
    pole1 = sw.centre(np.array([sw.s1]))[0]
    verts = np.concatenate([rings.reshape(-1, 3), pole0[None], pole1[None]])
    idx = np.arange(k * n).reshape(k, n)
    nxt = np.roll(idx, -1, axis=1)
    # quads between rings: (i, j) (i, j+1) (i+1, j+1) (i+1, j); e1 x e2 along +s -> outward
    a, b, cc, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    tris = [np.stack([a, cc, b], -1).reshape(-1, 3), np.stack([a, d, cc], -1).reshape(-1, 3)]
    p0, p1 = k * n, k * n + 1
    tris.append(np.stack([np.full(n, p0), idx[0], nxt[0]], -1))
    tris.append(np.stack([np.full(n, p1), nxt[-1], idx[-1]], -1))
    return verts, np.concatenate(tris).astype(np.int64)


def ellipsoid_mesh(
    centre: np.ndarray, radii: np.ndarray, rotation: np.ndarray | None = None, n: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """A closed ellipsoid (latitude-longitude mesh), radii along the rotation's columns."""
    r = np.eye(3) if rotation is None else np.asarray(rotation, float)
    radii = np.asarray(radii, float)
    centre = np.asarray(centre, float)
    axis = r[:, 2]
    sw = Sweep(
        centre=lambda s: centre + s[:, None] * radii[2] * axis,
        axes=lambda s: (np.tile(r[:, 0], (len(s), 1)), np.tile(r[:, 1], (len(s), 1))),
        widths=lambda s: np.column_stack(
            [np.full(len(s), radii[0])] * 2 + [np.full(len(s), radii[1])] * 2
        ),
        s0=-1.0,
        s1=1.0,
        cap0_m=1.0,
        cap1_m=1.0,
        step_m=1.0,
        n_around=n,
        n_cap=n // 2,
    )
    return sweep_mesh(sw)


def merge_meshes(
    parts: list[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate meshes: vertices (n, 3), triangles (m, 3), part index per vertex (n,)."""
    verts, tris, part = [], [], []
    offset = 0
    for k, (v, t) in enumerate(parts):
        verts.append(v)
        tris.append(t + offset)
        part.append(np.full(len(v), k))
        offset += len(v)
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(part)
