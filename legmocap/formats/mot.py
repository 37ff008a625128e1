"""OpenSim motion (.mot) and storage (.sto) files.

:func:`write_mot` writes the legacy ``version=1`` layout that OpenSim's IK itself writes and
both of OpenSim 4.6's readers (``Storage`` and ``TimeSeriesTable``) accept::

    Coordinates
    version=1
    nRows=120
    nColumns=12            (counts the time column)
    inDegrees=yes
    <comment lines>
    endheader
    time->pelvis_tilt->...  (tab separated; rotations in degrees, translations in metres)

:func:`read_storage` reads .mot and .sto files: legacy version 0/1 (whitespace or tab
separated) and OpenSim 4.x ``version=3`` files from ``STOFileAdapter``. ``inDegrees`` is
taken from the header as ``Storage`` does (``Storage.cpp`` @ 4.6): a ``.mot`` without a
``version`` line is in degrees; a file with a version but no ``inDegrees`` is in radians.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text

__all__ = ["Storage", "write_mot", "read_storage", "is_translation"]

_COMMENT = (
    "Units are S.I. units (second, meters, Newtons, ...)\n"
    "If the header above contains a line with 'inDegrees', this indicates whether rotational "
    "values are in degrees (yes) or radians (no).\n"
)
_TRANSLATION = re.compile(r"(_t[xyz]|_tx|_ty|_tz|translation\d?)(/value)?$|/t[xyz](/value)?$")


def is_translation(label: str) -> bool:
    """Whether a column holds a translation (metres, never converted): ``*_tx/_ty/_tz``."""
    return bool(_TRANSLATION.search(label))


@dataclass(frozen=True)
class Storage:
    """A .mot/.sto table as read from the file, values unconverted.

    name : the header's first line; times_s : (T,); labels : the N column labels after
    ``time``; values : (T, N) as in the file; in_degrees : rotations are in degrees;
    metadata : the header's ``key=value`` lines.
    """

    name: str
    times_s: np.ndarray
    labels: tuple[str, ...]
    values: np.ndarray
    in_degrees: bool
    metadata: dict[str, str] = field(default_factory=dict)

    def column(self, label: str) -> np.ndarray:
        """(T,) values of column ``label`` as in the file."""
        try:
            return self.values[:, self.labels.index(label)]
        except ValueError:
            raise FormatError(f"{self.name}: no column {label!r}") from None

    def degrees(self, label: str) -> np.ndarray:
        """(T,) values of a rotational column in degrees (translations are returned as is)."""
        v = self.column(label)
        if is_translation(label) or self.in_degrees:
            return v
        return np.degrees(v)

    def as_degrees(self) -> dict[str, np.ndarray]:
        """Every column, rotations in degrees, translations in metres."""
        return {label: self.degrees(label) for label in self.labels}


def write_mot(
    path: str | Path,
    times_s: np.ndarray,
    labels: tuple[str, ...] | list[str],
    values: np.ndarray,
    *,
    name: str = "Coordinates",
    decimals: int = 8,
) -> int:
    """Write a version-1 ``.mot`` (``inDegrees=yes``), tab separated, atomically.

    times_s : (T,); values : (T, N) with rotations in **degrees** and translations in metres;
    labels : N column names (model coordinate names). NaN is refused: leave such rows out.
    Returns the number of rows.
    """
    path = Path(path)
    labels = [str(s) for s in labels]
    times_s = np.asarray(times_s, float)
    values = np.asarray(values, float).reshape(len(times_s), -1)
    if values.shape[1] != len(labels):
        raise FormatError(f"{path}: {values.shape[1]} value columns for {len(labels)} labels")
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(times_s))):
        raise FormatError(f"{path}: NaN or infinite values (leave untracked frames out)")
    for s in labels:
        if not s or any(c in s for c in "\t\r\n ") or s == "time":
            raise FormatError(f"{path}: bad column label {s!r}")
    head = (
        f"{name}\nversion=1\nnRows={len(times_s)}\nnColumns={len(labels) + 1}\n"
        f"inDegrees=yes\n\n{_COMMENT}\nendheader\n"
    )
    fmt = f"{{:.{decimals}f}}"
    rows = ["time\t" + "\t".join(labels)]
    values = np.round(values, decimals) + 0.0  # no "-0.00000000"
    for t, row in zip(times_s, values, strict=True):
        rows.append(f"{t:.8f}\t" + "\t".join(fmt.format(v) for v in row))
    atomic_write_text(path, head + "\n".join(rows) + "\n")
    return len(times_s)


def read_storage(path: str | Path) -> Storage:
    """Read an OpenSim .mot or .sto file (any version) without converting its values."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    end = next((i for i, s in enumerate(lines) if s.strip().lower() == "endheader"), None)
    if end is None:
        raise FormatError(f"{path}: no 'endheader' line (not an OpenSim .mot/.sto file)")
    meta: dict[str, str] = {}
    for s in lines[:end]:
        if "=" in s:
            k, _, v = s.partition("=")
            meta[k.strip()] = v.strip()
    name = lines[0].strip() if end > 0 and "=" not in lines[0] else path.stem
    body = [s for s in lines[end + 1 :] if s.strip()]
    if not body:
        raise FormatError(f"{path}: no column labels after endheader")
    tabbed = "\t" in body[0]

    def split(s: str) -> list[str]:
        return [c.strip() for c in s.split("\t")] if tabbed else s.split()

    labels = split(body[0])
    if not labels or labels[0].lower() != "time":
        raise FormatError(f"{path}: first column label must be 'time', got {labels[:1]}")
    try:
        data = np.array([[float(c) if c else np.nan for c in split(s)] for s in body[1:]], float)
    except ValueError as exc:
        raise FormatError(f"{path}: bad number ({exc})") from None
    data = data.reshape(len(body) - 1, -1) if len(body) > 1 else np.zeros((0, len(labels)))
    if data.shape[1] != len(labels):
        raise FormatError(f"{path}: rows have {data.shape[1]} values for {len(labels)} labels")
    try:
        version = int(float(meta.get("version", "0")))
    except ValueError:
        version = 0
    flag = meta.get("inDegrees", "").strip().lower()
    if flag:
        in_degrees = flag in ("yes", "y", "true", "1")
    elif version < 1 and path.suffix.lower() == ".mot":
        in_degrees = True  # Storage.cpp: old .mot files are read as degrees
    else:
        in_degrees = any("angles are in degrees" in s.lower() for s in lines[:end])
    return Storage(
        name=name,
        times_s=data[:, 0],
        labels=tuple(labels[1:]),
        values=data[:, 1:],
        in_degrees=in_degrees,
        metadata=meta,
    )
