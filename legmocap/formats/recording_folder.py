"""Depth recording folders (``docs/conventions.md``): one trial or background recording.

::

    <dir>/intrinsics.json   Open3D PinholeCameraIntrinsic JSON: width, height,
                            intrinsic_matrix [fx, 0, 0, 0, fy, 0, cx, cy, 1] (column-major),
                            optional distortion [k1, k2, p1, p2, k3], optional depth_scale
                            (depth units per metre, default 1000)
    <dir>/depth.txt         TUM RGB-D style index: '#' comments, then "timestamp filename"
    <dir>/depth/*.png       16-bit grayscale PNG depth images (0 = no reading)

``open_recording_folder`` validates the intrinsics and the index (every listed file exists,
timestamps increase) before any image is decoded; images are checked as they are read.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text
from legmocap.geometry.camera import CameraIntrinsics

__all__ = [
    "RecordingFolder",
    "open_recording_folder",
    "read_recording_folder",
    "write_recording_folder",
    "read_intrinsics_json",
    "intrinsics_to_json",
    "read_depth_png",
]


@dataclass(frozen=True)
class RecordingFolder:
    """A validated recording folder.

    intrinsics : from intrinsics.json; times_s : (T,) float64 timestamps as in depth.txt
    (seconds, strictly increasing); files : (T,) paths of the PNG images.
    """

    path: Path
    intrinsics: CameraIntrinsics
    times_s: np.ndarray
    files: tuple[Path, ...]

    @property
    def n_frames(self) -> int:
        return len(self.files)

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i``: (height, width) uint16."""
        return read_depth_png(self.files[i], (self.intrinsics.height, self.intrinsics.width))

    def iter_depth(self) -> Iterator[np.ndarray]:
        """Every frame in order, each (height, width) uint16."""
        for i in range(self.n_frames):
            yield self.depth(i)


def read_intrinsics_json(path: str | Path) -> CameraIntrinsics:
    """Open3D PinholeCameraIntrinsic JSON (column-major matrix) with optional distortion."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise FormatError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise FormatError(f"{path}: intrinsics JSON must be an object")
    for key in ("width", "height", "intrinsic_matrix"):
        if key not in data:
            raise FormatError(f"{path}: intrinsics JSON lacks {key!r}")
    try:
        width, height = int(data["width"]), int(data["height"])
        m = np.asarray(data["intrinsic_matrix"], dtype=np.float64).reshape(-1)
        dist = np.asarray(data.get("distortion", [0.0] * 5), dtype=np.float64).reshape(-1)
        scale = float(data.get("depth_scale", 1000.0))
    except (TypeError, ValueError):
        raise FormatError(f"{path}: intrinsics JSON has non-numeric values") from None
    if width <= 0 or height <= 0:
        raise FormatError(f"{path}: width and height must be positive")
    if m.shape != (9,) or not np.all(np.isfinite(m)):
        raise FormatError(f"{path}: intrinsic_matrix must hold 9 finite numbers")
    k = m.reshape(3, 3).T  # column-major
    if k[0, 1] != 0 or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise FormatError(
            f"{path}: intrinsic_matrix is not [fx, 0, 0, 0, fy, 0, cx, cy, 1] (column-major)"
        )
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise FormatError(f"{path}: focal lengths must be positive")
    if len(dist) == 4:
        dist = np.append(dist, 0.0)
    if dist.shape != (5,) or not np.all(np.isfinite(dist)):
        raise FormatError(f"{path}: distortion must be [k1, k2, p1, p2, k3] (5 numbers)")
    if not (math.isfinite(scale) and scale > 0):
        raise FormatError(f"{path}: depth_scale must be positive, got {scale}")
    return CameraIntrinsics(
        width=width,
        height=height,
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]),
        cy=float(k[1, 2]),
        distortion=tuple(float(x) for x in dist),  # type: ignore[arg-type]
        depth_scale=scale,
    )


def intrinsics_to_json(intrinsics: CameraIntrinsics) -> str:
    """The Open3D JSON text of ``intrinsics`` (with distortion and depth_scale)."""
    k = intrinsics
    data = {
        "width": k.width,
        "height": k.height,
        "intrinsic_matrix": [k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx, k.cy, 1.0],
        "distortion": [float(x) for x in k.distortion],
        "depth_scale": float(k.depth_scale),
    }
    return json.dumps(data, indent=1) + "\n"


def _read_index(path: Path) -> tuple[np.ndarray, tuple[Path, ...]]:
    index = path / "depth.txt"
    try:
        lines = index.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise FormatError(f"{index}: file not found (not a depth recording folder)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"{index}: cannot read ({exc})") from None
    times: list[float] = []
    files: list[Path] = []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        words = text.split()
        if len(words) != 2:
            raise FormatError(f"{index}: line {number} is not 'timestamp filename': {text!r}")
        try:
            t = float(words[0])
        except ValueError:
            raise FormatError(
                f"{index}: line {number} timestamp {words[0]!r} is not a number"
            ) from None
        if not math.isfinite(t):
            raise FormatError(f"{index}: line {number} timestamp is not finite")
        if times and t <= times[-1]:
            raise FormatError(
                f"{index}: line {number} timestamp {t} is not after the previous {times[-1]}"
            )
        file = path / words[1]
        if not file.is_file():
            raise FormatError(f"{index}: line {number} names a missing image {words[1]}")
        times.append(t)
        files.append(file)
    if not files:
        raise FormatError(f"{index}: lists no depth images")
    return np.asarray(times, dtype=np.float64), tuple(files)


def open_recording_folder(path: str | Path) -> RecordingFolder:
    """Validate a recording folder's intrinsics and index; images are read lazily."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: folder not found")
    if not path.is_dir():
        raise FormatError(f"{path}: not a folder (expected a depth recording folder)")
    intrinsics = read_intrinsics_json(path / "intrinsics.json")
    times_s, files = _read_index(path)
    times_s.setflags(write=False)
    return RecordingFolder(path, intrinsics, times_s, files)


