"""Figures of the report (matplotlib, headless: ``Figure`` objects, never ``pyplot``).

- :func:`plot_angle_curves`: the five angles over 0-100 % of the movement cycle, legmocap
  against the reference, one panel per angle with Pearson r in the corner (the layout of
  the thesis's Figures 5 and 6);
- :func:`plot_fit_quality`: RMS residual, inlier fraction and frame status per frame;
- :func:`plot_model_views`: the model's surface points over the observed cloud at a few
  frames, seen from the front and from the side, in the lab frame.

:func:`figure_png` renders a figure to PNG bytes.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from legmocap.kinematics.landmarks import ANGLES

__all__ = [
    "ANGLE_LABELS",
    "STATUS_COLOURS",
    "ModelView",
    "plot_angle_curves",
    "plot_fit_quality",
    "plot_model_views",
    "figure_png",
]

#: Axis labels of the five angles (positive direction first, as in conventions.md).
ANGLE_LABELS: dict[str, str] = {
    "hip_flexion": "Hip flexion (+) / extension (−)",
    "hip_adduction": "Hip adduction (+) / abduction (−)",
    "hip_internal_rotation": "Hip internal (+) / external (−) rot.",
    "knee_flexion": "Knee flexion (+) / extension (−)",
    "ankle_dorsiflexion": "Ankle dorsiflexion (+) / plantarfl. (−)",
}
#: Frame status -> colour (status names of the result file).
STATUS_COLOURS: dict[str, str] = {
    "tracked": "#2ca02c",
    "reinitialised": "#ff7f0e",
    "failed": "#d62728",
    "no_data": "#9e9e9e",
}
_SEGMENT_COLOURS = {"pelvis": "#4c72b0", "thigh": "#dd8452", "shank": "#55a868", "foot": "#c44e52"}
_LEGMOCAP = {"color": "#1f5fbf", "lw": 2.0}
_REFERENCE = {"color": "black", "lw": 1.6, "ls": "--"}


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """The figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def plot_angle_curves(
    percent: np.ndarray,
    legmocap_deg: Mapping[str, np.ndarray],
    reference_deg: Mapping[str, np.ndarray] | None = None,
    r: Mapping[str, float] | None = None,
    *,
    title: str = "",
    legmocap_label: str = "legmocap (Kinect v2)",
    reference_label: str = "reference",
    x_label: str = "Movement cycle (%)",
) -> Figure:
    """Five panels (2 x 3, the sixth holds the legend), angle (deg) over the cycle (%).

    percent : (N,) 0-100; legmocap_deg / reference_deg : angle name -> (N,) degrees;
    r : angle name -> Pearson r, written in each panel's upper right corner.
    """
    fig = Figure(figsize=(12.0, 7.2), layout="constrained")
    axes = fig.subplots(2, 3).ravel()
    handles = []
    for ax, name in zip(axes, ANGLES, strict=False):
        if name in legmocap_deg:
            (h1,) = ax.plot(percent, legmocap_deg[name], label=legmocap_label, **_LEGMOCAP)
            if not handles:
                handles.append(h1)
        if reference_deg is not None and name in reference_deg:
            (h2,) = ax.plot(percent, reference_deg[name], label=reference_label, **_REFERENCE)
            if len(handles) == 1:
                handles.append(h2)
        ax.set_title(ANGLE_LABELS[name], fontsize=11)
        ax.set_xlabel(x_label)
        ax.set_ylabel("Angle (deg)")
        ax.set_xlim(float(percent[0]), float(percent[-1]))
        ax.grid(True, alpha=0.3)
        ax.axhline(0.0, color="0.6", lw=0.8, zorder=0)
        if r is not None and name in r and np.isfinite(r[name]):
            ax.text(
                0.97,
                0.95,
                f"r = {r[name]:.2f}",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=11,
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"},
            )
        if name not in legmocap_deg and (reference_deg is None or name not in reference_deg):
            ax.text(0.5, 0.5, "not available", transform=ax.transAxes, ha="center", color="0.5")
    legend_ax = axes[-1]
    legend_ax.axis("off")
    if handles:
        legend_ax.legend(handles=handles, loc="center", fontsize=12, frameon=False)
    if title:
        fig.suptitle(title, fontsize=13)
    return fig


#: line colours of the segments in the fit panel (pelvis, thigh, shank, foot)
SEGMENT_COLOURS = {"pelvis": "#7f7f7f", "thigh": "#9467bd", "shank": "#ff7f0e", "foot": "#8c564b"}


