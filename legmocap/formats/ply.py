"""PLY scans: point clouds or triangle meshes, binary or ASCII, in metres.

``read_scan`` checks the header itself (so a wrong file gives a clear message), reads the
data with Open3D and falls back to a small numpy reader for vertex-only files Open3D
cannot read; ``write_ply`` writes double-precision PLY atomically.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_path

__all__ = ["Scan", "PlyHeader", "read_ply_header", "read_scan", "write_ply"]

log = logging.getLogger(__name__)

_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


@dataclass(frozen=True)
class Scan:
    """A static scan of the subject.

    points_m : (n, 3) float64, metres; normals : (n, 3) float64 unit vectors or None;
    triangles : (m, 3) int64 vertex indices or None (a point cloud); source : the file.
    """

    points_m: np.ndarray
    normals: np.ndarray | None
    triangles: np.ndarray | None
    source: Path | None = None

    @property
    def is_mesh(self) -> bool:
        return self.triangles is not None and len(self.triangles) > 0


@dataclass(frozen=True)
class PlyHeader:
    """What a PLY header declares: format, elements ``[(name, count, properties)]`` where a
    property is ``(name, type)`` or ``(name, ("list", count_type, item_type))``."""

    format: str
    elements: tuple[tuple[str, int, tuple], ...]
    header_bytes: int

    def count(self, element: str) -> int:
        return next((n for name, n, _ in self.elements if name == element), 0)

    def properties(self, element: str) -> tuple:
        return next((p for name, _, p in self.elements if name == element), ())


def read_ply_header(path: str | Path) -> PlyHeader:
    """Parse and check a PLY header; FormatError naming the file when it is not PLY."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(1 << 16)
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise FormatError(f"{path}: is a folder, not a PLY file") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    if not head.startswith(b"ply"):
        raise FormatError(f"{path}: not a PLY file (does not start with 'ply')")
    match = re.search(rb"end_header\r?\n", head)
    if match is None:
        raise FormatError(f"{path}: PLY header has no end_header line")
    try:
        lines = head[: match.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise FormatError(f"{path}: PLY header is not ASCII text") from None
    fmt = None
    elements: list[list] = []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        bad = f"{path}: PLY header line {number} is malformed: {line.strip()!r}"
        if words[0] == "format":
            if len(words) != 3 or words[1] not in _FORMATS:
                raise FormatError(f"{path}: unknown PLY format {' '.join(words[1:])!r}")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise FormatError(bad)
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property":
            if not elements:
                raise FormatError(bad)
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _TYPES or words[3] not in _TYPES:
                    raise FormatError(bad)
                elements[-1][2].append((words[4], ("list", _TYPES[words[2]], _TYPES[words[3]])))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
            else:
                raise FormatError(bad)
        else:
            raise FormatError(bad)
    if fmt is None:
        raise FormatError(f"{path}: PLY header has no format line")
    return PlyHeader(fmt, tuple((n, c, tuple(p)) for n, c, p in elements), header_bytes=match.end())


def read_scan(path: str | Path) -> Scan:
    """Read a PLY point cloud or mesh (binary or ASCII) and validate it.

    Returns
    -------
    Scan
        points_m (n, 3) float64; normals (n, 3) or None; triangles (m, 3) or None.

    Raises
    ------
    FormatError
        not a PLY file, no vertices, no x/y/z, non-finite coordinates, bad face indices.
    """
    path = Path(path)
    header = read_ply_header(path)
    names = [p[0] for p in header.properties("vertex")]
    n_vertices = header.count("vertex")
    if n_vertices == 0:
        raise FormatError(f"{path}: PLY scan has no vertices (empty cloud)")
    if not {"x", "y", "z"} <= set(names):
        raise FormatError(f"{path}: PLY vertices have no x, y, z properties")
    has_normals = {"nx", "ny", "nz"} <= set(names)
    n_faces = header.count("face")
    if header.format != "ascii":
        _check_binary_size(path, header)

    points, normals, triangles = _read_open3d(path, n_faces > 0, has_normals)
    if points is None or len(points) != n_vertices:
        if n_faces > 0:
            raise FormatError(
                f"{path}: cannot read the PLY mesh (header declares {n_vertices} vertices)"
            )
        points, normals = _read_vertices_numpy(path, header, has_normals)

    points = np.asarray(points, dtype=np.float64)
    if not np.all(np.isfinite(points)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(points), axis=1)))
        raise FormatError(f"{path}: {bad} vertices have NaN or infinite coordinates")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if len(normals) != len(points) or not np.all(np.isfinite(normals)):
            log.warning("%s: ignoring invalid normals", path)
            normals = None
    if triangles is not None:
        triangles = np.asarray(triangles, dtype=np.int64)
        if len(triangles) == 0:
            triangles = None
        elif triangles.min() < 0 or triangles.max() >= len(points):
            raise FormatError(f"{path}: PLY faces index vertices that do not exist")
    return Scan(points_m=points, normals=normals, triangles=triangles, source=path)


