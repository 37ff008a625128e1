"""Zero-lag Butterworth low-pass of trajectories with gaps (the thesis: 2nd order, 2 Hz).

A Butterworth low-pass of ``order`` (per pass, 2 by default) is run forward and backward
(``scipy.signal.filtfilt``): no phase lag, and the magnitude response is the square of one
pass, so the zero-lag filter is of order ``2 * order`` and one pass's -3 dB point would
become -6 dB. The design cut-off is therefore corrected (Winter 2009, *Biomechanics and
Motor Control of Human Movement*, 4th ed., section 3.4.4.3) so that the **zero-lag
filter's -3 dB point is at ``cutoff_hz``**:
``tan(pi f_design / fs) = tan(pi cutoff_hz / fs) / (2^(1/2) - 1)^(1/(2 order))``
(f_design = 2.47 Hz for 2 Hz at order 2 and 30 Hz). ``correct_cutoff=False`` designs at
``cutoff_hz``.

Trajectories have gaps: rows with any NaN are untracked frames. Each run of finite rows is
filtered on its own (time gaps longer than 1.5 sampling intervals also split runs); the
ends of a run are padded by odd (point-symmetric) extension of up to three cut-off periods,
which keeps the end values and slopes; a run shorter than ``min_run`` samples is copied
unfiltered; gaps stay NaN (they are never filled).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

__all__ = [
    "sampling_rate_hz",
    "butterworth_coefficients",
    "effective_design_cutoff_hz",
    "tracked_runs",
    "filter_trajectory",
    "unwrap_rotvec",
    "filter_coordinates",
]


def sampling_rate_hz(times_s: np.ndarray) -> float | None:
    """1 / the median frame interval of ``times_s`` (None with fewer than two frames or no
    positive interval)."""
    steps = np.diff(np.asarray(times_s, float))
    if not len(steps) or not np.median(steps) > 0:
        return None
    return float(1.0 / np.median(steps))


def effective_design_cutoff_hz(
    fs_hz: float, cutoff_hz: float, order: int = 2, correct_cutoff: bool = True
) -> float:
    """Cut-off of one pass so that the forward-backward filter is -3 dB at ``cutoff_hz``."""
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ValueError(f"cut-off {cutoff_hz} Hz must lie in (0, {fs_hz / 2}) Hz")
    if not correct_cutoff:
        return float(cutoff_hz)
    c = (2.0**0.5 - 1.0) ** (1.0 / (2 * order))
    w = np.tan(np.pi * cutoff_hz / fs_hz) / c
    return float(np.arctan(w) * fs_hz / np.pi)


def butterworth_coefficients(
    fs_hz: float, cutoff_hz: float = 2.0, order: int = 2, correct_cutoff: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of one pass of the low-pass (see module docstring)."""
    fd = effective_design_cutoff_hz(fs_hz, cutoff_hz, order, correct_cutoff)
    fd = min(fd, 0.499 * fs_hz)
    b, a = signal.butter(order, fd, btype="low", fs=fs_hz)
    return b, a


def tracked_runs(
    valid: np.ndarray, times_s: np.ndarray | None = None, max_gap_factor: float = 1.5
) -> list[tuple[int, int]]:
    """[start, stop) index ranges of consecutive valid samples (time gaps split runs)."""
    valid = np.asarray(valid, bool)
    brk = np.zeros(len(valid), bool)
    if times_s is not None and len(times_s) > 2:
        dt = np.diff(np.asarray(times_s, float))
        step = np.median(dt)
        brk[1:] = dt > max_gap_factor * step
    runs = []
    start = None
    for i, ok in enumerate(valid):
        if ok and start is not None and brk[i]:
            runs.append((start, i))
            start = i
        elif ok and start is None:
            start = i
        elif not ok and start is not None:
            runs.append((start, i))
            start = None
    if start is not None:
        runs.append((start, len(valid)))
    return runs


def filter_trajectory(
    x: np.ndarray,
    fs_hz: float,
    cutoff_hz: float = 2.0,
    order: int = 2,
    *,
    times_s: np.ndarray | None = None,
    correct_cutoff: bool = True,
    min_run: int = 4,
) -> np.ndarray:
    """Zero-lag low-pass of x (T, ...) along time, run by run (see module docstring).

    Rows (time samples) with any NaN are gaps and stay NaN. Returns a new (T, ...) array.
    """
    x = np.asarray(x, float)
    flat = x.reshape(len(x), -1)
    out = np.full_like(flat, np.nan)
    valid = np.all(np.isfinite(flat), axis=1)
    b, a = butterworth_coefficients(fs_hz, cutoff_hz, order, correct_cutoff)
    pad_max = int(np.ceil(3.0 * fs_hz / cutoff_hz))
    for start, stop in tracked_runs(valid, times_s):
        seg = flat[start:stop]
        n = stop - start
        if n < min_run:
            out[start:stop] = seg
            continue
        pad = min(n - 1, pad_max)
        out[start:stop] = signal.filtfilt(b, a, seg, axis=0, padtype="odd", padlen=pad)
    return out.reshape(x.shape)


def unwrap_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (T, 3) made continuous in time (NaN rows kept).

    ``r`` and ``r (1 - 2 pi / |r|)`` are the same rotation; each sample takes the one nearer
    to the previous valid sample, so that a turn through 180 deg does not jump.
    """
    r = np.array(rotvec, float)
    prev = None
    for t in range(len(r)):
        if not np.all(np.isfinite(r[t])):
            continue
        if prev is not None:
            angle = np.linalg.norm(r[t])
            if angle > 1e-9:
                axis = r[t] / angle
                cands = [axis * (angle + 2 * np.pi * j) for j in (-2, -1, 0, 1)]
                r[t] = min(cands, key=lambda c: np.linalg.norm(c - prev))
        prev = r[t]
    return r


def filter_coordinates(
    q: np.ndarray,
    fs_hz: float,
    cutoff_hz: float = 2.0,
    order: int = 2,
    *,
    times_s: np.ndarray | None = None,
    rotvec_columns: slice = slice(3, 6),
    correct_cutoff: bool = True,
    column_gaps: dict[int, np.ndarray] | None = None,
) -> np.ndarray:
    """Low-pass generalised coordinates q (T, n) (NaN rows = untracked, kept NaN).

    The rotation-vector columns are unwrapped first (:func:`unwrap_rotvec`), so the filter
    sees a continuous orientation; every other column is an angle or a position.
    column_gaps : {column: (T,) bool} frames where that column alone was not measured (the
    ankle of a frame whose foot was not seen): the column is filtered in runs of its own
    that these frames split, so that no filtered sample mixes in the unmeasured values,
    which it keeps unfiltered (a complete chain for the other segments; not a measurement).
    """
    q = np.array(q, float)
    q[:, rotvec_columns] = unwrap_rotvec(q[:, rotvec_columns])
    out = filter_trajectory(
        q, fs_hz, cutoff_hz, order, times_s=times_s, correct_cutoff=correct_cutoff
    )
    for col, gaps in (column_gaps or {}).items():
        gaps = np.asarray(gaps, bool)
        if not gaps.any():
            continue
        x = np.where(gaps | ~np.all(np.isfinite(q), axis=1), np.nan, q[:, col])
        xf = filter_trajectory(
            x, fs_hz, cutoff_hz, order, times_s=times_s, correct_cutoff=correct_cutoff
        )
        out[:, col] = np.where(gaps, q[:, col], xf)
    return out
