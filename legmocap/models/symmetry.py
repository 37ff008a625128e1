"""The scan's midsagittal plane, and pelvis landmarks made mirror images about it.

Palpating the ASIS and PSIS misplaces each by a few millimetres. The part of a pair's error
that is the same on both sides (both higher, both wider) moves the pelvis frame's origin
and the Harrington hip centre a little. The part that differs (one ASIS higher or more
anterior than the other) turns the frame: the pelvis lists or yaws, and the hip ab/adduction
or rotation carries that angle in every frame. 5 mm is about 1.5 deg of list over a 20 cm
ASIS distance.

The pelvis and the lower trunk of a standing subject are nearly mirror-symmetric. Their
plane of reflective symmetry fixes the list and the yaw, which the ASIS line gives less
reliably. :func:`midsagittal_plane` finds that plane by a symmetric ICP. The pelvis segment's
scan points are reflected about the current plane, each is paired with its nearest scan
point, and the plane is moved to bring the pairs together (point to plane, Gauss-Newton,
pairs trimmed by distance). It starts from the plane normal to RASI - LASI through the
four pelvis landmarks' centroid. :func:`symmetrised_pelvis_landmarks` then replaces each
pair (R, L) with R' = (R + M L) / 2 and L' = M R', where M is the reflection. The
antisymmetric error goes and the symmetric part stays.

The assumption is a symmetric pelvis and trunk surface. That is exact for the simulator's
bodies. Real pelves differ side to side by a few millimetres, and a subject standing with
the weight on one leg is less symmetric still. The option is therefore off by default:
``[model] symmetric_pelvis_landmarks``. ``pelvis_asymmetry`` reports how far the placed
pairs are from mirror images, so a model build can warn about a likely misplaced ASIS
either way.

References: Mitra, N.J., Guibas, L.J., Pauly, M. (2006) Partial and approximate symmetry
detection for 3D geometry. ACM TOG 25:560-568 (symmetry planes by reflection and
registration). Wu, G., et al. (2002) J Biomech 35:543-548 (ISB pelvis frame from the ASIS
and PSIS).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from legmocap.errors import ModelBuildError
from legmocap.geometry.rotations import unit
from legmocap.kinematics.landmarks import pelvis_frame

__all__ = [
    "PELVIS_PAIRS",
    "SymmetryPlane",
    "PelvisAsymmetry",
    "midsagittal_plane",
    "pelvis_asymmetry",
    "symmetrised_pelvis_landmarks",
    "symmetry_entry",
    "symmetry_warning",
]

#: bilateral pelvis landmark pairs (right, left)
PELVIS_PAIRS: tuple[tuple[str, str], ...] = (("RASI", "LASI"), ("RPSI", "LPSI"))

#: fewest reflected points, and least share of them, that must find a partner within
#: ``max_pair_distance_m`` of the final plane for it to be trusted
MIN_PAIRED_POINTS = 200
MIN_PAIRED_FRACTION = 0.5


@dataclass(frozen=True)
class SymmetryPlane:
    """The plane n . x = offset_m (n unit, pointing to the subject's right), with the fit:
    rms_m of the last iteration's paired points' point-to-plane distances, n_paired of
    n_points reflected points that have a partner within the pair distance, iterations
    used, and turned_deg, the angle between the plane's normal and the landmarks' starting
    normal."""

    normal: np.ndarray
    offset_m: float
    rms_m: float
    n_points: int
    n_paired: int
    iterations: int
    turned_deg: float

    def reflect(self, points_m: np.ndarray) -> np.ndarray:
        """Mirror images (..., 3) of points (..., 3) about the plane."""
        p = np.asarray(points_m, float)
        s = p @ self.normal - self.offset_m
        return p - 2.0 * s[..., None] * self.normal


@dataclass(frozen=True)
class PelvisAsymmetry:
    """How far each placed pair is from mirror images: name of the right landmark ->
    |R - M L| in metres, and the pelvis list and yaw (deg) that the pairs' difference gives
    the frame: the placed RASI - LASI line's angles out of the Z axis of the symmetrised
    landmarks' pelvis frame, towards its Y (list, positive: RASI higher) and towards its X
    (yaw, positive: RASI more anterior)."""

    mismatch_m: dict[str, float]
    list_deg: float
    yaw_deg: float


def _start_plane(lm: Mapping[str, np.ndarray]) -> tuple[np.ndarray, float]:
    n = unit(np.asarray(lm["RASI"], float) - np.asarray(lm["LASI"], float))
    centre = np.mean([np.asarray(lm[k], float) for pair in PELVIS_PAIRS for k in pair], axis=0)
    return n, float(n @ centre)


def midsagittal_plane(
    region_m: np.ndarray,
    surface_m: np.ndarray,
    surface_normals: np.ndarray,
    landmarks: Mapping[str, np.ndarray],
    *,
    max_pair_distance_m: float = 0.01,
    max_iterations: int = 40,
    tolerance_rad: float = 1e-5,
) -> SymmetryPlane:
    """The plane of reflective symmetry of ``region_m`` within the surface.

    Parameters
    ----------
    region_m : (n, 3) the points whose mirror images are matched (the pelvis region, both
        sides).
    surface_m, surface_normals : (m, 3) the scan the mirror images are paired with, and
        its unit normals (either sign). Pairing against the whole scan, not the region alone,
        keeps the region's cut edges from pulling the plane.
    landmarks : RASI, LASI, RPSI, LPSI (3,) each: the starting plane.
    max_pair_distance_m : pairs farther apart than this, or than three times the median
        pair distance when that is larger, are left out.

    Raises
    ------
    ModelBuildError
        Fewer than ``MIN_PAIRED_POINTS``, or than ``MIN_PAIRED_FRACTION`` of the region,
        of the mirror images find a partner (one side of the pelvis is missing from the
        scan).
    """
    region = np.asarray(region_m, float)
    surface = np.asarray(surface_m, float)
    normals = unit(np.asarray(surface_normals, float))
    n0, d0 = _start_plane(landmarks)
    centre = region.mean(axis=0)
    p = region - centre
    tree = cKDTree(surface - centre)
    n, d = n0.copy(), d0 - float(n0 @ centre)
    rms, it = np.inf, 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (reported)
        s = p @ n - d
        mirrored = p - 2.0 * s[:, None] * n
        dist, idx = tree.query(mirrored, distance_upper_bound=3.0 * max_pair_distance_m)
        ok = np.isfinite(dist)
        if ok.sum() < MIN_PAIRED_POINTS:
            break
        ok &= dist <= max(max_pair_distance_m, 3.0 * float(np.median(dist[ok])))
        pp, q, m = p[ok], surface[idx[ok]] - centre, normals[idx[ok]]
        sp = s[ok]
        r = np.einsum("ij,ij->i", m, mirrored[ok] - q)
        # d(mirror)/d(turn along u) = -2 ((u.p) n + s u), d/d(offset) = 2 n
        u = unit(np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0]))
        v = np.cross(n, u)
        mn = m @ n
        jac = np.stack(
            [
                -2.0 * ((pp @ u) * mn + sp * (m @ u)),
                -2.0 * ((pp @ v) * mn + sp * (m @ v)),
                2.0 * mn,
            ],
            axis=1,
        )
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        n = unit(n + step[0] * u + step[1] * v)
        d += float(step[2])
        rms = float(np.sqrt(np.mean(r**2)))
        if np.hypot(step[0], step[1]) < tolerance_rad and abs(step[2]) < tolerance_rad * 0.1:
            break
    mirrored = p - 2.0 * (p @ n - d)[:, None] * n
    paired = int(np.sum(tree.query(mirrored, distance_upper_bound=max_pair_distance_m)[0] < np.inf))
    if paired < max(MIN_PAIRED_POINTS, MIN_PAIRED_FRACTION * len(p)):
        raise ModelBuildError(
            f"only {paired} of the pelvis's {len(p)} scan points have a mirror image in the "
            "scan: the pelvis symmetry needs both sides of the pelvis scanned"
        )
    turned = float(np.degrees(np.arccos(np.clip(n @ n0, -1.0, 1.0))))
    return SymmetryPlane(
        normal=n, offset_m=d + float(n @ centre), rms_m=rms, n_points=len(p),
        n_paired=paired, iterations=it, turned_deg=turned,
    )  # fmt: skip


def pelvis_asymmetry(landmarks: Mapping[str, np.ndarray], plane: SymmetryPlane) -> PelvisAsymmetry:
    """How far the placed pelvis pairs are from mirror images about ``plane``."""
    lm = {k: np.asarray(v, float) for k, v in landmarks.items()}
    mismatch = {r: float(np.linalg.norm(lm[r] - plane.reflect(lm[lf]))) for r, lf in PELVIS_PAIRS}
    # the placed frame's Z (RASI - LASI) in the frame of the symmetrised landmarks
    frame, _ = pelvis_frame(symmetrised_pelvis_landmarks(lm, plane))
    zx, zy, zz = frame.T @ unit(lm["RASI"] - lm["LASI"])
    list_deg = float(np.degrees(np.arctan2(zy, zz)))
    yaw_deg = float(np.degrees(np.arctan2(zx, zz)))
    return PelvisAsymmetry(mismatch_m=mismatch, list_deg=list_deg, yaw_deg=yaw_deg)


def symmetrised_pelvis_landmarks(
    landmarks: Mapping[str, np.ndarray], plane: SymmetryPlane
) -> dict[str, np.ndarray]:
    """The landmarks with each pelvis pair replaced by mirror images about ``plane``:
    R' = (R + M L) / 2, L' = M R' (every other landmark unchanged)."""
    out = {k: np.asarray(v, float).copy() for k, v in landmarks.items()}
    for right, left in PELVIS_PAIRS:
        r = 0.5 * (out[right] + plane.reflect(out[left]))
        out[right], out[left] = r, plane.reflect(r)
    return out


def symmetry_entry(provenance: Mapping) -> Mapping | None:
    """A model's ``provenance["pelvis_symmetry"]`` when the build measured the pairs
    (``list_deg``, ``yaw_deg``, ``plane_rms_mm``, ``symmetrised``, maybe ``warning``), else
    None (check off, or no plane found)."""
    entry = provenance.get("pelvis_symmetry") if isinstance(provenance, Mapping) else None
    return entry if isinstance(entry, Mapping) and "list_deg" in entry else None


def symmetry_warning(provenance: Mapping) -> str | None:
    """The warning a model build recorded about its pelvis landmarks (``provenance
    ["pelvis_symmetry"]["warning"]``), or None."""
    entry = symmetry_entry(provenance)
    warning = entry.get("warning") if entry is not None else None
    return str(warning) if warning else None
