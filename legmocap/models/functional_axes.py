"""A model whose knee axis is a functional one (``tracking.axis_calibration``).

The thigh's anatomical frame takes its mediolateral direction from the epicondyles
(``docs/conventions.md``: Z = RKNE - RKNM orthogonalised to the long axis), the model's
hinge from the same line. :func:`with_knee_axis` turns both to a calibrated axis: the two
epicondyle landmarks rotate about their midpoint (RKJC and their distance unchanged) onto
the axis, and the hinge takes it. The scan pose is unchanged (the hinge's reference
rotation stays), so are the other segments and landmarks.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from legmocap.errors import ModelBuildError
from legmocap.geometry.rotations import unit
from legmocap.models.articulated import ArticulatedModel

__all__ = ["with_knee_axis"]

#: a calibrated axis farther than this from the placed one is refused (deg)
MAX_TURN_DEG = 20.0


def with_knee_axis(
    model: ArticulatedModel, axis_thigh: np.ndarray, provenance: dict | None = None
) -> ArticulatedModel:
    """The model with its knee hinge and epicondyles turned to ``axis_thigh`` (3,), a
    direction in the thigh's segment frame (either sense: the placed axis's is kept).
    ``provenance`` is stored under ``functional_knee_axis`` in the model's provenance.
    Raises ModelBuildError for a degenerate axis or one more than MAX_TURN_DEG from the placed
    axis (a calibration gone wrong, not an epicondyle misplaced)."""
    axis = np.asarray(axis_thigh, float).reshape(-1)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
        raise ModelBuildError("the knee axis must be 3 finite numbers, not all zero")
    placed = unit(np.asarray(model.knee_axis_thigh, float))
    axis = unit(axis)
    if axis @ placed < 0:
        axis = -axis
    turned = float(np.degrees(np.arccos(np.clip(axis @ placed, -1.0, 1.0))))
    if turned > MAX_TURN_DEG:
        raise ModelBuildError(
            f"the knee axis is {turned:.1f} deg from the epicondyles' (at most "
            f"{MAX_TURN_DEG:.0f}): not a calibration of this model"
        )
    segments = list(model.segments)
    k = next((i for i, s in enumerate(segments) if s.name == "thigh"), None)
    if k is None or not {"RKNE", "RKNM"} <= set(segments[k].landmarks_m):
        raise ModelBuildError("the model's thigh carries no RKNE and RKNM")
    landmarks = dict(segments[k].landmarks_m)
    lateral, medial = (np.asarray(landmarks[n], float) for n in ("RKNE", "RKNM"))
    mid, half = 0.5 * (lateral + medial), 0.5 * float(np.linalg.norm(lateral - medial))
    sense = 1.0 if (lateral - medial) @ axis >= 0 else -1.0
    landmarks["RKNE"] = mid + sense * half * axis
    landmarks["RKNM"] = mid - sense * half * axis
    segments[k] = replace(segments[k], landmarks_m=landmarks)
    prov = dict(model.provenance)
    prov["functional_knee_axis"] = {"turned_deg": round(turned, 3), **(provenance or {})}
    return replace(model, segments=tuple(segments), knee_axis_thigh=axis, provenance=prov)
