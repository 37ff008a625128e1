"""Depth recordings saved by MATLAB: ``.mat`` v5/v7 (scipy) and v7.3 (HDF5, h5py).

Accepted contents (variable names are matched case-insensitively; dimensions are given in
MATLAB order, H x W = 424 x 512 for a Kinect v2, or as the intrinsics say):

Frames, one variable:
  * depth images, named one of ``DEPTH_NAMES``: ``H x W x T``, ``T x H x W``,
    ``W x H x T`` or ``T x W x H`` (also a single ``H x W`` frame, or a cell array of
    frames); uint16 in depth units (mm), or floating point in metres (all values < 20)
    or millimetres; NaN = no reading;
  * organised point clouds (the thesis recorder), named one of ``CLOUD_NAMES``:
    ``H x W x 3 x T``, ``W x H x 3 x T`` (512x424x3 frames), ``T x H x W x 3``,
    ``T x W x H x 3``, a single frame, or a cell array of ``H x W x 3`` / ``W x H x 3``
    frames; camera frame x right, y down, z forward, metres (millimetres when the median
    depth exceeds 20); NaN or z <= 0 = no reading.
  When no variable has a known name, the only array with one of these shapes is used.

Optional: timestamps (one per frame) ``times_s``/``time_s``/``timestamps``/``timestamp``/
``times``/``time``/``t`` in seconds, or ``times_ms``/``timestamps_ms``/``time_ms`` in
milliseconds; otherwise ``fps``/``frame_rate`` (or the ``fps`` keyword; default 30 Hz)
spaces the frames evenly. Intrinsics: a struct ``intrinsics`` with ``fx, fy, cx, cy`` and
optional ``distortion`` (``[k1 k2 p1 p2 k3]``), ``depth_scale``, or a 3 x 3 ``K`` /
``camera_matrix`` / ``IntrinsicMatrix`` (either MATLAB's transposed form or OpenCV's) with
an optional ``distortion`` variable. Without them, point clouds give their intrinsics by
a least-squares fit of the pinhole-with-distortion model to the organised cloud (a
mirrored cloud is detected and flipped), and depth images fall back to the ``intrinsics``
keyword, else to a typical Kinect v2 (a warning says so).

Point clouds become depth images: ``depth[v, u] = round(z * depth_scale)``.

MATLAB objects (e.g. a ``pointCloud``) cannot be read outside MATLAB: save their arrays
(``ptCloud.Location``) instead. v5/v7 files are loaded into memory whole; v7.3 frames
are read from disk one at a time.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from legmocap.errors import FormatError
from legmocap.geometry.camera import KINECT_V2_DEPTH, CameraIntrinsics

__all__ = [
    "MatRecording",
    "open_mat_recording",
    "read_mat_recording",
    "fit_intrinsics_from_cloud",
    "DEPTH_NAMES",
    "CLOUD_NAMES",
]

log = logging.getLogger(__name__)

DEPTH_NAMES = ("depth", "depth_frames", "depthframes", "depth_mm", "depthimages", "depthimage")
CLOUD_NAMES = (
    "points", "pointcloud", "point_cloud", "pointclouds", "point_clouds", "xyz",
    "ptcloud", "pc", "clouds", "cloud",
)  # fmt: skip
TIME_S_NAMES = (
    "times_s",
    "time_s",
    "timestamps_s",
    "timestamps",
    "timestamp",
    "times",
    "time",
    "t",
)
TIME_MS_NAMES = ("times_ms", "timestamps_ms", "time_ms")
FPS_NAMES = ("fps", "frame_rate", "framerate")
K_NAMES = ("k", "camera_matrix", "intrinsicmatrix", "intrinsic_matrix")


@dataclass(frozen=True)
class MatRecording:
    """A depth recording read from a ``.mat`` file (frames decoded lazily where possible).

    intrinsics_source : "file" (given in the .mat), "given" (keyword), "fitted" (from the
    point cloud) or "assumed" (typical Kinect v2); layout : what was found, for messages.
    """

    path: Path
    intrinsics: CameraIntrinsics
    intrinsics_source: str
    times_s: np.ndarray
    layout: str
    _frame: Callable[[int], np.ndarray]

    @property
    def n_frames(self) -> int:
        return len(self.times_s)

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i``: (height, width) uint16 depth units."""
        return self._frame(i)

    def iter_depth(self) -> Iterator[np.ndarray]:
        for i in range(self.n_frames):
            yield self._frame(i)


# ------------------------------------------------------------------ loading variables


