"""The joint-angle CSV legmocap writes beside every export: ``<trial>_angles.csv``.

Layout (comma separated, one header row, degrees, conventions.md angle definitions)::

    time_s,hip_flexion,hip_adduction,hip_internal_rotation,knee_flexion,ankle_dorsiflexion
    0.000000,12.345678,...

Rows of frames that were not tracked (any NaN) are left out, never written as NaN.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text
from legmocap.kinematics.landmarks import ANGLES

__all__ = ["ANGLES_CSV_HEADER", "write_angles_csv", "read_angles_csv"]

#: The header row, exactly.
ANGLES_CSV_HEADER = "time_s," + ",".join(ANGLES)


def write_angles_csv(
    path: str | Path, times_s: np.ndarray, angles_deg: np.ndarray, *, decimals: int = 6
) -> int:
    """Write the five angles (degrees) per frame; rows with any NaN are omitted.

    times_s : (T,) seconds; angles_deg : (T, 5) in ``ANGLES`` order.
    Returns the number of rows written. Atomic.
    """
    times_s = np.asarray(times_s, float)
    angles_deg = np.asarray(angles_deg, float)
    if angles_deg.shape != (len(times_s), len(ANGLES)):
        raise FormatError(
            f"{path}: angles must be (T, {len(ANGLES)}) for T={len(times_s)} times, "
            f"got {angles_deg.shape}"
        )
    keep = np.isfinite(times_s) & np.all(np.isfinite(angles_deg), axis=1)
    lines = [ANGLES_CSV_HEADER]
    for t, row in zip(times_s[keep], angles_deg[keep], strict=True):
        lines.append(f"{t:.6f}," + ",".join(f"{v:.{decimals}f}" for v in row))
    atomic_write_text(path, "\n".join(lines) + "\n")
    return int(keep.sum())


def read_angles_csv(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read an angle CSV written by :func:`write_angles_csv`.

    Returns (times_s (T,), name -> (T,) degrees) for every column after ``time_s``.
    """
    path = Path(path)
    try:
        lines = [s for s in path.read_text(encoding="utf-8").splitlines() if s.strip()]
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    if not lines:
        raise FormatError(f"{path}: empty angle file")
    head = [h.strip() for h in lines[0].split(",")]
    if not head or head[0] != "time_s":
        raise FormatError(f"{path}: first column must be 'time_s', got {head[0]!r}")
    try:
        data = np.array([[float(v) for v in s.split(",")] for s in lines[1:]], float)
    except ValueError as exc:
        raise FormatError(f"{path}: bad number ({exc})") from None
    data = data.reshape(len(lines) - 1, -1) if len(lines) > 1 else np.zeros((0, len(head)))
    if data.shape[1] != len(head):
        raise FormatError(f"{path}: rows have {data.shape[1]} values, header {len(head)}")
    return data[:, 0], {name: data[:, i] for i, name in enumerate(head) if i > 0}
