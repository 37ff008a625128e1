"""Background model: per pixel, the nearest background depth minus a margin (the thesis).

A pixel is foreground when its depth is smaller than the threshold
``min over the background frames of the valid depth - background_margin_m``.

Pixels with no background reading in any frame: the background there is unknown. Such
holes are mostly thin (edges, flying pixels removed by the decoder, dark spots), so a hole
pixel takes the smallest threshold found within ``fill_radius_px`` pixels (the nearest
surface around it, the conservative choice: a subject must be in front of it). A hole
with no valid reading in that neighbourhood (sky, out of range, a window) is treated as
far: its threshold is +inf and any valid reading there is foreground.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["background_min_depth", "background_threshold"]


def background_min_depth(background_depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """Smallest valid depth per pixel in metres, (H, W) float32, +inf where never valid.

    background_depth : (B, H, W) or (H, W) uint16 depth units (0 = no reading).
    """
    b = np.asarray(background_depth)
    if b.ndim == 2:
        b = b[None]
    b = np.where(b > 0, b, np.iinfo(np.uint16).max).min(axis=0)
    out = b.astype(np.float32) / np.float32(depth_scale)
    out[b == np.iinfo(np.uint16).max] = np.inf
    return out


def background_threshold(
    background_depth: np.ndarray | None,
    shape: tuple[int, int],
    depth_scale: float,
    margin_m: float,
    fill_radius_px: int = 2,
) -> np.ndarray:
    """Per-pixel foreground threshold in metres, (H, W) float32 (see module docstring).

    background_depth : (B, H, W) uint16 or None (no background: every threshold +inf).
    A pixel with depth z is foreground when ``z < threshold``.
    """
    if background_depth is None:
        return np.full(shape, np.inf, np.float32)
    zmin = background_min_depth(background_depth, depth_scale)
    if zmin.shape != tuple(shape):
        raise ValueError(f"background frames are {zmin.shape}, frames are {tuple(shape)}")
    thr = zmin - np.float32(margin_m)
    holes = ~np.isfinite(zmin)
    if fill_radius_px > 0 and holes.any():
        size = 2 * fill_radius_px + 1
        filled = ndimage.minimum_filter(thr, size=size, mode="nearest")
        thr[holes] = filled[holes]
    return thr