class _Array:
    """A MATLAB array in MATLAB axis order; v7.3 datasets stay on disk (axes reversed)."""

    def __init__(self, data: Any, reversed_axes: bool) -> None:
        self.data = data
        self.reversed = reversed_axes
        shape = tuple(data.shape)
        self.shape = shape[::-1] if reversed_axes else shape
        self.dtype = np.dtype(data.dtype)

    def take(self, axis: int, i: int) -> np.ndarray:
        if axis < 0:
            return self.full()
        nd = len(self.shape)
        index: list[Any] = [slice(None)] * nd
        index[nd - 1 - axis if self.reversed else axis] = i
        out = np.asarray(self.data[tuple(index)])
        return out.T if self.reversed else out

    def full(self) -> np.ndarray:
        out = np.asarray(self.data[()])
        return out.T if self.reversed else out


class _Cell:
    """A cell array (list) of frames."""

    def __init__(self, items: list[Callable[[], np.ndarray]], first: np.ndarray) -> None:
        self.items = items
        self.first = first


def _load_mat(path: Path) -> dict[str, Any]:
    """name (lower case) -> _Array | _Cell | dict (struct) | scalar."""
    if not path.exists():
        raise FormatError(f"{path}: file not found")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a .mat file")
    import h5py
    import scipy.io

    if h5py.is_hdf5(path):
        return _load_v73(path)

    try:
        data = scipy.io.loadmat(path, simplify_cells=True)
    except NotImplementedError:  # scipy's guess "v7.3", but it is not HDF5
        raise FormatError(f"{path}: not a readable MATLAB .mat file (corrupt header)") from None
    except Exception as exc:  # scipy raises many types for corrupt files
        raise FormatError(f"{path}: not a readable MATLAB .mat file ({exc})") from None
    out: dict[str, Any] = {}
    for name, value in data.items():
        if name.startswith("__"):
            continue
        out[name.lower()] = _wrap_v5(value)
    return out


def _wrap_v5(value: Any) -> Any:
    if isinstance(value, dict):
        return {k.lower(): _wrap_v5(v) for k, v in value.items()}
    if isinstance(value, list) or (isinstance(value, np.ndarray) and value.dtype == object):
        items = [np.asarray(v) for v in np.asarray(value, dtype=object).reshape(-1)]
        numeric = [a for a in items if a.dtype.kind in "uif"]
        if not numeric or len(numeric) != len(items):
            return value
        return _Cell([lambda a=a: a for a in items], items[0])
    if isinstance(value, np.ndarray) and value.dtype.kind in "uifb":
        return _Array(value, reversed_axes=False)
    return value


def _load_v73(path: Path) -> dict[str, Any]:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise FormatError(f"{path}: cannot read MATLAB v7.3 file ({exc})") from None
    out: dict[str, Any] = {}
    for name, item in f.items():
        if name.startswith("#"):
            continue
        out[name.lower()] = _wrap_v73(f, item)
    return out  # the file stays open while its datasets are used (closed when collected)


def _wrap_v73(f: Any, item: Any) -> Any:
    import h5py

    if isinstance(item, h5py.Group):
        return {k.lower(): _wrap_v73(f, v) for k, v in item.items()}
    cls = item.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if cls == "cell" or item.dtype == h5py.ref_dtype:
        refs = [r for r in np.asarray(item[()]).reshape(-1)]

        def load(r: Any) -> np.ndarray:
            return np.asarray(f[r][()]).T

        if not refs:
            return None
        return _Cell([lambda r=r: load(r) for r in refs], load(refs[0]))
    if item.dtype.kind not in "uifb":
        return None
    if item.size <= 64:
        value = np.asarray(item[()]).T
        return _Array(value, reversed_axes=False)
    return _Array(item, reversed_axes=True)


# ------------------------------------------------------------------ layouts


def _find(variables: dict[str, Any], names: tuple[str, ...]) -> tuple[str, Any] | None:
    for n in names:
        if n in variables and variables[n] is not None:
            return n, variables[n]
    return None


def _depth_layout(shape: tuple, h: int, w: int) -> tuple[int, bool] | None:
    """(time axis or -1 for a single frame, transposed?) of a depth array shape."""
    if shape == (h, w):
        return -1, False
    if shape == (w, h):
        return -1, True
    if len(shape) == 3:
        for axis, rest, transposed in (
            (2, shape[:2], False), (0, shape[1:], False), (2, shape[:2], True), (0, shape[1:], True)
        ):  # fmt: skip
            if rest == ((w, h) if transposed else (h, w)):
                return axis, transposed
    return None