def _check_binary_size(path: Path, header: PlyHeader) -> None:
    """A binary file must hold at least what its header declares (lists: >= count byte)."""
    need = header.header_bytes
    for _, count, props in header.elements:
        per_item = sum(
            np.dtype(t[1]).itemsize if isinstance(t, tuple) else np.dtype(t).itemsize
            for _, t in props
        )
        need += count * per_item
    size = path.stat().st_size
    if size < need:
        raise FormatError(
            f"{path}: PLY file is truncated ({size} bytes, header declares at least {need})"
        )


def _read_open3d(
    path: Path, mesh: bool, has_normals: bool
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    import open3d as o3d

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        if mesh:
            m = o3d.io.read_triangle_mesh(str(path))
            points = np.asarray(m.vertices)
            normals = np.asarray(m.vertex_normals) if has_normals else None
            triangles = np.asarray(m.triangles)
            return (points if len(points) else None), normals, triangles
        pc = o3d.io.read_point_cloud(str(path), format="ply")
    points = np.asarray(pc.points)
    normals = np.asarray(pc.normals) if has_normals and pc.has_normals() else None
    return (points if len(points) else None), normals, None


def _read_vertices_numpy(
    path: Path, header: PlyHeader, has_normals: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertex-only PLY with scalar properties: the element just after the header."""
    props = header.properties("vertex")
    if header.elements[0][0] != "vertex" or any(isinstance(t, tuple) for _, t in props):
        raise FormatError(f"{path}: unsupported PLY layout (vertex element with list properties)")
    n = header.count("vertex")
    names = [p for p, _ in props]
    try:
        if header.format == "ascii":
            with path.open("rb") as fh:
                fh.seek(header.header_bytes)
                data = np.loadtxt(fh, dtype=np.float64, max_rows=n, ndmin=2)
            if data.shape != (n, len(names)):
                raise ValueError("wrong number of values")
            cols = {name: data[:, i] for i, name in enumerate(names)}
        else:
            endian = "<" if header.format == "binary_little_endian" else ">"
            dtype = np.dtype([(p, endian + t) for p, t in props])
            raw = path.read_bytes()[header.header_bytes :]
            if len(raw) < n * dtype.itemsize:
                raise ValueError("file is shorter than its header says")
            rec = np.frombuffer(raw, dtype=dtype, count=n)
            cols = {name: rec[name].astype(np.float64) for name in names}
    except ValueError as exc:
        raise FormatError(f"{path}: PLY vertex data is malformed ({exc})") from None
    points = np.column_stack([cols["x"], cols["y"], cols["z"]])
    normals = np.column_stack([cols["nx"], cols["ny"], cols["nz"]]) if has_normals else None
    return points, normals


def write_ply(
    path: str | Path,
    points_m: np.ndarray,
    normals: np.ndarray | None = None,
    triangles: np.ndarray | None = None,
    binary: bool = True,
) -> Path:
    """Write points (n, 3) metres, optional normals (n, 3) and triangles (m, 3), atomically.

    Coordinates are written as doubles, faces as ``uchar`` counts and ``int`` indices.
    """
    path = Path(path)
    points = np.asarray(points_m, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise FormatError(f"{path}: points must be a non-empty (n, 3) array, got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise FormatError(f"{path}: refusing to write NaN or infinite coordinates")
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    columns = [points]
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != points.shape:
            raise FormatError(f"{path}: normals shape {normals.shape} != points {points.shape}")
        fields += [("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")]
        columns.append(normals)
    tri = None
    if triangles is not None:
        tri = np.asarray(triangles, dtype=np.int64)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise FormatError(f"{path}: triangles must be (m, 3), got {tri.shape}")
        if len(tri) and (tri.min() < 0 or tri.max() >= len(points)):
            raise FormatError(f"{path}: triangles index vertices that do not exist")
    lines = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment written by legmocap",
        f"element vertex {len(points)}",
        *(f"property double {name}" for name, _ in fields),
    ]
    if tri is not None:
        lines += [f"element face {len(tri)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")
    values = np.hstack(columns)
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        fh.write(header)
        if binary:
            rec = np.empty(len(points), dtype=np.dtype(fields))
            for i, (name, _) in enumerate(fields):
                rec[name] = values[:, i]
            fh.write(rec.tobytes())
            if tri is not None:
                faces = np.empty(len(tri), dtype=[("n", "u1"), ("i", "<i4", (3,))])
                faces["n"] = 3
                faces["i"] = tri
                fh.write(faces.tobytes())
        else:
            np.savetxt(fh, values, fmt="%.17g")
            if tri is not None:
                np.savetxt(fh, np.column_stack([np.full(len(tri), 3), tri]), fmt="%d")
    return path
