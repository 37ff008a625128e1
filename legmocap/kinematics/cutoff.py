"""Does the low-pass's cut-off suit the trial? Residual analysis (Winter 2009, *Biomechanics
and Motor Control of Human Movement*, 4th ed., section 3.4.4.3).

The thesis's 2 Hz suits its slow movements. A faster one (gait, a kick) has content above
it, which the filter takes out of the exported angles: on simulated gait at 15 Hz the 2 Hz
filter leaves the knee 5.3 deg RMS (12 deg at the peaks) from the truth, against 2.0 deg
for the raw angles and 2.7 at 3 Hz.

For each cut-off ``fc`` the residual ``R(fc)`` is the RMS of raw minus filtered. At cut-offs
where only noise is left above ``fc``, ``R`` falls on a straight line to the Nyquist
frequency; that line's value at 0 Hz, ``a``, estimates the noise's RMS, and the cut-off
where ``R`` has fallen to ``a`` takes out about as much signal as it leaves noise in. The
line is fitted over ``NOISE_BAND`` of the Nyquist frequency; where the signal still has
content there (gait sampled at 15 Hz), ``a`` comes out high and the suggested cut-off low:
on the cautious side.

:func:`cutoff_advice` names the angles from which the configured cut-off takes much more
than noise: ``R(cutoff)`` above ``SIGNAL_FACTOR`` x the noise and above it by more than
``SIGNAL_MIN_DEG``, with the cut-off where ``R`` falls to the noise above
``SUGGEST_FACTOR`` x the configured one. The noise of an angle is its own ``a`` or, when
lower, the median of the trial's angles' (one sensor, one tracker): a movement with content
up to the Nyquist frequency (the kick at 15 Hz: the knee's ``a`` 7 deg, the others' 0.2-1.8)
otherwise passes its own content for noise. ``legmocap track`` and the report print it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legmocap.kinematics.filtering import filter_trajectory

__all__ = [
    "NOISE_BAND",
    "SIGNAL_FACTOR",
    "SIGNAL_MIN_DEG",
    "SUGGEST_FACTOR",
    "CutoffAdvice",
    "residuals",
    "residual_cutoff",
    "cutoff_advice",
]

#: the fractions of the Nyquist frequency between which the noise line is fitted
NOISE_BAND = (0.6, 0.95)
#: cut-offs are tried in steps of this (Hz)
STEP_HZ = 0.25
#: the filter takes signal when R(cutoff) exceeds this many times the noise estimate ...
SIGNAL_FACTOR = 2.0
#: ... and the noise estimate by this much (deg)
SIGNAL_MIN_DEG = 1.0
#: and the residual analysis's cut-off exceeds this many times the configured one
SUGGEST_FACTOR = 1.25
#: fewest finite samples an angle needs to be analysed
MIN_SAMPLES = 20


@dataclass(frozen=True)
class CutoffAdvice:
    """One angle the configured cut-off distorts: ``change_deg`` = R(cutoff), the RMS of
    raw minus filtered; ``noise_deg`` = the residual analysis's noise estimate;
    ``suggested_hz`` = its cut-off."""

    angle: str
    change_deg: float
    noise_deg: float
    suggested_hz: float


def residuals(
    x: np.ndarray,
    fs_hz: float,
    cutoffs_hz: np.ndarray,
    order: int = 2,
    times_s: np.ndarray | None = None,
) -> np.ndarray:
    """(n_cutoffs,) RMS of x minus x low-passed at each cut-off (x: (T,) with NaN gaps,
    filtered in runs by :func:`filtering.filter_trajectory`; NaN when nothing is finite)."""
    x = np.asarray(x, float)
    out = np.full(len(cutoffs_hz), np.nan)
    for i, fc in enumerate(cutoffs_hz):
        xf = filter_trajectory(x[:, None], fs_hz, float(fc), order, times_s=times_s)[:, 0]
        d = (x - xf)[np.isfinite(x)]
        if len(d):
            out[i] = float(np.sqrt(np.mean(d**2)))
    return out


def residual_cutoff(
    x: np.ndarray, fs_hz: float, order: int = 2, times_s: np.ndarray | None = None
) -> tuple[float, float]:
    """(suggested cut-off Hz, noise RMS estimate) of one trajectory x (T,) by residual
    analysis (module docstring); (NaN, NaN) with fewer than MIN_SAMPLES finite samples."""
    cutoffs, r = _residual_curve(x, fs_hz, order, times_s)
    noise = _noise_line(cutoffs, r, fs_hz)
    if not np.isfinite(noise):
        return float("nan"), float("nan")
    return _crossing(cutoffs, r, noise), noise


def _residual_curve(
    x: np.ndarray, fs_hz: float, order: int, times_s: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The cut-offs tried (STEP_HZ up to 0.96 x Nyquist) and x's residual at each (NaN
    everywhere with fewer than MIN_SAMPLES finite samples)."""
    x = np.asarray(x, float)
    cutoffs = np.arange(STEP_HZ, 0.96 * 0.5 * fs_hz, STEP_HZ)
    if np.sum(np.isfinite(x)) < MIN_SAMPLES:
        return cutoffs, np.full(len(cutoffs), np.nan)
    return cutoffs, residuals(x, fs_hz, cutoffs, order, times_s)