def _cloud_layout(shape: tuple, h: int, w: int) -> tuple[int, bool] | None:
    if shape in ((h, w, 3), (w, h, 3)):
        return -1, shape[0] == w
    if len(shape) == 4:
        if shape[2] == 3 and shape[:2] in ((h, w), (w, h)):
            return 3, shape[0] == w
        if shape[3] == 3 and shape[1:3] in ((h, w), (w, h)):
            return 0, shape[1] == w
    return None


def _frames_of(value: Any, layout: Callable, h: int, w: int) -> tuple[int, Callable] | None:
    """(number of frames, i -> frame in (h, w[, 3]) orientation) or None."""
    if isinstance(value, _Cell):
        found = layout(tuple(value.first.shape), h, w)
        if found is None or found[0] != -1:
            return None
        transposed = found[1]

        def cell_frame(i: int) -> np.ndarray:
            a = value.items[i]()
            return np.swapaxes(a, 0, 1) if transposed else a

        return len(value.items), cell_frame
    if isinstance(value, _Array):
        found = layout(value.shape, h, w)
        if found is None:
            return None
        axis, transposed = found
        n = 1 if axis < 0 else value.shape[axis]

        def array_frame(i: int) -> np.ndarray:
            a = value.take(axis, i)
            return np.swapaxes(a, 0, 1) if transposed else a

        return n, array_frame
    return None


# ------------------------------------------------------------------ intrinsics


def _scalar(v: Any) -> float:
    a = v.full() if isinstance(v, _Array) else np.asarray(v)
    return float(np.asarray(a, dtype=np.float64).reshape(-1)[0])


