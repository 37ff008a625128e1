"""Whether the trial's low-pass cut-off suits its movement (``kinematics.cutoff``: residual
analysis, Winter 2009): ``legmocap track`` and the report say so when the configured
cut-off (the thesis's 2 Hz by default) takes much more than noise out of an angle, and
which cut-off the residual analysis suggests.

Measured on the simulated trials (seed 0, 20 cases; docs/result-format.md): the 2 Hz filter
leaves clean gait's knee 4.7 deg RMS from the truth (raw 0.3) and the realistic kick's 6.0
(raw 1.5). The advice fires for gait and the kick (knee, and hip flexion or ankle), at 4.1-8.7
Hz, where the filtered angles are back within 0.35 deg of the raw ones, and once for a slow
movement: the small body's realistic rotation, whose hip rotation the 2 Hz filter takes from
0.68 to 1.30 deg RMS. It never fires for flex90 or abduction.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from legmocap.kinematics.cutoff import CutoffAdvice, cutoff_advice
from legmocap.kinematics.filtering import sampling_rate_hz
from legmocap.kinematics.landmarks import ANGLES

__all__ = ["trial_cutoff_advice", "configured_cutoff_advice", "advice_text"]


def trial_cutoff_advice(trial: Any, cutoff_hz: float, order: int = 2) -> tuple[CutoffAdvice, ...]:
    """The angles of a tracked trial (``TrialResult``: its raw angles where measured) from
    which a low-pass at ``cutoff_hz`` takes much more than noise."""
    times = np.asarray(trial.times_s, float)
    fs = sampling_rate_hz(times)
    if fs is None:
        return ()
    deg = np.degrees(np.asarray(trial.angles_rad_raw, float))
    return cutoff_advice(deg, ANGLES, fs, cutoff_hz, order, times_s=times)


def configured_cutoff_advice(
    trial: Any, track_cfg: Mapping[str, Any]
) -> tuple[tuple[CutoffAdvice, ...], float]:
    """:func:`trial_cutoff_advice` at the cut-off and order of a result file's ``[track]``
    config (``Result.config["track"]``), and that cut-off; nothing when the config has
    none or the trial no raw angle."""
    cutoff = track_cfg.get("filter_cutoff_hz")
    if not isinstance(cutoff, int | float) or not np.any(np.isfinite(trial.angles_rad_raw)):
        return (), float("nan")
    order = int(track_cfg.get("filter_order", 2))
    return trial_cutoff_advice(trial, float(cutoff), order), float(cutoff)


def advice_text(advice: tuple[CutoffAdvice, ...], cutoff_hz: float) -> str:
    """One sentence: what the cut-off does to which angles, and what to do."""
    parts = [f"{a.angle.replace('_', ' ')} by {a.change_deg:.1f} deg RMS" for a in advice]
    noise = [f"{a.noise_deg:.1f}" for a in advice]
    worst = f"{', '.join(parts)} (its noise about {', '.join(noise)} deg)"
    suggested = max(a.suggested_hz for a in advice)
    return (
        f"the {cutoff_hz:g} Hz low-pass changes {worst}: the movement is faster than the "
        f"cut-off passes; residual analysis (Winter 2009) suggests about {suggested:.1f} Hz "
        f"(`legmocap refilter RESULT --cutoff {suggested:.1f} -o NEW.h5` filters the raw "
        f"coordinates again without tracking)"
    )
