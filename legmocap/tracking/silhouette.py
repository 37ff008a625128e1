"""A hinge placed by the image-plane silhouette of a blurred limb.

A shank swinging fast leaves almost no depth reading: the Kinect v2 takes its phase images
one after the other, and a pixel whose depth changes within the exposure decodes to a mixed
value or to none (Sarbolandi et al. 2015). The pixels the limb swept are then unread or
hold mixed depths, but the pixels around them still show the background: the limb cannot
be there. In a lateral view the knee's flexion turns the shank in the image plane, so its
silhouette shows the knee angle even when its depth does not.

:func:`hinge_from_silhouette` sweeps one hinge coordinate over a range and counts, for each
value, the distal segments' camera-facing model samples that project onto background
observed behind them (free space, as the model-to-data term's silhouette rows). The values
with the fewest such samples (counts smoothed over neighbouring values) form a run: the
limb lies inside the blurred region there. The run's centre is the estimate; the caller
takes it only when the limb fits inside the blurred region (few samples on free space).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legmocap.geometry.camera import CameraIntrinsics
from legmocap.models.articulated import ArticulatedModel, forward_kinematics
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.kernels import visible_samples

__all__ = ["HingeSweep", "hinge_from_silhouette"]

#: sweep step (rad) and half-width (rad) around the start value
STEP_RAD = np.radians(1.0)
SPAN_RAD = np.radians(60.0)
#: the free-space counts are averaged over SMOOTH consecutive values; the values whose
#: average is within RUN_SLACK of the lowest form the best run
SMOOTH = 9
RUN_SLACK = 1.0


@dataclass(frozen=True)
class HingeSweep:
    """The result of a sweep: value (rad) the best run's centre; violations the (smoothed)
    count of samples on free space there; n_samples the camera-facing samples of the swept
    segments in the image there."""

    value: float
    violations: int
    n_samples: int


def _free_space_counts(
    model: ArticulatedModel,
    index: ModelIndex,
    depth_m: np.ndarray,
    foreground: np.ndarray,
    intrinsics: CameraIntrinsics,
    q_all: np.ndarray,
    segments: tuple[int, ...],
    margin_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(n,) samples of ``segments`` on free space, and (n,) samples in the image, for each
    row of q_all (n, 11)."""
    sp, sn, sseg, sw = index.samples
    keep = np.isin(sseg, segments)
    sp, sn, sseg, sw = (np.ascontiguousarray(a[keep]) for a in (sp, sn, sseg, sw))
    dist = np.asarray(intrinsics.distortion, float)
    depth = np.ascontiguousarray(depth_m, dtype=float)
    fg = np.ascontiguousarray(foreground, dtype=bool)
    poses = forward_kinematics(model, q_all)
    free = np.zeros(len(q_all), int)
    seen = np.zeros(len(q_all), int)
    for k in range(len(q_all)):
        _, x, _, _, _, _, d, f = visible_samples(
            np.ascontiguousarray(poses[k]), sp, sn, sseg, sw, float(intrinsics.fx),
            float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy), dist, depth, fg,
        )  # fmt: skip
        free[k] = int(np.count_nonzero((d > 0) & ~f & (d > x[:, 2] + margin_m)))
        seen[k] = len(x)
    return free, seen


def hinge_from_silhouette(
    model: ArticulatedModel,
    index: ModelIndex,
    depth_m: np.ndarray,
    foreground: np.ndarray,
    intrinsics: CameraIntrinsics,
    q: np.ndarray,
    coordinate: int,
    segments: tuple[int, ...],
    limits_rad: tuple[float, float],
    margin_m: float,
    span_rad: float = SPAN_RAD,
    step_rad: float = STEP_RAD,
) -> HingeSweep | None:
    """Sweep q[coordinate] over q[coordinate] +- span_rad (within limits_rad) and return the
    centre of the run of values whose distal ``segments`` (indices) put the fewest
    camera-facing samples on free space (background observed more than margin_m behind
    them; counts averaged over SMOOTH neighbouring values). None when no sample of the
    segments is in the image.

    depth_m, foreground : (H, W) the frame's observed depth (0: no reading) and subject mask.
    """
    lo = max(float(q[coordinate]) - span_rad, limits_rad[0])
    hi = min(float(q[coordinate]) + span_rad, limits_rad[1])
    if hi <= lo:
        return None
    values = np.arange(lo, hi + 0.5 * step_rad, step_rad)
    q_all = np.repeat(np.asarray(q, float)[None, :], len(values), axis=0)
    q_all[:, coordinate] = values
    free, seen = _free_space_counts(
        model, index, depth_m, foreground, intrinsics, q_all, segments, margin_m
    )
    if not np.any(seen):
        return None
    # the counts of a few hundred random samples are noisy: the valley of the smoothed
    # counts, not one low value, is where the limb lies
    smooth = np.convolve(np.pad(free.astype(float), SMOOTH // 2, mode="edge"),
                         np.ones(SMOOTH) / SMOOTH, mode="valid")  # fmt: skip
    best = float(smooth.min())
    good = smooth <= best + RUN_SLACK
    # runs of consecutive good values: [start, end) index pairs
    edges = np.diff(np.concatenate([[0], good.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    lowest = int(np.argmin(smooth))
    k = int(np.flatnonzero((starts <= lowest) & (lowest < ends))[0])  # the run holding it
    centre = 0.5 * (values[starts[k]] + values[ends[k] - 1])
    at = int(np.argmin(np.abs(values - centre)))
    return HingeSweep(
        value=float(centre),
        violations=int(round(smooth[at])),
        n_samples=int(seen[at]),
    )