def _intrinsics_in_file(
    variables: dict[str, Any], path: Path, h: int, w: int
) -> CameraIntrinsics | None:
    dist = np.zeros(5)
    scale = 1000.0
    found = _find(variables, ("distortion",))
    if found:
        dist = np.asarray(found[1].full(), dtype=np.float64).reshape(-1)
    struct = variables.get("intrinsics")
    if isinstance(struct, dict):
        try:
            fx, fy = _scalar(struct["fx"]), _scalar(struct["fy"])
            cx, cy = _scalar(struct["cx"]), _scalar(struct["cy"])
        except KeyError as exc:
            raise FormatError(f"{path}: intrinsics struct lacks field {exc.args[0]}") from None
        if "distortion" in struct:
            dist = np.asarray(
                struct["distortion"].full() if isinstance(struct["distortion"], _Array)
                else struct["distortion"], dtype=np.float64,
            ).reshape(-1)  # fmt: skip
        if "depth_scale" in struct:
            scale = _scalar(struct["depth_scale"])
        if "width" in struct and "height" in struct:
            w, h = int(_scalar(struct["width"])), int(_scalar(struct["height"]))
    else:
        found = _find(variables, K_NAMES)
        if found is None:
            return None
        k = np.asarray(found[1].full(), dtype=np.float64) if isinstance(found[1], _Array) else None
        if k is None or k.shape != (3, 3):
            raise FormatError(f"{path}: variable {found[0]} must be a 3 x 3 camera matrix")
        if k[2, 0] != 0 or k[2, 1] != 0:  # MATLAB's IntrinsicMatrix is K transposed
            k = k.T
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    if len(dist) == 4:
        dist = np.append(dist, 0.0)
    if dist.shape != (5,) or not np.all(np.isfinite(dist)):
        raise FormatError(f"{path}: distortion must be [k1 k2 p1 p2 k3]")
    if not all(math.isfinite(x) for x in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise FormatError(f"{path}: intrinsics must be finite with positive focal lengths")
    return CameraIntrinsics(w, h, float(fx), float(fy), float(cx), float(cy),
                            tuple(float(x) for x in dist), float(scale))  # type: ignore[arg-type]  # fmt: skip


def fit_intrinsics_from_cloud(
    cloud: np.ndarray, depth_scale: float = 1000.0, max_points: int = 20000
) -> tuple[CameraIntrinsics, bool, bool, float]:
    """Fit a pinhole camera with Brown-Conrady distortion to an organised point cloud.

    Parameters
    ----------
    cloud : (H, W, 3) points in the camera frame (pixel (v, u) holds its 3-D point),
        NaN or z <= 0 where there is no reading.

    Returns
    -------
    (intrinsics, flip_u, flip_v, rms_px)
        flip_u / flip_v tell that the cloud is mirrored horizontally / vertically (the
        intrinsics describe the flipped image); rms_px is the reprojection RMS in pixels.
    """
    from scipy.optimize import least_squares

    h, w = cloud.shape[:2]
    valid = np.all(np.isfinite(cloud), axis=-1) & (cloud[..., 2] > 0)
    v, u = np.nonzero(valid)
    if len(u) < 100:
        raise FormatError("point cloud has fewer than 100 valid points to fit intrinsics")
    if len(u) > max_points:
        pick = np.random.default_rng(0).choice(len(u), max_points, replace=False)
        u, v = u[pick], v[pick]
    p = cloud[v, u].astype(np.float64)
    xn, yn = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    uf, vf = u.astype(float), v.astype(float)
    (fx0, cx0), *_ = np.linalg.lstsq(np.column_stack([xn, np.ones_like(xn)]), uf, rcond=None)
    (fy0, cy0), *_ = np.linalg.lstsq(np.column_stack([yn, np.ones_like(yn)]), vf, rcond=None)
    flip_u, flip_v = fx0 < 0, fy0 < 0
    if flip_u:
        uf, fx0, cx0 = (w - 1) - uf, -fx0, (w - 1) - cx0
    if flip_v:
        vf, fy0, cy0 = (h - 1) - vf, -fy0, (h - 1) - cy0

    def residual(x: np.ndarray) -> np.ndarray:
        k = CameraIntrinsics(w, h, x[0], x[1], x[2], x[3], tuple(x[4:9]))  # type: ignore[arg-type]
        xd, yd = k.distort(xn, yn)
        return np.concatenate([x[0] * xd + x[2] - uf, x[1] * yd + x[3] - vf])

    x0 = np.array([fx0, fy0, cx0, cy0, 0, 0, 0, 0, 0], dtype=np.float64)
    sol = least_squares(residual, x0, method="lm", max_nfev=200)
    rms = float(np.sqrt(np.mean(sol.fun**2)))
    x = sol.x
    k = CameraIntrinsics(
        w, h, float(x[0]), float(x[1]), float(x[2]), float(x[3]),
        (float(x[4]), float(x[5]), float(x[6]), float(x[7]), float(x[8])), float(depth_scale),
    )  # fmt: skip
    return k, bool(flip_u), bool(flip_v), rms


# ------------------------------------------------------------------ the recording


def open_mat_recording(
    path: str | Path,
    *,
    intrinsics: CameraIntrinsics | None = None,
    fps: float | None = None,
    max_fit_rms_px: float = 2.0,
) -> MatRecording:
    """Read a MATLAB depth or point-cloud recording (see the module docstring)."""
    path = Path(path)
    variables = _load_mat(path)
    in_file = _intrinsics_in_file(variables, path, 424, 512)
    base = intrinsics or in_file
    h, w = (base.height, base.width) if base else (424, 512)
    names = ", ".join(sorted(variables)) or "none"

    kind = None
    chosen = _find(variables, DEPTH_NAMES)
    if chosen and _frames_of(chosen[1], _depth_layout, h, w):
        kind = "depth"
    else:
        chosen = _find(variables, CLOUD_NAMES)
        if chosen and _frames_of(chosen[1], _cloud_layout, h, w):
            kind = "cloud"
    if kind is None:
        found = _find(variables, DEPTH_NAMES + CLOUD_NAMES)
        if found is not None:
            shape = found[1].first.shape if isinstance(found[1], _Cell) else found[1].shape
            raise FormatError(
                f"{path}: variable {found[0]} has shape {'x'.join(map(str, shape))}, "
                f"expected {h}x{w}xT depth or {h}x{w}x3xT point-cloud frames"
            )
        candidates = [
            (n, k)
            for n, v in variables.items()
            for k, lay in (("depth", _depth_layout), ("cloud", _cloud_layout))
            if _frames_of(v, lay, h, w)
        ]
        if len(candidates) != 1:
            raise FormatError(
                f"{path}: no depth or point-cloud frames found (variables: {names}; "
                f"expected e.g. 'depth' {h}x{w}xT or 'points' {h}x{w}x3xT)"
            )
        chosen = (candidates[0][0], variables[candidates[0][0]])
        kind = candidates[0][1]
    var_name, value = chosen
    layout_fn = _depth_layout if kind == "depth" else _cloud_layout
    n, raw_frame = _frames_of(value, layout_fn, h, w)  # type: ignore[misc]
    if n == 0:
        raise FormatError(f"{path}: variable {var_name} holds no frames")

    times_s = _times(variables, path, n, fps)
    source = "given" if intrinsics else ("file" if in_file else "")
    if kind == "depth":
        k = base
        if k is None:
            log.warning("%s: no intrinsics in the file; assuming a typical Kinect v2", path)
            k, source = KINECT_V2_DEPTH, "assumed"
        scale = _depth_units(raw_frame(0))

        def frame(i: int) -> np.ndarray:
            return _to_uint16(raw_frame(i), scale * k.depth_scale / 1000.0, path, i)

        layout = f"depth variable {var_name!r}"
    else:
        first = np.asarray(raw_frame(0), dtype=np.float64)
        valid = np.all(np.isfinite(first), axis=-1) & (first[..., 2] > 0)
        if not valid.any():
            raise FormatError(f"{path}: first point-cloud frame has no valid points")
        unit_m = 0.001 if np.median(first[..., 2][valid]) > 20 else 1.0
        depth_scale = base.depth_scale if base else 1000.0
        flip_u = flip_v = False
        if base is None:
            k, flip_u, flip_v, rms = fit_intrinsics_from_cloud(first * unit_m, depth_scale)
            if rms > max_fit_rms_px:
                raise FormatError(
                    f"{path}: point cloud does not fit a pinhole camera (RMS {rms:.2f} px); "
                    "give the intrinsics"
                )
            source = "fitted"
            log.info("%s: fitted intrinsics %s (RMS %.3f px)", path, k, rms)
        else:
            k = base
            _, flip_u, flip_v, _ = fit_intrinsics_from_cloud(first * unit_m, depth_scale, 2000)

        def frame(i: int) -> np.ndarray:
            c = np.asarray(raw_frame(i), dtype=np.float64)
            z = c[..., 2] * unit_m
            ok = np.all(np.isfinite(c), axis=-1) & (z > 0)
            depth = np.where(ok, np.rint(np.where(ok, z, 0) * depth_scale), 0)
            if flip_u:
                depth = depth[:, ::-1]
            if flip_v:
                depth = depth[::-1, :]
            return np.ascontiguousarray(np.clip(depth, 0, 65535).astype(np.uint16))

        layout = f"point-cloud variable {var_name!r}" + (" (mirrored)" if flip_u or flip_v else "")
    times_s.setflags(write=False)
    return MatRecording(path, k, source, times_s, layout, frame)


def read_mat_recording(
    path: str | Path, **options: Any
) -> tuple[CameraIntrinsics, np.ndarray, Iterator[np.ndarray]]:
    """(intrinsics, times_s (T,), iterator of (H, W) uint16 depth) of a ``.mat`` file."""
    rec = open_mat_recording(path, **options)
    return rec.intrinsics, rec.times_s, rec.iter_depth()


def _times(variables: dict[str, Any], path: Path, n: int, fps: float | None) -> np.ndarray:
    for names, factor in ((TIME_S_NAMES, 1.0), (TIME_MS_NAMES, 1e-3)):
        found = _find(variables, names)
        if found and isinstance(found[1], _Array):
            t = np.asarray(found[1].full(), dtype=np.float64).reshape(-1) * factor
            if len(t) != n:
                raise FormatError(
                    f"{path}: variable {found[0]} has {len(t)} timestamps for {n} frames"
                )
            if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
                raise FormatError(f"{path}: timestamps in {found[0]} do not increase")
            return t - t[0]
    found = _find(variables, FPS_NAMES)
    rate = _scalar(found[1]) if found else fps
    if rate is None:
        log.warning("%s: no timestamps or frame rate in the file; assuming 30 Hz", path)
        rate = 30.0
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError(f"{path}: frame rate must be positive, got {rate}")
    return np.arange(n, dtype=np.float64) / rate


def _depth_units(first: np.ndarray) -> float:
    """Multiplier to millimetres: 1000 for float metres, else 1."""
    a = np.asarray(first)
    if a.dtype.kind == "f":
        finite = a[np.isfinite(a) & (a > 0)]
        if finite.size and finite.max() < 20:
            return 1000.0
    return 1.0


def _to_uint16(a: np.ndarray, factor: float, path: Path, i: int) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype == np.uint16 and factor == 1.0:
        return np.ascontiguousarray(a)
    f = np.asarray(a, dtype=np.float64) * factor
    f = np.where(np.isfinite(f) & (f > 0), f, 0.0)
    if f.max(initial=0) > 65535:
        raise FormatError(f"{path}: frame {i} has depth beyond 65535 units")
    return np.ascontiguousarray(np.rint(f).astype(np.uint16))
