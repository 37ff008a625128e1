"""Checks of the landmarks and segments a model is built from.

Each problem is a one-line :class:`ModelBuildError` that names the landmark (or segment)
and the measured value, so the person who marked the scan knows what to fix.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree

from legmocap.config import ModelConfig
from legmocap.errors import ModelBuildError
from legmocap.kinematics.landmarks import (
    LANDMARKS,
    OPTIONAL_LANDMARKS,
    joint_centres,
    pelvis_frame,
)

__all__ = [
    "check_landmark_names",
    "check_landmark_positions",
    "check_landmarks_on_surface",
    "check_anatomy",
    "check_landmarks",
    "check_segment_points",
]

_KNOWN = LANDMARKS + OPTIONAL_LANDMARKS


def check_landmark_names(landmarks: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Unknown, missing or non-finite landmarks; returns name -> (3,) float64 copies."""
    unknown = [n for n in landmarks if n not in _KNOWN]
    if unknown:
        raise ModelBuildError(f"unknown landmark {', '.join(unknown)} (known: {', '.join(_KNOWN)})")
    missing = [n for n in LANDMARKS if n not in landmarks]
    if missing:
        raise ModelBuildError(f"missing landmark {', '.join(missing)}")
    out = {}
    for name in _KNOWN:
        if name not in landmarks:
            continue
        xyz = np.asarray(landmarks[name], float).reshape(-1)
        if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
            raise ModelBuildError(f"landmark {name} is not 3 finite coordinates ({xyz})")
        out[name] = xyz
    return out


def check_landmark_positions(landmarks: dict[str, np.ndarray], config: ModelConfig) -> None:
    """Duplicated landmarks: two names marked at (nearly) the same place."""
    names = list(landmarks)
    xyz = np.stack([landmarks[n] for n in names])
    dist = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if dist[i, j] < config.min_landmark_separation_m:
                raise ModelBuildError(
                    f"landmarks {names[i]} and {names[j]} are duplicated: "
                    f"{1000 * dist[i, j]:.1f} mm apart "
                    f"(at least {1000 * config.min_landmark_separation_m:.1f} mm expected)"
                )


def check_landmarks_on_surface(
    landmarks: dict[str, np.ndarray], points_m: np.ndarray, config: ModelConfig
) -> dict[str, float]:
    """Landmarks farther than ``max_landmark_distance_m`` from the scan surface.

    The distance is to the nearest scan point (the scans are dense: mm spacing).
    Returns name -> distance (m) of every landmark.
    """
    names = list(landmarks)
    tree = cKDTree(np.asarray(points_m, float))
    d, _ = tree.query(np.stack([landmarks[n] for n in names]))
    distances = {n: float(v) for n, v in zip(names, d, strict=True)}
    far = [n for n in names if distances[n] > config.max_landmark_distance_m]
    if far:
        what = ", ".join(f"{n} {1000 * distances[n]:.1f} mm" for n in far)
        raise ModelBuildError(
            f"landmark{'s' if len(far) > 1 else ''} far from the scan surface: {what} "
            f"(limit {1000 * config.max_landmark_distance_m:.0f} mm)"
        )
    return distances


def check_anatomy(landmarks: dict[str, np.ndarray], config: ModelConfig) -> None:
    """Anatomically impossible landmarks: ASIS distance, knee above hip, swapped sides."""
    pw = float(np.linalg.norm(landmarks["RASI"] - landmarks["LASI"]))
    if not config.asis_distance_min_m <= pw <= config.asis_distance_max_m:
        raise ModelBuildError(
            f"RASI-LASI distance {pw:.3f} m is outside "
            f"{config.asis_distance_min_m:.2f}-{config.asis_distance_max_m:.2f} m"
        )
    pd = float(
        np.linalg.norm(
            0.5 * (landmarks["RASI"] + landmarks["LASI"])
            - 0.5 * (landmarks["RPSI"] + landmarks["LPSI"])
        )
    )
    if pd < 0.05:
        raise ModelBuildError(f"mid-ASIS to mid-PSIS distance {pd:.3f} m is implausibly small")
    r_p, _ = pelvis_frame(landmarks)
    up, right = r_p[:, 1], r_p[:, 2]
    jc = joint_centres(landmarks)
    knee_above_hip = float(np.dot(jc["RKJC"] - jc["RHJC"], up))
    if knee_above_hip >= 0:
        raise ModelBuildError(
            f"knee above hip: RKJC is {knee_above_hip:.3f} m above RHJC along the pelvis "
            "superior axis"
        )
    ankle_above_hip = float(np.dot(jc["RAJC"] - jc["RHJC"], up))
    if ankle_above_hip >= 0:
        raise ModelBuildError(
            f"ankle above hip: RAJC is {ankle_above_hip:.3f} m above RHJC along the pelvis "
            "superior axis"
        )
    for lateral, medial in (("RKNE", "RKNM"), ("RANK", "RANM"), ("RMT5", "RMT1")):
        d = float(np.dot(landmarks[lateral] - landmarks[medial], right))
        if d <= 0:
            raise ModelBuildError(
                f"{lateral} is {abs(d):.3f} m medial of {medial} (lateral and medial swapped?)"
            )


def check_landmarks(
    landmarks: Mapping[str, np.ndarray], points_m: np.ndarray, config: ModelConfig
) -> dict[str, np.ndarray]:
    """Every landmark check; returns the validated landmarks (name -> (3,) float64)."""
    checked = check_landmark_names(landmarks)
    check_landmark_positions(checked, config)
    check_landmarks_on_surface(checked, points_m, config)
    check_anatomy(checked, config)
    return checked


def check_segment_points(counts: Mapping[str, int], config: ModelConfig) -> None:
    """A segment left with fewer than ``min_segment_points`` after cutting is an error."""
    few = [(n, c) for n, c in counts.items() if c < config.min_segment_points]
    if few:
        what = ", ".join(f"{n} has {c}" for n, c in few)
        raise ModelBuildError(
            f"too few points after segmentation: {what} (at least {config.min_segment_points} "
            "needed; does the scan cover pelvis, thigh, shank and foot?)"
        )
