"""A picture of an articulated model: the segmented scan from the front and the side.

Views are in a standing frame at the scan pose (origin mid-ASIS, Y up along the leg's line
RAJC -> RHJC, Z the pelvis's right axis made horizontal, X forward): the front view looks at
the subject's front (their right on the picture's left), the side view looks at their right
side (anterior to the right). Points are coloured by segment and
drawn far to near; joint centres (black), landmarks, hinge axes (dashed) and each segment's
frame (X red, Y green, Z blue) are overlaid. Headless (matplotlib's Agg canvas, no pyplot).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from legmocap.formats.atomic import atomic_path
from legmocap.geometry.rotations import invert_transform, transform_points
from legmocap.models.articulated import ArticulatedModel

__all__ = ["SEGMENT_COLOURS", "model_figure", "plot_model"]

#: segment -> colour
SEGMENT_COLOURS: dict[str, str] = {
    "pelvis": "#4c72b0",
    "thigh": "#dd8452",
    "shank": "#55a868",
    "foot": "#c44e52",
}
_AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")
_JOINT_CENTRES = ("RHJC", "RKJC", "RAJC")


#: label offsets (points): lateral/medial pairs overlap in the side view, so one label goes
#: above and one below; joint centres to the right
_LABEL_OFFSETS = {
    "RASI": (-6, 5), "LASI": (4, 5), "RPSI": (-6, 5), "LPSI": (4, -9),
    "RKNE": (-6, 6), "RKNM": (4, -10), "RANK": (-6, 6), "RANM": (4, -10),
    "RMT1": (4, -10), "RMT5": (-6, 6), "RHEE": (-8, 6),
    "RHJC": (7, -3), "RKJC": (7, -3), "RAJC": (7, -3),
}  # fmt: skip
#: axis labels of the views (horizontal, vertical)
_VIEW_LABELS = {
    "front": ("subject's right  \u2190  (m)  \u2192  left", "superior (m), from mid-ASIS"),
    "side (right)": ("posterior  \u2190  (m)  \u2192  anterior", "superior (m), from mid-ASIS"),
}


def _views() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """view -> (horizontal, vertical, toward-viewer) unit vectors in the pelvis frame."""
    x, y, z = np.eye(3)
    return {"front": (-z, y, x), "side (right)": (x, y, z)}


def _view_frame(model: ArticulatedModel) -> np.ndarray:
    """``T_scan_view``: origin mid-ASIS, Y up along the leg (RAJC -> RHJC, vertical in a
    standing scan), Z the pelvis's right axis made perpendicular to it, X = Y x Z forward."""
    T_pelvis = model.segments[0].T_scan_segment
    try:
        T_t, T_f = model.segment("thigh").T_scan_segment, model.segment("foot").T_scan_segment
        hjc = T_t[:3, :3] @ model.hip_in_thigh_m + T_t[:3, 3]
        ajc = T_f[:3, :3] @ model.ankle_in_foot_m + T_f[:3, 3]
    except KeyError:
        return T_pelvis
    y = (hjc - ajc) / np.linalg.norm(hjc - ajc)
    z = T_pelvis[:3, 2] - (T_pelvis[:3, 2] @ y) * y
    z /= np.linalg.norm(z)
    out = np.eye(4)
    out[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    out[:3, 3] = T_pelvis[:3, 3]
    return out


def model_figure(model: ArticulatedModel, max_points_per_segment: int = 6000, seed: int = 0):
    """A matplotlib Figure (front and side views) of the model; see module docstring."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    rng = np.random.default_rng(seed)
    T_pelvis_scan = invert_transform(_view_frame(model))
    clouds, labels, markers, frames = [], [], {}, []
    for k, seg in enumerate(model.segments):
        T = T_pelvis_scan @ seg.T_scan_segment
        pts = seg.points_m
        if len(pts) > max_points_per_segment:
            pts = pts[rng.choice(len(pts), max_points_per_segment, replace=False)]
        clouds.append(transform_points(T, pts))
        labels.append(np.full(len(pts), k))
        for name, x in seg.landmarks_m.items():
            markers[name] = transform_points(T, x[None])[0]
        frames.append((seg.name, T))
    points = np.concatenate(clouds)
    label = np.concatenate(labels)
    colours = np.array([SEGMENT_COLOURS.get(s.name, "grey") for s in model.segments])

    T_thigh = frames[1][1]
    T_shank = frames[2][1]
    hinges = [
        (markers.get("RKJC"), T_thigh[:3, :3] @ model.knee_axis_thigh),
        (markers.get("RAJC"), T_shank[:3, :3] @ model.ankle_axis_shank),
    ]

    fig = Figure(figsize=(10, 8), dpi=110, layout="constrained")
    axes = fig.subplots(1, 2)
    span = np.ptp(points, axis=0).max() if len(points) else 1.0
    frame_len = 0.08 * span / 1.0
    for ax, (title, (h, v, toward)) in zip(axes, _views().items(), strict=True):
        order = np.argsort(points @ toward)  # far first, near last
        ax.scatter(
            points[order] @ h,
            points[order] @ v,
            s=1.5,
            c=colours[label[order]],
            linewidths=0,
            rasterized=True,
        )
        for centre, axis in hinges:
            if centre is None:
                continue
            ends = np.stack([centre - 0.09 * axis, centre + 0.09 * axis])
            ax.plot(ends @ h, ends @ v, "k--", lw=1.2)
        for _, T in frames:
            o = T[:3, 3]
            for j in range(3):
                e = o + frame_len * T[:3, j]
                ax.plot([o @ h, e @ h], [o @ v, e @ v], color=_AXIS_COLOURS[j], lw=2)
        for name, x in markers.items():
            is_jc = name in _JOINT_CENTRES
            ax.plot(
                x @ h,
                x @ v,
                "o",
                ms=6 if is_jc else 3.5,
                mfc="black" if is_jc else "yellow",
                mec="black",
                mew=0.8,
            )
            ax.annotate(
                name,
                (x @ h, x @ v),
                xytext=_LABEL_OFFSETS.get(name, (4, 2)),
                ha="right" if _LABEL_OFFSETS.get(name, (4, 2))[0] < 0 else "left",
                textcoords="offset points",
                fontsize=7 if is_jc else 6,
                fontweight="bold" if is_jc else "normal",
            )
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(_VIEW_LABELS[title][0])
        ax.set_ylabel(_VIEW_LABELS[title][1])
        ax.grid(True, lw=0.3, alpha=0.5)
    handles = [
        Line2D([], [], ls="", marker="o", color=SEGMENT_COLOURS.get(s.name, "grey"), label=s.name)
        for s in model.segments
    ]
    handles += [
        Line2D([], [], color=c, lw=2, label=f"frame {a}")
        for a, c in zip("XYZ", _AXIS_COLOURS, strict=True)
    ]
    handles += [Line2D([], [], color="k", ls="--", label="hinge axis")]
    handles += [Line2D([], [], ls="", marker="o", mfc="black", mec="black", label="joint centre")]
    axes[1].legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    counts = ", ".join(f"{s.name} {len(s.points_m)}" for s in model.segments)
    subject = f"subject {model.subject_id}: " if model.subject_id else ""
    fig.suptitle(f"{subject}segmented model ({counts} points)", fontsize=10)
    fig.supxlabel(
        "gaps at the hip, knee and ankle: scan points near the transition planes are left "
        "out of the model (thesis margins 5, 5 and 3 cm)",
        fontsize=7,
        color="0.3",
    )
    return fig


def plot_model(model: ArticulatedModel, out_path: str | Path, dpi: int = 110) -> Path:
    """Write the model picture (PNG) atomically; returns ``out_path``."""
    out_path = Path(out_path)
    fig = model_figure(model)
    with atomic_path(out_path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return out_path
