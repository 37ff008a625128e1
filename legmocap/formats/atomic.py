"""Atomic output: write to a temporary file beside the target, then rename.

A reader never sees a half-written output, and a failed write leaves no file behind::

    with atomic_path(out_path) as tmp:
        write_something(tmp)         # any writer that takes a path
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from legmocap.errors import FormatError

__all__ = ["atomic_path", "atomic_write_text"]


@contextlib.contextmanager
def atomic_path(path: str | Path, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FormatError(f"{path}: exists already (refusing to overwrite)")
    if not path.parent.exists():
        raise FormatError(f"{path.parent}: output folder does not exist")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.unlink()  # writers create it themselves (h5py, open3d refuse some existing files)
    try:
        yield tmp
        if not tmp.exists():
            raise FormatError(f"{path}: the writer produced no output")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write text (UTF-8, '\\n' line ends) atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="\n")
