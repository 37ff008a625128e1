"""C3D marker files (through ezc3d), for AnyMoCap's ``AnyInputC3D`` and other C3D readers.

Points are stored in millimetres (``POINT:UNITS = mm``) at ``POINT:RATE``; a missing point
(a frame that was not tracked) is stored as the C3D standard gap, coordinates 0 and
residual -1, never as NaN in the file. ezc3d and most C3D readers report such points as
missing (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_path

__all__ = ["C3dData", "write_c3d", "read_c3d"]

_UNIT_SCALE_M = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}


@dataclass(frozen=True)
class C3dData:
    """Points of a C3D file in metres: marker_names (M,), positions_m (T, M, 3) with NaN
    where a point is missing, rate_hz, first_frame (the header's first frame number)."""

    marker_names: tuple[str, ...]
    positions_m: np.ndarray
    rate_hz: float
    first_frame: int

    @property
    def times_s(self) -> np.ndarray:
        """(T,) times of the frames from the first frame (frame 1 = 0 s)."""
        return (self.first_frame - 1 + np.arange(len(self.positions_m))) / self.rate_hz


def write_c3d(
    path: str | Path,
    marker_names: tuple[str, ...] | list[str],
    positions_m: np.ndarray,
    rate_hz: float,
    *,
    first_frame: int = 1,
) -> None:
    """Write points (metres in, millimetres in the file), NaN = missing, atomically.

    positions_m : (T, M, 3) in the lab frame; rate_hz : frame rate (frames are uniform in a
    C3D file); first_frame : the 1-based number of the first frame.
    """
    import ezc3d

    path = Path(path)
    names = [str(n) for n in marker_names]
    pos = np.asarray(positions_m, float)
    if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
        raise FormatError(f"{path}: positions must be (T, {len(names)}, 3), got {pos.shape}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise FormatError(f"{path}: frame rate must be positive, got {rate_hz}")
    if any(len(n) > 30 for n in names):
        raise FormatError(f"{path}: C3D marker labels are limited to 30 characters")
    missing = ~np.all(np.isfinite(pos), axis=2)  # (T, M)
    points = np.ones((4, len(names), len(pos)))
    points[:3] = np.where(missing[..., None], 0.0, pos * 1000.0).transpose(2, 1, 0)
    residuals = np.where(missing.T, -1.0, 0.0)[None]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate_hz)]
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["header"]["points"]["first_frame"] = int(first_frame) - 1
    c["data"]["points"] = points
    c["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7, len(names), len(pos)), bool),
    }
    with atomic_path(path) as tmp:
        named = tmp.with_name(tmp.name + ".c3d")  # ezc3d insists on the .c3d extension
        try:
            c.write(str(named))
            named.replace(tmp)
        finally:
            named.unlink(missing_ok=True)


def read_c3d(path: str | Path) -> C3dData:
    """Read the points of a C3D file into metres (missing points NaN)."""
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such C3D file")
    try:
        c = ezc3d.c3d(str(path))
    except (RuntimeError, OSError, ValueError) as exc:
        raise FormatError(f"{path}: not a readable C3D file ({exc})") from None
    point = c["parameters"]["POINT"]
    units = (point["UNITS"]["value"] or ["mm"])[0].strip().lower()
    scale = _UNIT_SCALE_M.get(units)
    if scale is None:
        raise FormatError(f"{path}: unknown POINT:UNITS {units!r}")
    pts = np.asarray(c["data"]["points"], float)[:3].transpose(2, 1, 0) * scale
    res = np.asarray(c["data"]["meta_points"]["residuals"], float)[0].T
    pts[res < 0] = np.nan
    return C3dData(
        marker_names=tuple(str(s).strip() for s in point["LABELS"]["value"]),
        positions_m=pts,
        rate_hz=float(point["RATE"]["value"][0]),
        first_frame=int(c["header"]["points"]["first_frame"]) + 1,
    )
