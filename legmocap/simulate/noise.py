"""The Kinect v2 depth error model (pure numpy on rendered z-depth images).

- axial noise: sigma_z(z, theta) = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 theta^2 / (pi/2 - theta)^2
  mm (z in m, theta the incidence angle between the surface normal and the line of sight),
  Fankhauser et al. (2015), as implemented in ``Kinect_Smoothing`` (``_axial_noise_pf``);
- flying pixels: edge pixels replaced by a mix of the two depths, then libfreenect2's
  edge-aware rule (``depth_packet_processor.cpp``: differ from both the 3x3 min by > 50 mm
  and max by > 30 mm with max - min > 100 mm) drops most of them;
- grazing dropout: no reading beyond ~80 deg incidence;
- systematic error: a constant offset and a sinusoidal "wiggling" term in z;
- range clip (0.5 - 4.5 m, libfreenect2 defaults) and 1 mm quantisation.

Fankhauser, P. et al. (2015) Kinect v2 for mobile robot navigation: evaluation and modeling.
ICAR, pp. 388-394, doi:10.1109/ICAR.2015.7251485.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "axial_sigma_m",
    "incidence_angle",
    "add_axial_noise",
    "add_flying_pixels",
    "grazing_dropout",
    "systematic_error_m",
    "to_depth_units",
]


def axial_sigma_m(z_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """Fankhauser et al. (2015) axial noise in metres; theta clipped to 88 deg."""
    z = np.asarray(z_m, float)
    th = np.clip(np.asarray(theta_rad, float), 0.0, np.radians(88.0))
    mm = 1.5 - 0.5 * z + 0.3 * z**2 + 0.1 * z**1.5 * th**2 / (np.pi / 2 - th) ** 2
    return 1e-3 * mm


def incidence_angle(normals: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Angle (rad) between unit surface normals (..., 3) and the unit lines of sight (..., 3)."""
    c = np.einsum("...i,...i->...", rays, normals)
    return np.arccos(np.clip(np.abs(c), 0.0, 1.0))


def add_axial_noise(z_m: np.ndarray, theta_rad: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """z + N(0, sigma_z(z, theta)) where z > 0."""
    valid = z_m > 0
    out = z_m.copy()
    out[valid] += rng.standard_normal(valid.sum()) * axial_sigma_m(z_m[valid], theta_rad[valid])
    return out


def _shift(z: np.ndarray, dy: int, dx: int, fill: float) -> np.ndarray:
    """z shifted so that out[y, x] = z[y + dy, x + dx] (fill outside)."""
    out = np.full_like(z, fill)
    h, w = z.shape
    ys, yd = (slice(dy, h), slice(0, h - dy)) if dy >= 0 else (slice(0, h + dy), slice(-dy, h))
    xs, xd = (slice(dx, w), slice(0, w - dx)) if dx >= 0 else (slice(0, w + dx), slice(-dx, w))
    out[yd, xd] = z[ys, xs]
    return out


def add_flying_pixels(
    z_m: np.ndarray,
    rng: np.random.Generator,
    *,
    probability: float,
    edge_filter: bool,
    filter_efficiency: float,
    jump_m: float = 0.04,
) -> np.ndarray:
    """Mix edge pixels with their farthest-differing neighbour, then apply the edge filter.

    A pixel is on an edge when a 4-neighbour differs by more than ``jump_m`` (no-reading
    neighbours count as far background at 8 m, like a missing return). With
    ``probability`` it takes ``w z + (1 - w) z_nb``, w ~ U(0, 1). The libfreenect2 rule
    then removes mixed pixels that differ from both the 3x3 minimum (> 50 mm) and maximum
    (> 30 mm) with a 3x3 range > 100 mm, with ``filter_efficiency`` (the IR-amplitude part of
    the real rule is not simulated).
    """
    z = np.where(z_m > 0, z_m, 8.0).astype(np.float32)
    far = z.copy()
    best = np.zeros_like(z)
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = _shift(z, dy, dx, np.nan)
        d = np.abs(nb - z)
        better = d > best  # NaN compares False
        best[better] = d[better]
        far[better] = nb[better]
    edge = (best > jump_m) & (z_m > 0)
    ys, xs = np.nonzero(edge)
    pick = rng.random(len(ys)) < probability
    ys, xs = ys[pick], xs[pick]
    w = rng.random(len(ys))
    out = z_m.copy()
    fz = far[ys, xs]
    ok = fz < 7.9
    ys, xs, w, fz = ys[ok], xs[ok], w[ok], fz[ok]
    out[ys, xs] = w * z[ys, xs] + (1 - w) * fz
    if edge_filter and len(ys):
        zz = np.pad(np.where(out > 0, out, 8.0), 1, mode="edge")
        win = np.stack([zz[ys + 1 + dy, xs + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        lo, hi = win.min(0), win.max(0)
        v = out[ys, xs]
        reject = (v - lo > 0.05) & (hi - v > 0.03) & (hi - lo > 0.1)
        reject &= rng.random(len(ys)) < filter_efficiency
        out[ys[reject], xs[reject]] = 0.0
    return out


def grazing_dropout(
    z_m: np.ndarray,
    theta_rad: np.ndarray,
    rng: np.random.Generator,
    start_deg: float,
    full_deg: float,
) -> np.ndarray:
    """Drop readings with a probability rising from 0 at ``start_deg`` to 1 at ``full_deg``."""
    p = np.clip((np.degrees(theta_rad) - start_deg) / (full_deg - start_deg), 0.0, 1.0)
    out = z_m.copy()
    out[rng.random(z_m.shape) < p**2] = 0.0
    return out


def systematic_error_m(
    z_m: np.ndarray, offset_m: float, wiggle_amplitude_m: float, wiggle_period_m: float
) -> np.ndarray:
    """Constant offset plus a sinusoidal wiggling error in z (Corti et al. 2016, qualitative;
    the libfreenect2 offset of issue #144 was ~24 mm)."""
    return offset_m + wiggle_amplitude_m * np.sin(2 * np.pi * z_m / wiggle_period_m)


def to_depth_units(
    z_m: np.ndarray, depth_scale: float, min_depth_m: float | None, max_depth_m: float | None
) -> np.ndarray:
    """Clip to the range (0 outside) and quantise to uint16 depth units."""
    z = np.where(np.isfinite(z_m), z_m, 0.0)
    if min_depth_m is not None:
        z = np.where((z >= min_depth_m) & (z <= max_depth_m), z, 0.0)
    return np.clip(np.rint(z * depth_scale), 0, 65535).astype(np.uint16)
