"""Small helpers shared by legmocap's HDF5 files: UTC stamps and JSON attributes."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["utc_now", "to_json", "plain", "open_checked"]


def utc_now() -> str:
    """The current UTC time, ISO 8601 with microseconds (``...Z``)."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def to_json(data: Any) -> str:
    """JSON text of ``data`` (NumPy arrays and scalars, paths allowed), keys sorted."""
    return json.dumps(data, default=_json_default, sort_keys=True)


def plain(value: Any) -> Any:
    """An HDF5 attribute as str when h5py gives bytes."""
    return value.decode() if isinstance(value, bytes) else value


def open_checked(
    path: Path, kind: str, supported_versions: tuple[int, ...], groups: tuple[str, ...]
) -> Any:
    """Open a legmocap HDF5 file read-only and check its kind, format version and groups.

    Returns the open ``h5py.File``; raises FormatError naming the file and the problem
    (and closes the file) otherwise.
    """
    import h5py

    from legmocap import __version__
    from legmocap.errors import FormatError

    if not path.exists():
        raise FormatError(f"{path}: file not found")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a {kind} file")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise FormatError(f"{path}: not an HDF5 file (expected a legmocap {kind} .h5)") from None
    try:
        found = plain(f.attrs.get("legmocap_kind"))
        if found is None:
            raise FormatError(f"{path}: not a legmocap file (no legmocap_kind attribute)")
        if found != kind:
            raise FormatError(f"{path}: is a legmocap {found} file, not a {kind}")
        try:
            version = int(f.attrs.get("format_version"))
        except (TypeError, ValueError):
            raise FormatError(f"{path}: missing or malformed format_version") from None
        if version not in supported_versions:
            raise FormatError(
                f"{path}: unknown {kind} format version {version} (this legmocap "
                f"{__version__} reads {', '.join(map(str, supported_versions))})"
            )
        for group in groups:
            if group not in f or not isinstance(f[group], h5py.Group):
                raise FormatError(f"{path}: missing group /{group}")
    except FormatError:
        f.close()
        raise
    return f
