"""Closest model points per segment, in the segment's own frame.

Each segment's surface is indexed once (it is rigid in its frame): either a k-d tree
(scipy cKDTree) or a precomputed voxel field of candidate nearest points (the per-segment
distance fields of DART, Schmidt et al. 2014/2015, here storing the indices of the
``n_candidates`` model points nearest each cell centre; the exact nearest among them is then
taken per query point). Queries transform the data into each segment's frame.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from legmocap.config import TrackConfig
from legmocap.models.articulated import ArticulatedModel
from legmocap.tracking.kernels import nearest_from_cell

__all__ = ["SegmentIndex", "ModelIndex", "model_index", "config_index", "without_segments"]


@numba.njit(cache=True)
def _grid_nearest(local, grid, origin, cell_m, points, neighbours, max_d):  # pragma: no cover
    n = local.shape[0]
    nx, ny, nz = grid.shape[:3]
    idx = np.full(n, -1, np.int64)
    dist = np.full(n, np.inf)
    for p in range(n):
        cx = int(np.floor((local[p, 0] - origin[0]) / cell_m + 0.5))
        cy = int(np.floor((local[p, 1] - origin[1]) / cell_m + 0.5))
        cz = int(np.floor((local[p, 2] - origin[2]) / cell_m + 0.5))
        if cx < 0 or cy < 0 or cz < 0 or cx >= nx or cy >= ny or cz >= nz:
            continue
        best, bd = nearest_from_cell(grid[cx, cy, cz], points, neighbours, local[p, 0],
                                     local[p, 1], local[p, 2])  # fmt: skip
        if best < 0:
            continue
        bd = np.sqrt(bd)
        if bd <= max_d:
            idx[p] = best
            dist[p] = bd
    return idx, dist


@dataclass
class SegmentIndex:
    """Nearest-point index of one segment (local frame).

    points, normals : (n, 3); cut_normals (c, 3), cut_offsets (c,): transition planes.
    """

    points: np.ndarray
    normals: np.ndarray
    cut_normals: np.ndarray
    cut_offsets: np.ndarray
    tree: cKDTree
    grid_origin: np.ndarray | None = None
    grid_cell_m: float = 0.0
    grid: np.ndarray | None = None  # (nx, ny, nz, k) int32, -1 = none
    neighbours: np.ndarray | None = None  # (n, 8) model-point neighbour graph (refinement)
    grid_lb: np.ndarray | None = None  # (nx, ny, nz) uint8 lower bound (mm) of the distance

    def build_grid(self, cell_m: float, margin_m: float, n_candidates: int) -> None:
        """Precompute the candidate field over the bounding box grown by margin_m.

        The model points are binned into cells; a Euclidean distance transform of the
        occupied cells (scipy.ndimage) gives every cell its nearest occupied cell, whose
        points (up to ``n_candidates``) become the cell's candidates.
        """
        lo = self.points.min(0) - margin_m
        hi = self.points.max(0) + margin_m
        dims = np.ceil((hi - lo) / cell_m).astype(int) + 1
        cell = np.floor((self.points - lo) / cell_m + 0.5).astype(np.int64)
        flat = np.ravel_multi_index(cell.T, dims)
        order = np.argsort(flat, kind="stable")
        flat_sorted = flat[order]
        first = np.searchsorted(flat_sorted, flat_sorted, side="left")
        rank = np.arange(len(flat_sorted)) - first
        keep = rank < n_candidates
        table = np.full((int(np.prod(dims)), n_candidates), -1, np.int32)
        table[flat_sorted[keep], rank[keep]] = order[keep]
        occupied = np.zeros(dims, bool)
        occupied.flat[flat] = True
        dist, nearest = ndimage.distance_transform_edt(
            ~occupied, return_indices=True, sampling=cell_m
        )
        src = np.ravel_multi_index(nearest.reshape(3, -1), dims)
        grid = table[src]
        grid[dist.reshape(-1) > margin_m + cell_m] = -1
        self.grid = grid.reshape(*dims, n_candidates)
        # a point of a cell and a model point lie within half a cell diagonal of their
        # cells' centres, which are at least the transform's distance apart
        # (whole millimetres, rounded down: one byte per cell, little memory traffic)
        lb_mm = np.floor(1e3 * np.maximum(dist - np.sqrt(3.0) * cell_m, 0.0))
        self.grid_lb = np.minimum(lb_mm, 255).astype(np.uint8)
        _, nb = self.tree.query(self.points, k=min(9, len(self.points)))
        self.neighbours = np.asarray(nb, np.int32).reshape(len(self.points), -1)
        self.grid_origin = lo
        self.grid_cell_m = cell_m

    def nearest(self, local: np.ndarray, max_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest model point index (-1 = none) and distance (inf) for local points (n, 3)."""
        len(local)
        if self.grid is None:
            d, i = self.tree.query(local, k=1, distance_upper_bound=max_distance_m)
            i = np.where(np.isfinite(d), i, -1)
            return i, d
        return _grid_nearest(
            np.ascontiguousarray(local, np.float64),
            self.grid,
            self.grid_origin,
            self.grid_cell_m,
            self.points,
            self.neighbours,
            max_distance_m,
        )

    def beyond_cuts(self, local: np.ndarray) -> np.ndarray:
        """(n,) bool: points beyond one of the segment's transition planes."""
        if len(self.cut_offsets) == 0:
            return np.zeros(len(local), bool)
        return np.any(local @ self.cut_normals.T > self.cut_offsets, axis=1)


