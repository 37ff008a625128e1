"""The model file (HDF5): the articulated leg of one subject and its provenance.

Layout (``docs/model-format.md``)::

    /                     attrs legmocap_kind="model", format_version, legmocap_version,
                          created_utc, subject_id, config_json, provenance_json
    /model                attrs subject_id, knee_ref_rad, ankle_ref_rad, segment_names,
                          provenance_json; datasets hip_in_pelvis_m (3,), hip_in_thigh_m,
                          knee_in_thigh_m, knee_in_shank_m, knee_axis_thigh,
                          ankle_in_shank_m, ankle_in_foot_m, ankle_axis_shank,
                          R0_thigh_shank (3,3), R0_shank_foot (3,3), q_scan (11,)
    /model/segments/<name>   attrs index; datasets points_m (n,3), normals (n,3),
                          T_scan_segment (4,4), landmark_names (M,) str, landmarks_m (M,3),
                          cut_plane_normals (k,3), cut_plane_offsets_m (k,),
                          cut_plane_neighbours (k,) str
    /model/left_thigh     (optional) the same datasets: the other thigh, an aid of the
                          tracker (``ArticulatedModel.left_thigh``)

``write_model_group`` / ``read_model_group`` write and read the ``/model`` group alone (the
result file embeds it).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from legmocap import __version__
from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_path
from legmocap.formats.h5attrs import open_checked, plain, to_json, utc_now
from legmocap.models.articulated import (
    N_COORDINATES,
    SEGMENTS,
    ArticulatedModel,
    CutPlane,
    Segment,
)
from legmocap.models.symmetry import symmetry_entry

__all__ = [
    "FORMAT_VERSION",
    "write_model",
    "read_model",
    "write_model_group",
    "read_model_group",
    "describe",
]

FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)

#: chain datasets: name -> shape
_CHAIN: dict[str, tuple[int, ...]] = {
    "hip_in_pelvis_m": (3,),
    "hip_in_thigh_m": (3,),
    "knee_in_thigh_m": (3,),
    "knee_in_shank_m": (3,),
    "knee_axis_thigh": (3,),
    "ankle_in_shank_m": (3,),
    "ankle_in_foot_m": (3,),
    "ankle_axis_shank": (3,),
    "R0_thigh_shank": (3, 3),
    "R0_shank_foot": (3, 3),
    "q_scan": (N_COORDINATES,),
}
_STR = h5py.string_dtype()


def _config_dict(config: Any) -> dict:
    if config is None:
        return {}
    if isinstance(config, dict):
        return config
    from legmocap.config import Config, ModelConfig, config_to_dict

    if isinstance(config, Config):
        return config_to_dict(config)
    if isinstance(config, ModelConfig):
        return {"model": dataclasses.asdict(config)}
    raise TypeError(f"config must be a Config, ModelConfig or dict, got {type(config).__name__}")


def write_model_group(group: h5py.Group, model: ArticulatedModel) -> None:
    """Write ``model`` into an (empty) HDF5 group."""
    _validate_model(model)
    group.attrs["subject_id"] = str(model.subject_id)
    group.attrs["knee_ref_rad"] = float(model.knee_ref_rad)
    group.attrs["ankle_ref_rad"] = float(model.ankle_ref_rad)
    group.attrs["segment_names"] = np.array([s.name for s in model.segments], dtype=_STR)
    group.attrs["provenance_json"] = to_json(model.provenance)
    for name in _CHAIN:
        group.create_dataset(name, data=np.asarray(getattr(model, name), np.float64))
    segs = group.create_group("segments")
    for k, seg in enumerate(model.segments):
        _write_segment(segs.create_group(seg.name), seg, k)
    if model.left_thigh is not None:
        _write_segment(group.create_group("left_thigh"), model.left_thigh, -1)


def _write_segment(g: h5py.Group, seg: Segment, index: int) -> None:
    g.attrs["index"] = index
    opts = {"compression": "gzip", "compression_opts": 4} if len(seg.points_m) else {}
    g.create_dataset("points_m", data=np.asarray(seg.points_m, np.float64), **opts)
    g.create_dataset("normals", data=np.asarray(seg.normals, np.float64), **opts)
    g.create_dataset("T_scan_segment", data=np.asarray(seg.T_scan_segment, np.float64))
    names = list(seg.landmarks_m)
    g.create_dataset("landmark_names", data=np.array(names, dtype=_STR))
    lm = np.stack([seg.landmarks_m[n] for n in names]) if names else np.zeros((0, 3))
    g.create_dataset("landmarks_m", data=np.asarray(lm, np.float64))
    planes = seg.cut_planes
    g.create_dataset(
        "cut_plane_normals",
        data=np.array([p.normal for p in planes], np.float64).reshape(-1, 3),
    )
    g.create_dataset("cut_plane_offsets_m", data=np.array([p.offset_m for p in planes], np.float64))
    g.create_dataset(
        "cut_plane_neighbours", data=np.array([p.neighbour for p in planes], dtype=_STR)
    )


def _validate_model(model: ArticulatedModel) -> None:
    if "\x00" in str(model.subject_id):
        raise FormatError("model subject_id must not contain NUL characters")
    names = tuple(s.name for s in model.segments)
    if names != SEGMENTS:
        raise FormatError(f"model segments must be {SEGMENTS}, got {names}")
    for name, shape in _CHAIN.items():
        value = np.asarray(getattr(model, name), float)
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise FormatError(f"model {name} must be finite with shape {shape}")
    extra = () if model.left_thigh is None else (model.left_thigh,)
    for seg in model.segments + extra:
        p, n = np.asarray(seg.points_m), np.asarray(seg.normals)
        if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
            raise FormatError(f"model segment {seg.name}: points and normals must be (n, 3)")


def read_model_group(group: h5py.Group, source: str | Path = "") -> ArticulatedModel:
    """The model stored in ``group`` by :func:`write_model_group`.

    source : the file, named in error messages.
    """
    where = f"{source or group.file.filename}"

    def need(obj: h5py.Group, key: str) -> Any:
        if key not in obj:
            raise FormatError(f"{where}: missing {obj.name.rstrip('/')}/{key}")
        return obj[key]

    def array(obj: h5py.Group, key: str, shape: tuple | None = None) -> np.ndarray:
        item = need(obj, key)
        if not isinstance(item, h5py.Dataset):
            raise FormatError(f"{where}: {item.name} is not a dataset")
        value = np.asarray(item[()])
        if shape is not None and value.shape != shape:
            raise FormatError(f"{where}: {item.name} has shape {value.shape}, expected {shape}")
        return value

    def attr(obj: h5py.HLObject, key: str) -> Any:
        if key not in obj.attrs:
            raise FormatError(f"{where}: {obj.name} lacks attribute {key!r}")
        return obj.attrs[key]

    def read_segment(g: h5py.Group, name: str) -> Segment:
        points = array(g, "points_m").astype(np.float64).reshape(-1, 3)
        normals = array(g, "normals").astype(np.float64).reshape(-1, 3)
        if normals.shape != points.shape:
            raise FormatError(f"{where}: {g.name} normals and points differ in shape")
        names = [plain(x) for x in array(g, "landmark_names").tolist()]
        lm = array(g, "landmarks_m").astype(np.float64).reshape(-1, 3)
        if len(lm) != len(names):
            raise FormatError(
                f"{where}: {g.name} has {len(names)} landmark names, {len(lm)} positions"
            )
        pn = array(g, "cut_plane_normals").astype(np.float64).reshape(-1, 3)
        po = array(g, "cut_plane_offsets_m").astype(np.float64).reshape(-1)
        pb = [plain(x) for x in array(g, "cut_plane_neighbours").tolist()]
        if not len(pn) == len(po) == len(pb):
            raise FormatError(f"{where}: {g.name} cut plane arrays differ in length")
        return Segment(
            name=name,
            points_m=points,
            normals=normals,
            landmarks_m={n: lm[i].copy() for i, n in enumerate(names)},
            T_scan_segment=array(g, "T_scan_segment", (4, 4)).astype(np.float64),
            cut_planes=tuple(
                CutPlane(normal=pn[i].copy(), offset_m=float(po[i]), neighbour=pb[i])
                for i in range(len(pb))
            ),
        )

    try:
        chain = {k: array(group, k, shape).astype(np.float64) for k, shape in _CHAIN.items()}
        segs_group = need(group, "segments")
        segments = [read_segment(need(segs_group, name), name) for name in SEGMENTS]
        left = read_segment(group["left_thigh"], "left_thigh") if "left_thigh" in group else None
        provenance = json.loads(plain(group.attrs.get("provenance_json", "{}")))
        return ArticulatedModel(
            segments=tuple(segments),
            knee_ref_rad=float(attr(group, "knee_ref_rad")),
            ankle_ref_rad=float(attr(group, "ankle_ref_rad")),
            subject_id=str(plain(group.attrs.get("subject_id", ""))),
            provenance=provenance,
            left_thigh=left,
            **chain,
        )
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{where}: malformed model ({exc})") from None


def write_model(path: str | Path, model: ArticulatedModel, config: Any = None) -> Path:
    """Write a model file atomically.

    path : the ``.h5`` file (replaced if it exists); config : the resolved ``Config`` (or
    ``ModelConfig``) the model was built with, recorded as provenance. The model's own
    ``provenance`` (inputs with their sha256, builder details) is stored, completed with the
    legmocap version, the creation time and the configuration.
    """
    path = Path(path)
    created = utc_now()
    config_dict = _config_dict(config)
    provenance = {
        **model.provenance,
        "legmocap_version": __version__,
        "created_utc": created,
        "config": config_dict,
    }
    model = dataclasses.replace(model, provenance=provenance)
    _validate_model(model)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["legmocap_kind"] = "model"
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["legmocap_version"] = __version__
            f.attrs["created_utc"] = created
            f.attrs["subject_id"] = str(model.subject_id)
            f.attrs["config_json"] = to_json(config_dict)
            f.attrs["provenance_json"] = to_json(provenance)
            write_model_group(f.create_group("model"), model)
    return path


def _open(path: Path) -> h5py.File:
    return open_checked(path, "model", SUPPORTED_VERSIONS, ("model",))


def read_model(path: str | Path) -> ArticulatedModel:
    """The model of a model file (validated)."""
    path = Path(path)
    with _open(path) as f:
        return read_model_group(f["model"], path)


def describe(path: str | Path) -> str:
    """A human-readable summary of a model file (several lines)."""
    path = Path(path)
    with _open(path) as f:
        created = str(plain(f.attrs.get("created_utc", "")))
        version = str(plain(f.attrs.get("legmocap_version", "")))
        model = read_model_group(f["model"], path)
    prov = model.provenance
    lines = [
        f"{path}: legmocap model (format {FORMAT_VERSION}), made by legmocap {version} "
        f"on {created}",
        f"  subject: {model.subject_id or '(not given)'}",
    ]
    for seg in model.segments:
        markers = ", ".join(seg.landmarks_m)
        lines.append(
            f"  {seg.name:<6} {len(seg.points_m):>6} points, markers {markers}; "
            f"cut by {', '.join(p.neighbour for p in seg.cut_planes) or '-'}"
        )
    if model.left_thigh is None:
        lines.append("  no left thigh (the scan shows too little of it): pelvis yaw from the leg")
    else:
        lines.append(f"  left thigh {len(model.left_thigh.points_m)} points (fitted by the tracker "
                     "to observe the pelvis yaw; not reported)")  # fmt: skip
    jc = {}
    for seg in model.segments:
        for n in ("RHJC", "RKJC", "RAJC"):
            if n in seg.landmarks_m:
                T = seg.T_scan_segment
                jc[n] = T[:3, :3] @ seg.landmarks_m[n] + T[:3, 3]
    lines.append(
        "  joint centres (scan frame, m): "
        + "; ".join(f"{n} ({', '.join(f'{v:.3f}' for v in x)})" for n, x in jc.items())
    )
    thigh = float(np.linalg.norm(jc["RHJC"] - jc["RKJC"])) if len(jc) == 3 else float("nan")
    shank = float(np.linalg.norm(jc["RKJC"] - jc["RAJC"])) if len(jc) == 3 else float("nan")
    lines.append(f"  thigh length {thigh:.3f} m, shank length {shank:.3f} m")
    lines.append(
        f"  scan pose: knee flexion {np.degrees(model.knee_ref_rad):.1f} deg, ankle "
        f"dorsiflexion {np.degrees(model.ankle_ref_rad):.1f} deg, hip "
        + "/".join(f"{np.degrees(v):.1f}" for v in model.q_scan[6:9])
        + " deg (flexion/adduction/internal rotation)"
    )
    knee = prov.get("functional_knee_axis")
    if isinstance(knee, dict):
        lines.append(
            f"  knee axis: functional, turned {knee.get('turned_deg', float('nan')):.2f} deg from "
            f"the epicondyles' (trial {knee.get('trial', '?')} of {knee.get('result', '?')})"
        )
    else:
        lines.append("  knee axis: the epicondyles' (RKNE-RKNM)")
    sym = symmetry_entry(prov)
    if sym is not None:
        how = "made mirror images" if sym.get("symmetrised") else "as placed"
        lines.append(
            f"  pelvis landmarks: {how}; the placed ones list the pelvis frame "
            f"{sym['list_deg']:+.1f} deg and yaw it {sym['yaw_deg']:+.1f} deg out of the "
            f"scan's midsagittal plane (fit {sym.get('plane_rms_mm', float('nan')):.2f} mm)"
        )
    for item in prov.get("inputs", []):
        lines.append(
            f"  input {item.get('role', '')}: {item.get('path')} "
            f"(sha256 {str(item.get('sha256', ''))[:12]})"
        )
    return "\n".join(lines)
