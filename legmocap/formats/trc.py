"""OpenSim TRC marker files, in the layout OpenSim 4.6's ``TRCFileAdapter`` reads.

Layout (tab separated; ``->`` is one tab)::

    PathFileType->4->(X/Y/Z)->trial.trc
    DataRate->CameraRate->NumFrames->NumMarkers->Units->OrigDataRate->OrigDataStartFrame->OrigNumFrames
    30.00->30.00->120->14->mm->30.00->1->120
    Frame#->Time->RASI->->->LASI->->...
    ->->X1->Y1->Z1->X2->Y2->Z2...
    (one blank line)
    1->0.000000->...

Rules that OpenSim enforces (``TRCFileAdapter.cpp`` @ 4.6): exactly the 8 metadata keys in
this order, ``NumMarkers + 2`` labels, sub-labels ``X<i> Y<i> Z<i>``, cells split on tabs
only, exactly ``3 N + 2`` cells per row, and an empty line ends the data (so none may
appear inside it). Every data row ends in a tab, as OpenSim's own writer does: without it,
a row whose last marker is missing loses its trailing empty cells and fails to load.
A missing coordinate is an empty cell (OpenSim reads NaN); legmocap never writes ``nan``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text

__all__ = ["TRC_KEYS", "TrcData", "write_trc", "read_trc"]

#: The metadata keys of line 2, in the order OpenSim requires.
TRC_KEYS: tuple[str, ...] = (
    "DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
    "OrigDataStartFrame", "OrigNumFrames",
)  # fmt: skip
_UNIT_SCALE_M = {"mm": 1e-3, "millimeters": 1e-3, "cm": 1e-2, "centimeters": 1e-2,
                 "m": 1.0, "meters": 1.0}  # fmt: skip


@dataclass(frozen=True)
class TrcData:
    """A TRC file's content, converted to metres.

    frame_numbers : (T,) int, the ``Frame#`` column; times_s : (T,);
    marker_names : tuple of M names; positions_m : (T, M, 3), NaN where a cell was empty;
    data_rate_hz : the ``DataRate`` value; units : the file's ``Units`` string.
    """

    frame_numbers: np.ndarray
    times_s: np.ndarray
    marker_names: tuple[str, ...]
    positions_m: np.ndarray
    data_rate_hz: float
    units: str

    def marker(self, name: str) -> np.ndarray:
        """(T, 3) positions of marker ``name`` in metres."""
        return self.positions_m[:, self.marker_names.index(name)]


def _rate(times_s: np.ndarray) -> float:
    if len(times_s) < 2:
        return 30.0
    dt = np.diff(times_s)
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if len(dt) else 30.0


def write_trc(
    path: str | Path,
    times_s: np.ndarray,
    marker_names: tuple[str, ...] | list[str],
    positions_m: np.ndarray,
    *,
    units: str = "mm",
    decimals: int = 5,
    frame_numbers: np.ndarray | None = None,
    data_rate_hz: float | None = None,
) -> int:
    """Write markers (metres in, ``units`` out) as an OpenSim TRC file, atomically.

    times_s : (T,); positions_m : (T, M, 3) in the lab frame, NaN for a missing marker
    (written as empty cells). frame_numbers : (T,) ``Frame#`` values (default 1..T), e.g.
    the original frame indices + 1 when rows are left out. Returns the number of rows.
    """
    path = Path(path)
    names = [str(n) for n in marker_names]
    times_s = np.asarray(times_s, float)
    positions_m = np.asarray(positions_m, float)
    n_frames, n_markers = len(times_s), len(names)
    if positions_m.shape != (n_frames, n_markers, 3):
        raise FormatError(
            f"{path}: positions must be (T={n_frames}, M={n_markers}, 3), got {positions_m.shape}"
        )
    if units not in _UNIT_SCALE_M:
        raise FormatError(f"{path}: unknown TRC units {units!r}")
    for n in names:
        if not n or any(c in n for c in "\t\r\n "):
            raise FormatError(f"{path}: marker name {n!r} is empty or contains white space")
    if len(set(names)) != len(names):
        raise FormatError(f"{path}: duplicate marker names")
    if not np.all(np.isfinite(times_s)):
        raise FormatError(f"{path}: times must be finite")
    frames = np.arange(1, n_frames + 1) if frame_numbers is None else np.asarray(frame_numbers)
    if frames.shape != (n_frames,):
        raise FormatError(f"{path}: frame_numbers must be ({n_frames},)")
    rate = _rate(times_s) if data_rate_hz is None else float(data_rate_hz)
    scale = 1.0 / _UNIT_SCALE_M[units]
    values = positions_m * scale
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(TRC_KEYS),
        f"{rate:.6g}\t{rate:.6g}\t{n_frames}\t{n_markers}\t{units}\t{rate:.6g}\t"
        f"{int(frames[0]) if n_frames else 1}\t{n_frames}",
        "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, n_markers + 1)),
        "",
    ]
    fmt = f"{{:.{decimals}f}}"
    for f, t, row in zip(frames, times_s, values.reshape(n_frames, -1), strict=True):
        cells = ["" if not np.isfinite(v) else fmt.format(v) for v in row]
        # The trailing tab (as OpenSim's own writer) keeps empty last cells countable:
        # OpenSim's tokenizer drops trailing empty cells of a row that does not end in one.
        lines.append(f"{int(f)}\t{t:.6f}\t" + "\t".join(cells) + "\t")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return n_frames


def read_trc(path: str | Path) -> TrcData:
    """Read a TRC file (tab separated, as OpenSim reads it) into metres.

    Empty cells become NaN. Reading stops at the first empty line after the data has begun,
    as in OpenSim (a warning-free truncation there is the file's fault, not the reader's).
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise FormatError(f"{path}: not a TRC file (line 1 must start with PathFileType)")
    keys = [k.strip() for k in lines[1].split("\t")]
    vals = [v.strip() for v in lines[2].split("\t")]
    if tuple(keys[: len(TRC_KEYS)]) != TRC_KEYS or len(vals) < len(TRC_KEYS):
        raise FormatError(f"{path}: line 2 must hold the 8 TRC keys, tab separated")
    meta = dict(zip(keys, vals, strict=False))
    units = meta["Units"]
    scale = _UNIT_SCALE_M.get(units.lower())
    if scale is None:
        raise FormatError(f"{path}: unknown Units {units!r}")
    try:
        n_markers = int(meta["NumMarkers"])
        rate = float(meta["DataRate"])
    except ValueError:
        raise FormatError(f"{path}: NumMarkers/DataRate are not numbers") from None
    labels = [s.strip() for s in lines[3].split("\t")]
    if labels[:2] != ["Frame#", "Time"]:
        raise FormatError(f"{path}: line 4 must start with Frame# and Time")
    names = tuple(s for s in labels[2:] if s)
    if len(names) != n_markers:
        raise FormatError(f"{path}: NumMarkers={n_markers} but {len(names)} marker names")
    rows = []
    started = False
    n_cells = 3 * n_markers + 2
    for k, line in enumerate(lines[5:], start=6):
        if not line.strip():
            if started:
                break
            continue
        started = True
        cells = line.rstrip("\r").split("\t")
        if len(cells) == n_cells + 1 and not cells[-1].strip():
            cells = cells[:-1]  # OpenSim's own writer ends rows with a tab
        if len(cells) != n_cells:
            raise FormatError(f"{path}: line {k} has {len(cells)} cells, expected {n_cells}")
        try:
            rows.append([float(c) if c.strip() else np.nan for c in cells])
        except ValueError as exc:
            raise FormatError(f"{path}: line {k}: {exc}") from None
    data = np.array(rows, float).reshape(len(rows), n_cells)
    return TrcData(
        frame_numbers=data[:, 0].astype(int),
        times_s=data[:, 1],
        marker_names=names,
        positions_m=data[:, 2:].reshape(len(rows), n_markers, 3) * scale,
        data_rate_hz=rate,
        units=units,
    )
