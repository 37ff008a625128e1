"""Motion artifacts: pixels among many without a reading are treated as no reading.

A Kinect v2 depth frame is decoded from phase images taken one after the other
(Sarbolandi et al. 2015). Where the scene moves fast (a kicking foot, a swinging
shank) the sub-exposures see different surfaces: the decoder rejects many of those pixels
(no reading) and turns the rest into mixed depths between the limb and what is behind it.
The mixed depths pass background subtraction in coherent bands that outlier removal keeps,
pull the fit off the limb (data term) and push the limb out of its own place (the
visibility terms read them as observed surface or background). What gives the band away is
the density of pixels with no reading around it: a still subject has none inside its
silhouette and a few along grazing edges, a motion-blurred edge about half.

:func:`hole_dense_mask` marks every pixel whose (2 r + 1)^2 window holds at least a given
fraction of pixels without a reading; the frame processor then treats them as no reading,
so that no term of the fit reads them (``PreprocessConfig.motion_artifact_radius_px``).
Compiled: numpy's summed-area table of the same counts takes 4 ms a frame, this 0.6 ms.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["hole_dense_mask"]


@numba.njit(cache=True)
def _hole_dense(depth, r, min_count):  # pragma: no cover - jitted
    # separable sliding window: per row, the count of pixels with no reading over 2r+1
    # columns; then a running sum of those over 2r+1 rows (clipped at the image border)
    H, W = depth.shape
    h = np.zeros((H, W), np.int32)
    for i in range(H):
        run = 0
        for j in range(min(r, W)):
            run += depth[i, j] == 0
        for j in range(W):
            if j + r < W:
                run += depth[i, j + r] == 0
            if j - r - 1 >= 0:
                run -= depth[i, j - r - 1] == 0
            h[i, j] = run
    out = np.zeros((H, W), np.bool_)
    col = np.zeros(W, np.int32)
    for i in range(min(r, H)):
        for j in range(W):
            col[j] += h[i, j]
    for i in range(H):
        if i + r < H:
            for j in range(W):
                col[j] += h[i + r, j]
        if i - r - 1 >= 0:
            for j in range(W):
                col[j] -= h[i - r - 1, j]
        for j in range(W):
            out[i, j] = col[j] >= min_count
    return out


def hole_dense_mask(depth: np.ndarray, radius_px: int, min_fraction: float) -> np.ndarray:
    """Pixels with many neighbours without a reading.

    depth : (H, W) raw readings, 0 = no reading; radius_px : the window's half-width r
    (0: no pixel is marked); min_fraction : the fraction of the (2 r + 1)^2 window without
    a reading that marks its centre (pixels beyond the image border count as read).
    Returns (H, W) bool.
    """
    depth = np.asarray(depth)
    if radius_px <= 0:
        return np.zeros(depth.shape, bool)
    window = (2 * radius_px + 1) ** 2
    min_count = max(int(np.ceil(min_fraction * window - 1e-9)), 1)
    return _hole_dense(np.ascontiguousarray(depth), int(radius_px), min_count)
