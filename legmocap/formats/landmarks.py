"""Skin landmarks of a scan: MeshLab PickedPoints ``.pp`` XML or CSV ``name,x,y,z``.

Both are validated against the vocabulary of :mod:`legmocap.kinematics.landmarks`: unknown
names, duplicates, non-numeric or non-finite coordinates and missing required landmarks
are one-line :class:`FormatError` messages naming the file and the landmark. Coordinates
are in the scan's frame and units (metres).
"""

from __future__ import annotations

import csv
import io
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text
from legmocap.kinematics.landmarks import LANDMARKS, OPTIONAL_LANDMARKS

__all__ = ["read_landmarks", "write_pp", "write_landmarks_csv", "KNOWN_LANDMARKS"]

#: every name a landmark file may hold, in the order legmocap writes them
KNOWN_LANDMARKS: tuple[str, ...] = LANDMARKS + OPTIONAL_LANDMARKS


def read_landmarks(
    path: str | Path, *, required: Iterable[str] = LANDMARKS
) -> dict[str, np.ndarray]:
    """Landmarks from a MeshLab ``.pp`` file or a ``name,x,y,z`` CSV (chosen by content).

    Parameters
    ----------
    path : the file.
    required : names that must be present (default: every required landmark of the
        vocabulary; pass ``()`` to accept any subset).

    Returns
    -------
    dict
        name -> (3,) float64 position, in vocabulary order.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise FormatError(f"{path}: is a folder, not a landmark file") from None
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text file (expected .pp XML or CSV)") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    if not text.strip():
        raise FormatError(f"{path}: landmark file is empty")
    if text.lstrip().startswith("<"):
        entries = _parse_pp(path, text)
    elif path.suffix.lower() == ".pp":
        raise FormatError(f"{path}: not a MeshLab PickedPoints XML file")
    else:
        entries = _parse_csv(path, text)
    return _validate(path, entries, tuple(required))


def _parse_pp(path: Path, text: str) -> list[tuple[str, list[str], str]]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise FormatError(f"{path}: malformed .pp XML ({exc})") from None
    if root.tag != "PickedPoints":
        raise FormatError(f"{path}: root element is <{root.tag}>, expected <PickedPoints>")
    entries = []
    for i, point in enumerate(root.iter("point"), start=1):
        if point.get("active", "1").strip() == "0":
            continue  # MeshLab: a template point that was not placed
        name = (point.get("name") or "").strip()
        where = f"point {i}" + (f" ({name})" if name else "")
        if not name:
            raise FormatError(f"{path}: {where} has no name attribute")
        values = [point.get(axis) for axis in "xyz"]
        if any(v is None for v in values):
            raise FormatError(f"{path}: landmark {name} lacks an x, y or z attribute")
        entries.append((name, values, where))  # type: ignore[arg-type]
    return entries


def _parse_csv(path: Path, text: str) -> list[tuple[str, list[str], str]]:
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    header = [c.strip().lower() for c in rows[0]]
    if header[:4] != ["name", "x", "y", "z"]:
        raise FormatError(f"{path}: CSV header must be 'name,x,y,z', got {','.join(rows[0])!r}")
    entries = []
    for line_no, row in enumerate(rows[1:], start=2):
        if len(row) < 4:
            raise FormatError(f"{path}: line {line_no} has {len(row)} columns, expected 4")
        name = row[0].strip()
        if not name:
            raise FormatError(f"{path}: line {line_no} has no landmark name")
        entries.append((name, [c.strip() for c in row[1:4]], f"line {line_no}"))
    return entries


def _validate(
    path: Path, entries: list[tuple[str, list[str], str]], required: tuple[str, ...]
) -> dict[str, np.ndarray]:
    found: dict[str, np.ndarray] = {}
    for name, values, _where in entries:
        if name not in KNOWN_LANDMARKS:
            raise FormatError(
                f"{path}: unknown landmark {name!r} (known: {', '.join(KNOWN_LANDMARKS)})"
            )
        if name in found:
            raise FormatError(f"{path}: landmark {name} is given twice")
        try:
            xyz = [float(v) for v in values]
        except ValueError:
            raise FormatError(
                f"{path}: landmark {name} has a non-numeric coordinate ({', '.join(values)})"
            ) from None
        if not all(math.isfinite(v) for v in xyz):
            raise FormatError(f"{path}: landmark {name} has a NaN or infinite coordinate")
        found[name] = np.array(xyz, dtype=np.float64)
    missing = [n for n in required if n not in found]
    if missing:
        raise FormatError(f"{path}: missing landmark {', '.join(missing)}")
    return {n: found[n] for n in KNOWN_LANDMARKS if n in found}


def _checked(path: Path, landmarks: Mapping[str, np.ndarray]) -> list[tuple[str, tuple]]:
    out = []
    for name in landmarks:
        if name not in KNOWN_LANDMARKS:
            raise FormatError(f"{path}: unknown landmark {name!r}")
    for name in KNOWN_LANDMARKS:
        if name in landmarks:
            xyz = np.asarray(landmarks[name], dtype=np.float64).reshape(-1)
            if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                raise FormatError(f"{path}: landmark {name} must be 3 finite numbers")
            out.append((name, tuple(float(v) for v in xyz)))
    return out


def write_pp(path: str | Path, landmarks: Mapping[str, np.ndarray], scan_name: str = "") -> Path:
    """Write a MeshLab PickedPoints file (atomically)."""
    path = Path(path)
    lines = [
        "<!DOCTYPE PickedPoints>",
        "<PickedPoints>",
        " <DocumentData>",
        f"  <DataFileName name={quoteattr(scan_name)}/>",
        '  <templateName name=""/>',
        " </DocumentData>",
    ]
    for name, (x, y, z) in _checked(path, landmarks):
        lines.append(f' <point x="{x!r}" y="{y!r}" z="{z!r}" active="1" name={quoteattr(name)}/>')
    lines.append("</PickedPoints>")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def write_landmarks_csv(path: str | Path, landmarks: Mapping[str, np.ndarray]) -> Path:
    """Write ``name,x,y,z`` with a header line (atomically)."""
    path = Path(path)
    rows = ["name,x,y,z"] + [
        f"{name},{x!r},{y!r},{z!r}" for name, (x, y, z) in _checked(path, landmarks)
    ]
    atomic_write_text(path, "\n".join(rows) + "\n")
    return path
