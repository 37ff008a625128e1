"""Whether the subject's model fits a tracked trial: a segment whose surface fits far worse
than the others' points at its model, not at the tracking.

The model's surfaces are the scan's, cut and articulated at the marked landmarks. A
misplaced landmark can leave a segment that no pose fits: in the simulated sessions
(30 realistic trials, 2 bodies x 3 landmark draws x 5 movements) the thigh, shank and foot
fit at a median RMS of 2.3-3.8 mm, except the foot of one draw whose lateral malleolus
was marked 7.8 mm low (its ankle transition plane tilted 8 deg): 5.1-7.0 mm, with the
whole leg fitted 4 deg turned. ``legmocap track`` prints a warning for such a segment.
"""

from __future__ import annotations

import numpy as np

from legmocap.models.articulated import SEGMENTS

__all__ = [
    "POOR_FIT_MIN_M",
    "POOR_FIT_FACTOR",
    "PLACING_LANDMARKS",
    "poorly_fitted",
    "advice",
]

#: a leg segment fits poorly above this median RMS residual (m) ...
POOR_FIT_MIN_M = 0.0045
#: ... and this many times the median of the other leg segments'
POOR_FIT_FACTOR = 1.6
#: the landmarks that place each leg segment's scan region and joints (its own, and those
#: of the joint centres and transition planes that bound it; ``models.segmentation``)
PLACING_LANDMARKS: dict[str, tuple[str, ...]] = {
    "thigh": ("RASI", "LASI", "RPSI", "LPSI", "RKNE", "RKNM"),
    "shank": ("RKNE", "RKNM", "RANK", "RANM"),
    "foot": ("RANK", "RANM", "RHEE", "RMT1", "RMT5"),
}


def poorly_fitted(segment_fit_m: np.ndarray) -> tuple[str, ...]:
    """The leg segments (thigh, shank, foot) whose median RMS residual (4,) m
    (``TrialResult.segment_fit_m``, pelvis first) is above ``POOR_FIT_MIN_M`` and above
    ``POOR_FIT_FACTOR`` times the median of the other two (the pelvis, which holds the
    trunk's and the arm's edges, is not judged)."""
    fit = np.asarray(segment_fit_m, float)
    out = []
    for k in (1, 2, 3):
        others = fit[[j for j in (1, 2, 3) if j != k]]
        others = others[np.isfinite(others)]
        if not np.isfinite(fit[k]) or not len(others):
            continue
        if fit[k] > POOR_FIT_MIN_M and fit[k] > POOR_FIT_FACTOR * float(np.median(others)):
            out.append(SEGMENTS[k])
    return tuple(out)


def advice(segment: str) -> str:
    """What a user does about a poorly fitted leg segment (the warning's last clause)."""
    return (
        "the model may be wrong there; check the scan and the landmarks that place the "
        f"{segment} ({', '.join(PLACING_LANDMARKS[segment])})"
    )