@dataclass
class ModelIndex:
    """The segment indices of a model (the leg's four, and the left thigh when indexed),
    plus a fixed subsample of model points per segment for the model-to-data terms."""

    segments: list[SegmentIndex]
    sample_idx: list[np.ndarray]
    packed: object = None  # kernels.PackedIndex of the grid method
    #: (n_model_points,) weight of the data matched to each model point (global indices,
    #: segments in order): the hip taper, 1 elsewhere
    point_weights: np.ndarray | None = None

    @property
    def offsets(self) -> np.ndarray:
        """(S,) global index of each segment's first model point (segments in order)."""
        return np.cumsum([0] + [len(s.points) for s in self.segments[:-1]])

    @cached_property
    def weights(self) -> np.ndarray:
        """(n_model_points,) ``point_weights``, or 1 everywhere when there are none."""
        if self.point_weights is not None:
            return np.ascontiguousarray(self.point_weights, float)
        return np.ones(sum(len(s.points) for s in self.segments))

    @cached_property
    def without_left_thigh(self) -> ModelIndex:
        """This index with the left thigh (a fifth segment) out of the fit
        (:func:`without_segments`), or itself when it has none."""
        return without_segments(self, (4,)) if len(self.segments) > 4 else self

    @cached_property
    def pelvis_only(self) -> ModelIndex:
        """This index with every segment but the pelvis out of the fit (:func:`without_segments`):
        the leg still takes the data nearest to it, so none of it pulls the pelvis."""
        return without_segments(self, tuple(range(1, len(self.segments))))

    @cached_property
    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The model-to-data samples of all segments in order (segment frames): points
        (M, 3), normals (M, 3), segment (M,) and weight (M,) (the hip taper, else 1)."""
        sel = self.sample_idx
        pts = np.concatenate([s.points[i] for s, i in zip(self.segments, sel, strict=True)])
        nrm = np.concatenate([s.normals[i] for s, i in zip(self.segments, sel, strict=True)])
        seg = np.concatenate([np.full(len(i), k, np.int64) for k, i in enumerate(sel)])
        glob = np.concatenate([first + i for first, i in zip(self.offsets, sel, strict=True)])
        return (np.ascontiguousarray(pts, float), np.ascontiguousarray(nrm, float), seg,
                self.weights[glob])  # fmt: skip


def without_segments(index: ModelIndex, dropped: tuple[int, ...]) -> ModelIndex:
    """The index with the segments ``dropped`` (indices) out of the fit: data matched to
    their model points and their model-to-data samples weigh 0. They still take the data
    nearest to them (a blurred shank's smear does not pull the thigh) and are still counted
    in the coverage statistics."""
    w = np.array(index.weights, float)
    for k in dropped:
        first = int(index.offsets[k])
        w[first : first + len(index.segments[k].points)] = 0.0
    return ModelIndex(index.segments, index.sample_idx, index.packed, point_weights=w)


_CACHE: dict[tuple, tuple[weakref.ref, ModelIndex]] = {}


def _hip_taper(segments, taper_m: float) -> np.ndarray:
    """Per model point of the segments (global index): min(1, distance to the hip plane /
    taper_m) on the pelvis and thigh, 1 elsewhere."""
    out = []
    for seg in segments:
        w = np.ones(len(seg.points_m))
        if taper_m > 0:
            for cut in seg.cut_planes:
                if {seg.name, cut.neighbour} == {"pelvis", "thigh"}:
                    d = cut.offset_m - np.asarray(seg.points_m, float) @ cut.normal
                    w = np.minimum(w, np.clip(d / taper_m, 0.0, 1.0))
        out.append(w)
    return np.concatenate(out)


def config_index(model: ArticulatedModel, config: TrackConfig, *, left_thigh: bool = False
                 ) -> ModelIndex:  # fmt: skip
    """:func:`model_index` with a TrackConfig's options (``closest_points``,
    ``grid_cell_m``, ``max_correspondence_m`` as the grid's margin, ``model_samples``,
    ``hip_taper_m``)."""
    return model_index(
        model,
        method=config.closest_points,
        cell_m=config.grid_cell_m,
        margin_m=config.max_correspondence_m,
        model_samples=config.model_samples,
        hip_taper_m=config.hip_taper_m,
        left_thigh=left_thigh,
    )


def model_index(
    model: ArticulatedModel,
    *,
    method: str = "grid",
    cell_m: float = 0.004,
    margin_m: float = 0.05,
    n_candidates: int = 4,
    model_samples: int = 250,
    hip_taper_m: float = 0.0,
    left_thigh: bool = False,
) -> ModelIndex:
    """Build (or reuse, for the same model object and options) the model's closest-point index.

    hip_taper_m : model points of the pelvis and thigh nearer the hip transition plane than
    this get the weight distance / hip_taper_m (0: every weight 1); left_thigh : index
    ``model.left_thigh`` (when the model has one) as a fifth segment.
    """
    left_thigh = bool(left_thigh and model.left_thigh is not None)
    key = (id(model), method, cell_m, margin_m, n_candidates, model_samples, hip_taper_m,
           left_thigh)  # fmt: skip
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is model:
        return hit[1]
    segs = []
    samples = []
    rng = np.random.default_rng(0)
    indexed = model.segments + ((model.left_thigh,) if left_thigh else ())
    for seg in indexed:
        pts = np.asarray(seg.points_m, float)
        nrm = np.asarray(seg.normals, float)
        cn = np.array([c.normal for c in seg.cut_planes], float).reshape(-1, 3)
        co = np.array([c.offset_m for c in seg.cut_planes], float)
        si = SegmentIndex(pts, nrm, cn, co, cKDTree(pts))
        if method == "grid":
            si.build_grid(cell_m, margin_m, n_candidates)
        segs.append(si)
        k = min(model_samples, len(pts))
        samples.append(np.sort(rng.choice(len(pts), size=k, replace=False)))
    packed = None
    if method == "grid":
        from legmocap.tracking.kernels import pack_index

        packed = pack_index(segs)
    index = ModelIndex(segs, samples, packed, _hip_taper(indexed, hip_taper_m))
    for k in [k for k, (ref, _) in _CACHE.items() if ref() is None]:
        del _CACHE[k]
    _CACHE[key] = (weakref.ref(model), index)
    return index
