"""Compare legmocap's joint angles with reference kinematics (marker-based motion capture).

Pure numpy: no files. The steps follow the thesis's validation:

1. **Time alignment.** The reference's times are mapped onto the result's clock,
   ``t_result = t_reference + offset_s``. ``align="timestamps"`` takes the two clocks as they
   are (plus ``offset_s`` when given); ``align="xcorr"`` estimates the offset (beyond
   ``offset_s``) by maximising the Pearson correlation of the two knee flexion curves over
   every lag at which at least half of the shorter curve overlaps.
2. **Resampling.** Both series are interpolated linearly onto one uniform grid over their
   common time span, at the lower of the two sampling rates (or ``rate_hz``). A grid sample
   that falls between untracked (NaN) samples stays NaN and is left out of the statistics.
3. **Cycle.** ``cycle="knee10"`` keeps the movement cycle as the thesis cut it: from the
   reference's knee flexion rising above 10 deg until it falls below 10 deg again (the
   longest such excursion; ``kneeN`` sets another threshold); ``cycle="whole"`` keeps the
   whole common span.
4. **Statistics** per angle over the cycle, differences ``legmocap - reference`` in degrees:
   RMS, mean and SD of the difference, peak difference (maximum of legmocap minus maximum of
   the reference), Pearson r, mean absolute error and range-of-motion error.

The statistics are those of the thesis (RMS, mean, SD, peak difference, r) plus the MAE and
range-of-motion error that peers report (e.g. Clark et al. 2012, Gait Posture 36:372-377).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from legmocap.errors import AnalysisError
from legmocap.kinematics.landmarks import ANGLES

__all__ = [
    "STATISTICS",
    "AngleStats",
    "Comparison",
    "ComparisonSummary",
    "parse_cycle",
    "angle_stats",
    "resample",
    "estimate_offset_xcorr",
    "find_cycle",
    "compare_angles",
    "normalise_cycle",
    "summarise_comparisons",
]

#: The statistics reported per angle, in order (keys of compare.json; degrees except r).
STATISTICS: tuple[str, ...] = (
    "rms",
    "mean_diff",
    "sd_diff",
    "peak_diff",
    "r",
    "mae",
    "rom_error",
)

AngleSeries = Mapping[str, np.ndarray] | np.ndarray


@dataclass(frozen=True)
class AngleStats:
    """Agreement of one angle over the cycle (degrees, except ``r``; NaN when undefined).

    rms : root mean square of the difference; mean_diff, sd_diff : mean and sample SD of
    the difference; peak_diff : max(legmocap) - max(reference); r : Pearson correlation;
    mae : mean absolute difference; rom_error : range of motion of legmocap minus that of
    the reference; n : samples used.
    """

    rms: float
    mean_diff: float
    sd_diff: float
    peak_diff: float
    r: float
    mae: float
    rom_error: float
    n: int

    def to_dict(self) -> dict[str, float | None]:
        """The statistics of ``STATISTICS`` (NaN as None, for JSON)."""
        return {k: _none_if_nan(getattr(self, k)) for k in STATISTICS}


@dataclass(frozen=True)
class Comparison:
    """A comparison of legmocap's angles with a reference over one cycle.

    times_s : (N,) common samples (result clock) inside the cycle;
    legmocap_deg, reference_deg : angle name -> (N,) values in degrees (NaN where missing);
    stats : angle name -> :class:`AngleStats`; cycle_s : (t_start, t_end) on the result
    clock; offset_s : reference time + offset_s = result time; align, cycle : how they
    were made; threshold_deg : the knee flexion threshold of the cycle (None for whole);
    angles : the compared angles, in ``ANGLES`` order.
    """

    times_s: np.ndarray
    legmocap_deg: dict[str, np.ndarray]
    reference_deg: dict[str, np.ndarray]
    stats: dict[str, AngleStats]
    cycle_s: tuple[float, float]
    offset_s: float
    align: str
    cycle: str
    threshold_deg: float | None
    angles: tuple[str, ...] = field(default=())

    @property
    def samples(self) -> int:
        """Number of common samples in the cycle."""
        return int(len(self.times_s))

    def to_dict(self) -> dict:
        """The layout of ``compare.json``::

        {"angles": {name: {"rms": .., "mean_diff": .., "sd_diff": .., "peak_diff": ..,
                           "r": .., "mae": .., "rom_error": ..}, ...},
         "samples": N, "cycle": [t_start, t_end]}
        """
        return {
            "angles": {name: self.stats[name].to_dict() for name in self.angles},
            "samples": self.samples,
            "cycle": [float(self.cycle_s[0]), float(self.cycle_s[1])],
        }


@dataclass(frozen=True)
class ComparisonSummary:
    """Mean and SD (sample SD, ddof=1; NaN for one trial) of each statistic across trials.

    mean, sd : angle name -> statistic name -> value; n_trials : angle name -> trials that
    had the angle.
    """

    mean: dict[str, dict[str, float]]
    sd: dict[str, dict[str, float]]
    n_trials: dict[str, int]
    angles: tuple[str, ...]

    def to_dict(self) -> dict:
        """``{"angles": {name: {stat: {"mean": .., "sd": ..}}}, "n_trials": {name: k}}``."""
        return {
            "angles": {
                a: {
                    s: {"mean": _none_if_nan(self.mean[a][s]), "sd": _none_if_nan(self.sd[a][s])}
                    for s in STATISTICS
                }
                for a in self.angles
            },
            "n_trials": dict(self.n_trials),
        }


def _none_if_nan(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def parse_cycle(cycle: str) -> float | None:
    """``"whole"`` -> None; ``"knee10"`` -> 10.0; ``"knee12.5"`` -> 12.5 (degrees)."""
    text = str(cycle).strip().lower()
    if text == "whole":
        return None
    m = re.fullmatch(r"knee(\d+(?:\.\d*)?)", text)
    if not m:
        raise AnalysisError(
            f"cycle must be 'whole' or 'knee<degrees>' such as 'knee10', got {cycle!r}"
        )
    return float(m.group(1))


# ----------------------------------------------------------------------------- statistics
def angle_stats(legmocap_deg: np.ndarray, reference_deg: np.ndarray) -> AngleStats:
    """Statistics of one angle; samples where either value is NaN are left out.

    legmocap_deg, reference_deg : (N,) degrees on the same samples.
    """
    a = np.asarray(legmocap_deg, float)
    b = np.asarray(reference_deg, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = int(a.size)
    nan = float("nan")
    if n == 0:
        return AngleStats(nan, nan, nan, nan, nan, nan, nan, 0)
    d = a - b
    sd = float(np.std(d, ddof=1)) if n > 1 else nan
    if n > 1 and np.ptp(a) > 0 and np.ptp(b) > 0:
        r = float(np.corrcoef(a, b)[0, 1])
    else:
        r = nan
    return AngleStats(
        rms=float(np.sqrt(np.mean(d * d))),
        mean_diff=float(np.mean(d)),
        sd_diff=sd,
        peak_diff=float(np.max(a) - np.max(b)),
        r=r,
        mae=float(np.mean(np.abs(d))),
        rom_error=float(np.ptp(a) - np.ptp(b)),
        n=n,
    )


# ----------------------------------------------------------------------------- resampling
def resample(times_s: np.ndarray, values: np.ndarray, new_times_s: np.ndarray) -> np.ndarray:
    """Linear interpolation that keeps gaps: NaN outside the span or next to a NaN sample.

    times_s : (T,) increasing; values : (T,) or (T, k); new_times_s : (N,).
    Returns (N,) or (N, k).
    """
    t = np.asarray(times_s, float)
    y = np.asarray(values, float)
    tn = np.asarray(new_times_s, float)
    squeeze = y.ndim == 1
    if squeeze:
        y = y[:, None]
    out = np.full((tn.size, y.shape[1]), np.nan)
    if t.size == 0:
        return out[:, 0] if squeeze else out
    if t.size == 1:
        hit = np.isclose(tn, t[0], rtol=0, atol=1e-9)
        out[hit] = y[0]
        return out[:, 0] if squeeze else out
    j = np.clip(np.searchsorted(t, tn, side="right"), 1, t.size - 1)
    i = j - 1
    eps = 1e-9 * max(1.0, float(np.max(np.abs(t))))
    inside = (tn >= t[0] - eps) & (tn <= t[-1] + eps)
    span = t[j] - t[i]
    w = np.where(span > 0, (tn - t[i]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)[:, None]
    yi, yj = y[i], y[j]
    val = (1 - w) * yi + w * yj
    # exactly on a sample: that sample alone decides (a NaN neighbour does not matter)
    val = np.where(w == 0.0, yi, np.where(w == 1.0, yj, val))
    out[inside] = val[inside]
    return out[:, 0] if squeeze else out


def _sample_interval(times_s: np.ndarray) -> float:
    dt = np.diff(np.asarray(times_s, float))
    dt = dt[dt > 0]
    if dt.size == 0:
        raise AnalysisError("a series needs at least two distinct sample times")
    return float(np.median(dt))


def _fill_gaps(times_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    ok = np.isfinite(values)
    if ok.sum() < 2:
        return values
    return np.interp(times_s, times_s[ok], values[ok])


def estimate_offset_xcorr(
    times_a: np.ndarray,
    knee_a_deg: np.ndarray,
    times_b: np.ndarray,
    knee_b_deg: np.ndarray,
    *,
    dt_s: float | None = None,
    min_overlap: float = 0.5,
) -> tuple[float, float]:
    """Offset that best aligns curve b onto curve a (``t_a = t_b + offset``), and its r.

    Both curves are resampled (gaps filled linearly) onto uniform grids of step ``dt_s``
    (default: the finer of the two sampling intervals); for every integer lag whose overlap
    covers at least ``min_overlap`` of the shorter curve, the Pearson r of the overlapping
    parts is computed; the best lag is refined to sub-sample precision with a parabola
    through its neighbours.

    Returns (offset_s, r at the best lag).
    """
    ta = np.asarray(times_a, float)
    tb = np.asarray(times_b, float)
    dt = dt_s or min(_sample_interval(ta), _sample_interval(tb))
    ga = np.arange(ta[0], ta[-1] + 0.5 * dt, dt)
    gb = np.arange(tb[0], tb[-1] + 0.5 * dt, dt)
    xa = resample(ta, _fill_gaps(ta, np.asarray(knee_a_deg, float)), ga)
    xb = resample(tb, _fill_gaps(tb, np.asarray(knee_b_deg, float)), gb)
    na, nb = xa.size, xb.size
    min_n = max(3, int(math.ceil(min_overlap * min(na, nb))))
    lags = np.arange(-(nb - min_n), na - min_n + 1)
    scores = np.full(lags.size, -np.inf)
    for k, lag in enumerate(lags):
        # sample i of b sits at sample i + lag of a
        a0, b0 = max(0, lag), max(0, -lag)
        m = min(na - a0, nb - b0)
        if m < min_n:
            continue
        sa, sb = xa[a0 : a0 + m], xb[b0 : b0 + m]
        ok = np.isfinite(sa) & np.isfinite(sb)
        if ok.sum() < min_n:
            continue
        sa, sb = sa[ok] - sa[ok].mean(), sb[ok] - sb[ok].mean()
        den = math.sqrt(float(sa @ sa) * float(sb @ sb))
        if den > 0:
            scores[k] = float(sa @ sb) / den
    if not np.isfinite(scores).any():
        raise AnalysisError(
            "cannot align by cross-correlation: the knee flexion curves are flat or too short"
        )
    best = int(np.argmax(scores))
    frac = 0.0
    if 0 < best < lags.size - 1 and np.isfinite(scores[best - 1]) and np.isfinite(scores[best + 1]):
        y0, y1, y2 = scores[best - 1], scores[best], scores[best + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            frac = float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    offset = (ga[0] - gb[0]) + (lags[best] + frac) * dt
    return float(offset), float(scores[best])


# ----------------------------------------------------------------------------- cycle
def find_cycle(
    times_s: np.ndarray, knee_flexion_deg: np.ndarray, threshold_deg: float = 10.0
) -> tuple[float, float]:
    """The movement cycle: knee flexion rising above ``threshold_deg`` until it falls below.

    Of all excursions above the threshold that begin with a rise and end with a fall inside
    the series, the longest is taken. Crossing times are interpolated linearly between
    samples. NaN samples are bridged by linear interpolation.

    Returns (t_start, t_end) in seconds. Raises AnalysisError when there is no such
    excursion.
    """
    t = np.asarray(times_s, float)
    k = _fill_gaps(t, np.asarray(knee_flexion_deg, float))
    if not np.isfinite(k).any():
        raise AnalysisError("no knee flexion samples to find the cycle in")
    above = k > threshold_deg
    rises = np.flatnonzero(~above[:-1] & above[1:]) + 1  # first sample above
    falls = np.flatnonzero(above[:-1] & ~above[1:]) + 1  # first sample below again
    best: tuple[float, float] | None = None
    for r in rises:
        later = falls[falls > r]
        if later.size == 0:
            break
        f = int(later[0])
        t0 = _crossing(t[r - 1], t[r], k[r - 1], k[r], threshold_deg)
        t1 = _crossing(t[f - 1], t[f], k[f - 1], k[f], threshold_deg)
        if best is None or t1 - t0 > best[1] - best[0]:
            best = (t0, t1)
    if best is None:
        peak = float(np.nanmax(k))
        if not rises.size:
            what = f"never rises above {threshold_deg:g} deg (maximum {peak:.1f} deg)"
            if above[0]:
                what = f"is above {threshold_deg:g} deg from the start"
        else:
            what = f"rises above {threshold_deg:g} deg but never falls below it again"
        raise AnalysisError(f"no movement cycle: the reference knee flexion {what}")
    return best


def _crossing(t0: float, t1: float, y0: float, y1: float, level: float) -> float:
    if y1 == y0:
        return float(t0)
    return float(t0 + (level - y0) / (y1 - y0) * (t1 - t0))


# ----------------------------------------------------------------------------- main entry
def _as_dict(angles: AngleSeries, n: int, which: str) -> dict[str, np.ndarray]:
    if isinstance(angles, Mapping):
        out = {}
        for name, v in angles.items():
            if name not in ANGLES:
                continue
            arr = np.asarray(v, float)
            if arr.shape != (n,):
                raise AnalysisError(
                    f"{which} angle {name!r} has {arr.shape[0] if arr.ndim else 0} samples, "
                    f"its times {n}"
                )
            out[name] = arr
        return out
    arr = np.asarray(angles, float)
    if arr.shape != (n, len(ANGLES)):
        raise AnalysisError(
            f"{which} angles must be ({n}, {len(ANGLES)}) in the order of ANGLES, got {arr.shape}"
        )
    return {name: arr[:, i] for i, name in enumerate(ANGLES)}


def _sorted(t: np.ndarray, values: dict[str, np.ndarray]) -> tuple[np.ndarray, dict]:
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    return t[keep], {k: v[order][keep] for k, v in values.items()}


def compare_angles(
    times_a: np.ndarray,
    angles_a: AngleSeries,
    times_b: np.ndarray,
    angles_b: AngleSeries,
    cycle: str = "knee10",
    offset_s: float | None = None,
    align: str = "timestamps",
    *,
    rate_hz: float | None = None,
    angles: Sequence[str] | None = None,
) -> Comparison:
    """Compare legmocap's angles (a) with a reference (b).

    Parameters
    ----------
    times_a : (T,) seconds, legmocap's clock.
    angles_a : name -> (T,) degrees, or (T, 5) degrees in ``ANGLES`` order (NaN = untracked).
    times_b : (R,) seconds, the reference's clock.
    angles_b : name -> (R,) degrees (any subset of ``ANGLES``), or (R, 5).
    cycle : ``"knee10"`` (default; ``"kneeN"`` for another threshold in degrees) or
        ``"whole"``.
    offset_s : added to the reference's times (``t_a = t_b + offset_s``); default 0.
    align : ``"timestamps"`` (use the clocks, plus ``offset_s``) or ``"xcorr"``
        (estimate the remaining offset from knee flexion, see
        :func:`estimate_offset_xcorr`).
    rate_hz : rate of the common samples (default: the lower of the two rates).
    angles : angles to compare (default: every angle of ``ANGLES`` both sides have).

    Raises AnalysisError naming what is missing: no common angle, no common time span,
    no knee flexion to cut the cycle or to align on, no cycle.
    """
    threshold = parse_cycle(cycle)
    if align not in ("timestamps", "xcorr"):
        raise AnalysisError(f"align must be 'timestamps' or 'xcorr', got {align!r}")
    ta = np.asarray(times_a, float).ravel()
    tb = np.asarray(times_b, float).ravel()
    da = _as_dict(angles_a, ta.size, "legmocap")
    db = _as_dict(angles_b, tb.size, "reference")
    ta, da = _sorted(ta, da)
    tb, db = _sorted(tb, db)
    if angles is None:
        names = tuple(n for n in ANGLES if n in da and n in db)
        if not names:
            raise AnalysisError(
                "no angle in common: the reference has "
                f"{', '.join(sorted(db)) or 'no angle'}, legmocap has {', '.join(da) or 'none'}"
            )
    else:
        names = tuple(n for n in ANGLES if n in angles)
        missing = [n for n in names if n not in db]
        if missing:
            raise AnalysisError(f"the reference has no {', '.join(missing)}")
        missing = [n for n in names if n not in da]
        if missing:
            raise AnalysisError(f"the legmocap result has no {', '.join(missing)}")
    needs_knee = threshold is not None or align == "xcorr"
    if needs_knee and not ("knee_flexion" in da and "knee_flexion" in db):
        side = "reference" if "knee_flexion" not in db else "legmocap result"
        why = "to cut the cycle (use cycle 'whole')" if threshold is not None else "to align on"
        raise AnalysisError(f"the {side} has no knee_flexion {why}")
    if ta.size < 2 or tb.size < 2:
        raise AnalysisError(f"too few samples to compare (legmocap {ta.size}, reference {tb.size})")

    offset = float(offset_s or 0.0)
    if align == "xcorr":
        extra, _ = estimate_offset_xcorr(ta, da["knee_flexion"], tb + offset, db["knee_flexion"])
        offset += extra
    tb_shift = tb + offset

    start, stop = max(ta[0], tb_shift[0]), min(ta[-1], tb_shift[-1])
    if not stop > start:
        raise AnalysisError(
            "no common time span: legmocap covers "
            f"{ta[0]:.3f}-{ta[-1]:.3f} s, the reference {tb_shift[0]:.3f}-{tb_shift[-1]:.3f} s"
            f" (offset {offset:+.3f} s); give an offset or align by xcorr"
        )
    dt = 1.0 / rate_hz if rate_hz else max(_sample_interval(ta), _sample_interval(tb))
    n = int(math.floor((stop - start) / dt + 1e-9)) + 1
    grid = start + dt * np.arange(n)
    ra = {k: resample(ta, da[k], grid) for k in names}
    rb = {k: resample(tb_shift, db[k], grid) for k in names}

    if threshold is None:
        cycle_s = (float(grid[0]), float(grid[-1]))
        inside = np.ones(n, bool)
    else:
        cycle_s = find_cycle(grid, rb["knee_flexion"], threshold)
        inside = (grid >= cycle_s[0] - 1e-9) & (grid <= cycle_s[1] + 1e-9)
        if inside.sum() < 2:
            raise AnalysisError(
                f"the cycle {cycle_s[0]:.3f}-{cycle_s[1]:.3f} s holds fewer than 2 samples"
            )
    times = grid[inside]
    ra = {k: v[inside] for k, v in ra.items()}
    rb = {k: v[inside] for k, v in rb.items()}
    stats = {k: angle_stats(ra[k], rb[k]) for k in names}
    return Comparison(
        times_s=times,
        legmocap_deg=ra,
        reference_deg=rb,
        stats=stats,
        cycle_s=cycle_s,
        offset_s=offset,
        align=align,
        cycle=str(cycle).strip().lower(),
        threshold_deg=threshold,
        angles=names,
    )


def normalise_cycle(
    comparison: Comparison, n_points: int = 101
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The curves over 0-100 % of the cycle (as in the thesis's figures).

    Returns (percent (n_points,), legmocap name -> (n_points,), reference name -> (n_points,)).
    """
    t0, t1 = comparison.cycle_s
    pct = np.linspace(0.0, 100.0, n_points)
    t = t0 + (t1 - t0) * pct / 100.0
    ts = comparison.times_s
    a = {k: resample(ts, v, t) for k, v in comparison.legmocap_deg.items()}
    b = {k: resample(ts, v, t) for k, v in comparison.reference_deg.items()}
    # the grid may start a fraction of a sample after the interpolated crossing time
    for d in (a, b):
        for k, v in d.items():
            src = comparison.legmocap_deg[k] if d is a else comparison.reference_deg[k]
            d[k] = np.where(np.isnan(v) & (t < ts[0]), src[0], v)
            d[k] = np.where(np.isnan(d[k]) & (t > ts[-1]), src[-1], d[k])
    return pct, a, b


def summarise_comparisons(comparisons: Sequence[Comparison]) -> ComparisonSummary:
    """Mean and SD of each statistic across trials (NaN statistics are left out)."""
    if not comparisons:
        raise AnalysisError("no comparisons to summarise")
    names = tuple(a for a in ANGLES if any(a in c.stats for c in comparisons))
    mean: dict[str, dict[str, float]] = {}
    sd: dict[str, dict[str, float]] = {}
    count: dict[str, int] = {}
    for a in names:
        have = [c.stats[a] for c in comparisons if a in c.stats]
        count[a] = len(have)
        mean[a], sd[a] = {}, {}
        for s in STATISTICS:
            v = np.array([getattr(st, s) for st in have], float)
            v = v[np.isfinite(v)]
            mean[a][s] = float(v.mean()) if v.size else float("nan")
            sd[a][s] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
    return ComparisonSummary(mean=mean, sd=sd, n_trials=count, angles=names)