def plot_fit_quality(
    times_s: np.ndarray,
    rmse_m: np.ndarray,
    inlier_ratio: np.ndarray,
    status: Sequence[str],
    *,
    max_rmse_m: float | None = None,
    min_inlier_ratio: float | None = None,
    title: str = "",
    segment_coverage: np.ndarray | None = None,
) -> Figure:
    """Three panels over time: RMS residual (mm), inlier fraction (%), frame status.

    times_s, rmse_m, inlier_ratio : (T,); status : T status names (``STATUS_COLOURS``);
    max_rmse_m / min_inlier_ratio : the failure thresholds, drawn as dotted lines;
    segment_coverage : (T, 4) optional, each segment's coverage, drawn thin in the inlier
    panel (where the image stops confirming the foot, a fast swing or an occlusion).
    """
    t = np.asarray(times_s, float)
    status = list(status)
    fig = Figure(figsize=(12.0, 6.4), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True, height_ratios=[3, 3, 1])
    ax1.plot(t, 1000.0 * np.asarray(rmse_m, float), color="#1f5fbf", lw=1.4, label="RMS residual")
    if max_rmse_m is not None:
        ax1.axhline(1000 * max_rmse_m, color="#d62728", ls=":", label="failure threshold")
    ax1.set_ylabel("RMS residual (mm)")
    ax1.set_ylim(bottom=0)
    ax1.legend(loc="best", fontsize=9)
    ax1.grid(True, alpha=0.3)
    ax2.plot(t, 100.0 * np.asarray(inlier_ratio, float), color="#2ca02c", lw=1.4,
             label="inliers" if segment_coverage is None else "all segments")  # fmt: skip
    if segment_coverage is not None and np.isfinite(segment_coverage).any():
        cov = 100.0 * np.asarray(segment_coverage, float)
        for k, (name, colour) in enumerate(SEGMENT_COLOURS.items()):
            ax2.plot(t, cov[:, k], color=colour, lw=0.8, ls="--", label=name)
    if min_inlier_ratio is not None:
        ax2.axhline(100 * min_inlier_ratio, color="#d62728", ls=":", label="failure threshold")
    ax2.set_ylabel("Inlier fraction (%)")
    ax2.set_ylim(0, 105)
    ax2.legend(loc="best", fontsize=9, ncol=5)
    ax2.grid(True, alpha=0.3)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    names = list(STATUS_COLOURS)
    codes = np.array([names.index(s) if s in names else names.index("no_data") for s in status])
    if t.size:
        # one cell per frame, edges half-way between frames (dropped frames leave gaps wide)
        mid = 0.5 * (t[1:] + t[:-1])
        edges = np.concatenate([[t[0] - dt / 2], mid, [t[-1] + dt / 2]])
        ax3.pcolormesh(
            edges, [0.0, 1.0], codes[None, :], cmap=ListedColormap(list(STATUS_COLOURS.values())),
            vmin=-0.5, vmax=len(names) - 0.5, shading="flat",
        )  # fmt: skip
    patches = [
        Patch(color=c, label=f"{n.replace('_', ' ')}: {int(np.sum(codes == k))}")
        for k, (n, c) in enumerate(STATUS_COLOURS.items())
    ]
    ax3.set_yticks([])
    ax3.set_ylim(0, 1)
    ax3.set_ylabel("Status")
    ax3.set_xlabel("Time (s)")
    ax3.legend(handles=patches, loc="upper center", bbox_to_anchor=(0.5, -0.9), ncol=4,
               fontsize=9, frameon=False)  # fmt: skip
    if t.size:
        ax3.set_xlim(t[0] - dt / 2, t[-1] + dt / 2)
    if title:
        fig.suptitle(title, fontsize=13)
    return fig


@dataclass(frozen=True)
class ModelView:
    """One frame to draw: segment name -> (n, 3) model points in the lab frame (metres),
    and the observed cloud (m, 3) in the lab frame or None."""

    label: str
    segments: dict[str, np.ndarray]
    cloud: np.ndarray | None


def plot_model_views(views: Sequence[ModelView], *, title: str = "") -> Figure:
    """Front (Z-Y) and side (X-Y) views of the model over the cloud, one row per frame.

    Lab frame (OpenSim): X forward, Y up, Z to the subject's right. The front view looks at
    the subject from the front (its right on the left of the picture, as a person facing
    the subject sees it); the side view from the subject's right.
    """
    n = max(1, len(views))
    fig = Figure(figsize=(4.2 * n, 8.4), layout="constrained")
    axes = np.asarray(fig.subplots(2, n, squeeze=False))
    everything = [p for v in views for p in v.segments.values()]
    if everything:
        allp = np.concatenate(everything)
        lo, hi = np.nanmin(allp, axis=0), np.nanmax(allp, axis=0)
        centre, half = 0.5 * (lo + hi), 0.5 * float(np.nanmax(hi - lo)) + 0.08
    else:
        centre, half = np.zeros(3), 1.0
    for k, view in enumerate(views):
        for row, (h, name) in enumerate(((2, "front"), (0, "side"))):
            ax = axes[row, k]
            for seg, pts in view.segments.items():
                ax.scatter(pts[:, h], pts[:, 1], s=1.5, c=_SEGMENT_COLOURS.get(seg, "C0"),
                           lw=0, alpha=0.55, label=seg, rasterized=True)  # fmt: skip
            if view.cloud is not None and len(view.cloud):
                ax.scatter(view.cloud[:, h], view.cloud[:, 1], s=1.0, c="0.1", lw=0, alpha=0.6,
                           label="point cloud", rasterized=True)  # fmt: skip
            ax.set_aspect("equal")
            ax.set_xlim(centre[h] - half, centre[h] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            if h == 2:
                ax.invert_xaxis()
                ax.set_xlabel("Z, subject's right (m)")
            else:
                ax.set_xlabel("X, forward (m)")
            ax.set_ylabel("Y, up (m)")
            ax.set_title(f"{view.label}: {name}", fontsize=10)
            ax.grid(True, alpha=0.2)
    handles = [Patch(color=c, label=f"model {s}") for s, c in _SEGMENT_COLOURS.items()]
    if any(v.cloud is not None for v in views):
        handles.append(Patch(color="0.25", label="point cloud (observed)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
    if title:
        fig.suptitle(title, fontsize=13)
    return fig