def _noise_line(cutoffs: np.ndarray, r: np.ndarray, fs_hz: float) -> float:
    """The intercept at 0 Hz of the line fitted to the residual over NOISE_BAND (NaN when
    fewer than two residuals lie there)."""
    nyquist = 0.5 * fs_hz
    band = (cutoffs >= NOISE_BAND[0] * nyquist) & (cutoffs <= NOISE_BAND[1] * nyquist)
    band &= np.isfinite(r)
    if band.sum() < 2:
        return float("nan")
    return max(float(np.polyfit(cutoffs[band], r[band], 1)[1]), 0.0)


def _crossing(cutoffs: np.ndarray, r: np.ndarray, level: float) -> float:
    below = np.flatnonzero(np.isfinite(r) & (r <= level))
    if not len(below):
        return float(cutoffs[-1])
    i = int(below[0])
    if i == 0:
        return float(cutoffs[0])
    # linear interpolation between the last cut-off above the level and the first below
    r0, r1 = r[i - 1], r[i]
    f = (r0 - level) / (r0 - r1) if r0 > r1 else 1.0
    return float(cutoffs[i - 1] + f * STEP_HZ)


def cutoff_advice(
    angles_deg: np.ndarray,
    names: tuple[str, ...] | list[str],
    fs_hz: float,
    cutoff_hz: float,
    order: int = 2,
    times_s: np.ndarray | None = None,
) -> tuple[CutoffAdvice, ...]:
    """The angles (columns of the raw angles (T, n) deg, NaN where not measured) from which
    a low-pass at ``cutoff_hz`` takes much more than noise (module docstring)."""
    angles_deg = np.asarray(angles_deg, float)
    if not 0 < cutoff_hz < 0.5 * fs_hz:
        return ()
    curves = [_residual_curve(angles_deg[:, k], fs_hz, order, times_s) for k in range(len(names))]
    own = np.array([_noise_line(c, r, fs_hz) for c, r in curves])
    if not np.any(np.isfinite(own)):
        return ()
    typical = float(np.nanmedian(own))
    out = []
    for k, name in enumerate(names):
        if not np.isfinite(own[k]):
            continue
        noise = min(float(own[k]), typical)
        suggested = _crossing(*curves[k], noise)
        x = angles_deg[:, k]
        change = float(residuals(x, fs_hz, np.array([cutoff_hz]), order, times_s)[0])
        if (
            change > SIGNAL_FACTOR * noise
            and change > noise + SIGNAL_MIN_DEG
            and suggested > SUGGEST_FACTOR * cutoff_hz
        ):
            out.append(CutoffAdvice(name, change, noise, suggested))
    return tuple(out)
