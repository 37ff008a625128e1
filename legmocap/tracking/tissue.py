"""The trial's soft-tissue state: a segment's surface offset along its normals from the scan's.

The scan is taken at another time than the trials, and a thigh's soft tissue is rarely in
the same state (relaxed standing for the scan, muscles working in the trial; a few
millimetres of girth). An articulated fit cannot take up a uniform growth of a segment:
seen from the side, the segment's fit moves it toward or away from the sensor instead, and
the joint centre it carries moves with it. Its neighbours then turn to follow: a thigh 3 mm
off in the model lists a pelvis held by its lateral hip by about 2 deg (docs/tracking.md,
"Measurements (session 16)").

A growth and a shift differ across the visible arc of a limb: a shift ``s`` toward the
sensor moves a surface point along its normal by ``s cos(phi)`` (phi: the angle between the
normal and the view ray), a growth ``g`` by ``g`` everywhere, the silhouette's edges too. So
at a fitted pose, the segment's point-to-plane residuals ``r = n . (x - p)`` (data x, model
point p, outward normal n) are fitted by least squares with a small rigid motion of the
segment (6 unknowns, ``n . t + (p x n) . w``) plus the growth (``g``): the growth is what no
rigid motion explains. Measured on the simulated flex90 (thigh, first good frame, medium
and small body, seeds 0 and 1; docs/tracking.md, session 17): -3.1 to -3.4 mm (the model
outside the data: it shrinks) with only the scan's thigh 3 mm thicker, -2.8 to -3.3 mm
realistic; 0.1 +- 0.15 mm clean (abduction, session 16).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from legmocap.config import TrackConfig
from legmocap.models.articulated import ArticulatedModel

__all__ = ["surface_offset_m", "tissue_profile", "with_surface_offset"]


#: the joint centres (model attributes, segment frame) at each limb's ends
_ENDS = {
    "thigh": ("hip_in_thigh_m", "knee_in_thigh_m"),
    "shank": ("knee_in_shank_m", "ankle_in_shank_m"),
}


def tissue_profile(model: ArticulatedModel, name: str, local_m: np.ndarray) -> np.ndarray:
    """(n,) the share of a limb's offset at points (n, 3) of its frame: sin(pi s), s the
    position along the line between its joint centres (0 and 1 at the joints: soft tissue
    is thickest mid-segment, the ends are bone: trochanter, condyles, malleoli)."""
    a, b = (np.asarray(getattr(model, attr), float) for attr in _ENDS[name])
    s = (np.asarray(local_m, float) - a) @ (b - a) / float((b - a) @ (b - a))
    return np.sin(np.pi * np.clip(s, 0.0, 1.0))


def surface_offset_m(
    points: np.ndarray,
    segment: np.ndarray,
    distance: np.ndarray,
    model_points: np.ndarray,
    model_normals: np.ndarray,
    k: int,
    config: TrackConfig,
    profile: np.ndarray | None = None,
) -> tuple[float, int]:
    """(offset (m) to add along segment k's outward normals so that its surface meets the
    data, number of matches used) from one frame's correspondences at a fitted pose.

    points (n, 3) data; segment, distance (n,) each point's match (``terms.correspondences``);
    model_points, model_normals (n, 3) the matched model point and its outward normal
    (camera frame); profile (n,) the offset's share at each match (:func:`tissue_profile`;
    None: 1, a uniform offset). Matches within ``config.inlier_distance_m`` are used. NaN
    and 0 when fewer than 100 remain."""
    m = (segment == k) & (distance < config.inlier_distance_m)
    if int(m.sum()) < 100:
        return float("nan"), 0
    x, p, n = points[m], model_points[m], model_normals[m]
    share = np.ones(len(n)) if profile is None else np.asarray(profile, float)[m]
    r = np.einsum("ij,ij->i", n, x - p)
    # r = n . t + (p x n) . w + g share: a rigid increment (t, w) of the segment plus growth
    A = np.column_stack([n, np.cross(p, n), share])
    sol, *_ = np.linalg.lstsq(A, r, rcond=None)
    return float(sol[6]), int(m.sum())


def with_surface_offset(model: ArticulatedModel, offsets_m: dict[str, float]) -> ArticulatedModel:
    """The model with the named segments' points moved along their normals by their offset
    times :func:`tissue_profile` (the landmarks, frames and joints as they are)."""

    def moved(s):
        share = tissue_profile(model, s.name, s.points_m)[:, None]
        return replace(s, points_m=s.points_m + offsets_m[s.name] * share * s.normals)

    return replace(model, segments=tuple(
        moved(s) if offsets_m.get(s.name) else s for s in model.segments
    ))  # fmt: skip
