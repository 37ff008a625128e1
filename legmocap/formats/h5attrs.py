"""Small helpers shared by legmocap's HDF5 files: UTC stamps and JSON attributes."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["utc_now", "to_json", "plain"]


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