def read_recording_folder(
    path: str | Path,
) -> tuple[CameraIntrinsics, np.ndarray, Iterator[np.ndarray]]:
    """(intrinsics, times_s (T,), iterator of (H, W) uint16 depth) of a recording folder."""
    folder = open_recording_folder(path)
    return folder.intrinsics, folder.times_s, folder.iter_depth()


def read_depth_png(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A 16-bit grayscale PNG as (H, W) uint16; FormatError naming the file otherwise."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            mode = im.mode
            im.load()
            if mode in ("I;16", "I;16B", "I;16L"):
                depth = np.asarray(im, dtype=np.uint16)
            elif mode == "I":
                depth = np.asarray(im)
                if depth.min() < 0 or depth.max() > 65535:
                    raise FormatError(f"{path}: depth image values outside 0..65535")
                depth = depth.astype(np.uint16)
            else:
                raise FormatError(f"{path}: depth image is mode {mode}, expected 16-bit grayscale")
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except UnidentifiedImageError:
        raise FormatError(f"{path}: not an image file") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise FormatError(f"{path}: cannot decode image ({exc})") from None
    if shape is not None and depth.shape != tuple(shape):
        raise FormatError(
            f"{path}: depth image is {depth.shape[1]}x{depth.shape[0]}, "
            f"intrinsics say {shape[1]}x{shape[0]}"
        )
    return depth


def write_recording_folder(
    path: str | Path,
    intrinsics: CameraIntrinsics,
    times_s: np.ndarray,
    depth_frames: Iterable[np.ndarray],
    *,
    compress_level: int = 3,
) -> Path:
    """Write a recording folder atomically (built beside ``path``, then renamed onto it).

    depth_frames : iterable (or (T, H, W) array) of (H, W) uint16 images, as many as times.
    ``path`` must not exist or be an empty folder.
    """
    from PIL import Image

    path = Path(path)
    times = np.asarray(times_s, dtype=np.float64)
    if times.ndim != 1 or len(times) == 0 or not np.all(np.isfinite(times)):
        raise FormatError(f"{path}: times_s must be a non-empty (T,) array of finite seconds")
    if np.any(np.diff(times) <= 0):
        raise FormatError(f"{path}: times_s must increase strictly")
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise FormatError(f"{path}: exists already and is not an empty folder")
    if not path.parent.exists():
        raise FormatError(f"{path.parent}: output folder does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent))
    try:
        (tmp / "depth").mkdir()
        shape = (intrinsics.height, intrinsics.width)
        lines = ["# depth maps", "# timestamp filename"]
        n = 0
        for i, depth in enumerate(depth_frames):
            if i >= len(times):
                raise FormatError(f"{path}: more depth frames than timestamps ({len(times)})")
            depth = np.asarray(depth)
            if depth.dtype != np.uint16 or depth.shape != shape:
                raise FormatError(
                    f"{path}: frame {i} must be {shape} uint16, got {depth.shape} {depth.dtype}"
                )
            name = f"depth/{i:06d}.png"
            Image.fromarray(depth).save(tmp / name, compress_level=compress_level)
            lines.append(f"{times[i]:.6f} {name}")
            n += 1
        if n != len(times):
            raise FormatError(f"{path}: {n} depth frames for {len(times)} timestamps")
        if len({f"{t:.6f}" for t in times}) != len(times):
            raise FormatError(f"{path}: timestamps closer than 1 microsecond")
        atomic_write_text(tmp / "depth.txt", "\n".join(lines) + "\n")
        atomic_write_text(tmp / "intrinsics.json", intrinsics_to_json(intrinsics))
        if path.exists():
            path.rmdir()
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise
    return path
