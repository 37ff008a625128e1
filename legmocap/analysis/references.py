"""Reference kinematics from other systems, as the five angles of ``conventions.md``.

Readers by file type (the file readers themselves live in :mod:`legmocap.formats`):

- OpenSim ``.mot`` / ``.sto`` coordinates. Names and signs of gait2392 / gait2354, Rajagopal
  (and its Lai variants) and legmocap's own ISB-framed model are built in
  (``docs/research``, sign map): hip flexion = ``hip_flexion_r``, adduction =
  ``hip_adduction_r``, internal rotation = ``hip_rotation_r``, dorsiflexion =
  ``ankle_angle_r`` for all; knee flexion = ``-knee_angle_r`` in gait2392 and
  ``+knee_angle_r`` in Rajagopal and legmocap's model. The model is recognised from the
  columns (``knee_angle_r_beta``: Rajagopal; ``knee_adduction_r``: legmocap's model) or,
  failing that, from the sign of the largest knee value (flexion dominates a movement).
- AnyBody AnyMoCap joint-angle CSV (``*-euler-right_leg_tlem.txt``, radians): hip flexion =
  ``HipFlexion``, adduction = ``-HipAbduction``, internal rotation =
  ``-HipExternalRotation``, knee flexion = ``KneeFlexion``, dorsiflexion =
  ``-AnklePlantarFlexion``.
- legmocap's own angle CSV (``time_s,hip_flexion,...``, degrees).
- Marker data, TRC or C3D: when the markers carry the landmark names (after renaming by a
  mapping file), the five angles are computed with the landmark-based segment frames of
  :mod:`legmocap.kinematics.angles` (RHJC, RKJC, RAJC are used when present, otherwise
  derived: Harrington et al. 2007 and epicondyle / malleolus midpoints).

A mapping file renames a lab's names (TOML or CSV)::

    [markers]                 # legmocap name = the lab's marker name
    RKNM = "R_MedKnee"
    [angles]                  # legmocap angle = "[-]column" of the reference file
    knee_flexion = "-knee_angle_r"
    [opensim]
    model = "gait2392"        # or "rajagopal" / "legmocap": skip the model detection

or CSV with a header ``legmocap,reference`` (either column order); rows whose legmocap name
is an angle map angles (a leading ``-`` on the reference name flips the sign), the others
rename markers.
"""

from __future__ import annotations

import csv
import logging
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legmocap.errors import AnalysisError, FormatError
from legmocap.kinematics.angles import angles_from_landmarks
from legmocap.kinematics.landmarks import ANGLES, JOINT_CENTRES, LANDMARKS

__all__ = [
    "OPENSIM_MODELS",
    "ANYBODY_ANGLES",
    "ReferenceMapping",
    "ReferenceKinematics",
    "read_mapping",
    "read_reference",
    "angles_from_markers",
    "angles_from_opensim",
    "detect_opensim_model",
]

log = logging.getLogger(__name__)

#: OpenSim model -> legmocap angle -> (coordinate name, sign).
OPENSIM_MODELS: dict[str, dict[str, tuple[str, float]]] = {
    "gait2392": {
        "hip_flexion": ("hip_flexion_r", 1.0),
        "hip_adduction": ("hip_adduction_r", 1.0),
        "hip_internal_rotation": ("hip_rotation_r", 1.0),
        "knee_flexion": ("knee_angle_r", -1.0),
        "ankle_dorsiflexion": ("ankle_angle_r", 1.0),
    },
    "rajagopal": {
        "hip_flexion": ("hip_flexion_r", 1.0),
        "hip_adduction": ("hip_adduction_r", 1.0),
        "hip_internal_rotation": ("hip_rotation_r", 1.0),
        "knee_flexion": ("knee_angle_r", 1.0),
        "ankle_dorsiflexion": ("ankle_angle_r", 1.0),
    },
}
#: legmocap's own .osim (ISB frames; the coordinates are the Cardan angles) maps as Rajagopal.
OPENSIM_MODELS["legmocap"] = dict(OPENSIM_MODELS["rajagopal"])
#: aliases accepted in a mapping file
_MODEL_ALIASES = {
    "gait2392": "gait2392", "gait2354": "gait2392", "gait": "gait2392",
    "rajagopal": "rajagopal", "rajagopal2016": "rajagopal", "lai": "rajagopal",
    "laiuhlrich2022": "rajagopal", "legmocap": "legmocap", "isb": "legmocap",
}  # fmt: skip

#: AnyMoCap right-leg DOF -> (legmocap angle, sign); values in radians.
ANYBODY_ANGLES: dict[str, tuple[str, float]] = {
    "HipFlexion": ("hip_flexion", 1.0),
    "HipAbduction": ("hip_adduction", -1.0),
    "HipExternalRotation": ("hip_internal_rotation", -1.0),
    "KneeFlexion": ("knee_flexion", 1.0),
    "AnklePlantarFlexion": ("ankle_dorsiflexion", -1.0),
}


@dataclass(frozen=True)
class ReferenceMapping:
    """Renaming of a lab's names to legmocap's.

    markers : lab marker name -> legmocap landmark / joint-centre name;
    angles : legmocap angle -> (reference column, sign);
    opensim_model : "gait2392" | "rajagopal" | "legmocap" | None (detect);
    source : the mapping file, if any.
    """

    markers: dict[str, str] = field(default_factory=dict)
    angles: dict[str, tuple[str, float]] = field(default_factory=dict)
    opensim_model: str | None = None
    source: Path | None = None


@dataclass(frozen=True)
class ReferenceKinematics:
    """Reference joint angles in legmocap's definitions.

    times_s : (T,) the reference's clock; angles_deg : angle name -> (T,) degrees (a subset
    of ``ANGLES``, NaN where the reference has no value); source : the file; kind : what it
    was read as (e.g. ``"opensim:gait2392"``, ``"anybody"``, ``"angles-csv"``,
    ``"markers:trc"``, ``"markers:c3d"``); description : a one-line human summary.
    """

    times_s: np.ndarray
    angles_deg: dict[str, np.ndarray]
    source: Path
    kind: str
    description: str


# ----------------------------------------------------------------------------- mapping
def _vocabulary() -> set[str]:
    from legmocap.kinematics.landmarks import OPTIONAL_LANDMARKS

    return set(LANDMARKS) | set(JOINT_CENTRES) | set(OPTIONAL_LANDMARKS)


def _signed(text: str) -> tuple[str, float]:
    text = str(text).strip()
    if text.startswith("-"):
        return text[1:].strip(), -1.0
    if text.startswith("+"):
        return text[1:].strip(), 1.0
    return text, 1.0


def _mapping_from_pairs(
    path: Path, pairs: list[tuple[str, str]], model: str | None
) -> ReferenceMapping:
    vocab = _vocabulary()
    markers: dict[str, str] = {}
    angles: dict[str, tuple[str, float]] = {}
    for ours, theirs in pairs:
        ours = ours.strip()
        if ours in ANGLES:
            col, sign = _signed(theirs)
            if not col:
                raise FormatError(f"{path}: empty reference column for {ours}")
            angles[ours] = (col, sign)
        elif ours in vocab:
            theirs = str(theirs).strip()
            if not theirs:
                raise FormatError(f"{path}: empty lab marker name for {ours}")
            markers[theirs] = ours
        else:
            raise FormatError(
                f"{path}: {ours!r} is neither a legmocap landmark nor an angle "
                f"(landmarks: {', '.join(sorted(vocab))}; angles: {', '.join(ANGLES)})"
            )
    if model is not None:
        key = str(model).strip().lower()
        if key not in _MODEL_ALIASES:
            raise FormatError(
                f"{path}: unknown OpenSim model {model!r} (known: gait2392, rajagopal, legmocap)"
            )
        model = _MODEL_ALIASES[key]
    return ReferenceMapping(markers=markers, angles=angles, opensim_model=model, source=path)


def read_mapping(path: str | Path) -> ReferenceMapping:
    """Read a mapping file (``.toml`` or ``.csv``, see the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FormatError(f"{path}: cannot read mapping file ({exc.strerror})") from None
    if path.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise FormatError(f"{path}: not valid TOML ({exc})") from None
        unknown = sorted(set(data) - {"markers", "angles", "opensim"})
        if unknown:
            raise FormatError(
                f"{path}: unknown table [{unknown[0]}] (known: markers, angles, opensim)"
            )
        pairs: list[tuple[str, str]] = []
        for table in ("markers", "angles"):
            section = data.get(table, {})
            if not isinstance(section, dict):
                raise FormatError(f"{path}: [{table}] must be a table")
            for k, v in section.items():
                if not isinstance(v, str):
                    raise FormatError(f"{path}: [{table}] {k} must be a string, got {v!r}")
                if table == "angles" and k not in ANGLES:
                    raise FormatError(
                        f"{path}: [angles] {k!r} is not an angle (known: {', '.join(ANGLES)})"
                    )
                if table == "markers" and k in ANGLES:
                    raise FormatError(f"{path}: [markers] {k!r} is an angle, put it in [angles]")
                pairs.append((k, v))
        model = data.get("opensim", {}).get("model")
        return _mapping_from_pairs(path, pairs, model)
    if path.suffix.lower() == ".csv":
        rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
        if not rows:
            raise FormatError(f"{path}: empty mapping file")
        head = [c.strip().lower() for c in rows[0]]
        if "legmocap" not in head or len(head) < 2:
            raise FormatError(
                f"{path}: the header must name the columns 'legmocap' and 'reference'"
            )
        i_ours = head.index("legmocap")
        i_theirs = head.index("reference") if "reference" in head else 1 - i_ours
        pairs = []
        for k, r in enumerate(rows[1:], start=2):
            if len(r) <= max(i_ours, i_theirs):
                raise FormatError(f"{path}: line {k} needs two names")
            pairs.append((r[i_ours], r[i_theirs]))
        return _mapping_from_pairs(path, pairs, None)
    raise FormatError(f"{path}: a mapping file must be .toml or .csv")


# ----------------------------------------------------------------------------- OpenSim
def _coordinate_name(label: str) -> str | None:
    """``hip_flexion_r`` or a state path ``/jointset/hip_r/hip_flexion_r/value`` -> name."""
    if "/" not in label:
        return label
    parts = [p for p in label.split("/") if p]
    if parts and parts[-1] == "value" and len(parts) >= 2:
        return parts[-2]
    return None  # speeds, activations ...


def detect_opensim_model(columns: Mapping[str, np.ndarray], header_name: str = "") -> str:
    """gait2392, rajagopal or legmocap, from the columns (see the module docstring).

    header_name : the file's first header line; legmocap's exports name their coordinates
    there ("(legmocap, gait2392 coordinates)" or "(legmocap, model.osim coordinates)").
    """
    name = header_name.lower()
    if "legmocap" in name and "gait2392" in name:
        return "gait2392"
    if "legmocap" in name and "model.osim" in name:
        return "legmocap"
    if "knee_angle_r_beta" in columns:
        return "rajagopal"
    if "knee_adduction_r" in columns or "knee_rotation_r" in columns:
        return "legmocap"
    knee = np.asarray(columns.get("knee_angle_r", []), float)
    knee = knee[np.isfinite(knee)]
    if knee.size and knee[np.argmax(np.abs(knee))] < 0:
        return "gait2392"
    return "rajagopal"


def angles_from_opensim(
    columns: Mapping[str, np.ndarray],
    mapping: ReferenceMapping | None = None,
    *,
    source: str = "",
    header_name: str = "",
) -> tuple[dict[str, np.ndarray], str]:
    """legmocap angles (degrees) from OpenSim coordinates (degrees), and the model used."""
    mapping = mapping or ReferenceMapping()
    model = mapping.opensim_model or detect_opensim_model(columns, header_name)
    table = {**OPENSIM_MODELS[model], **mapping.angles}
    out = {}
    for angle, (col, sign) in table.items():
        if col in columns:
            out[angle] = sign * np.asarray(columns[col], float)
    if not out:
        wanted = ", ".join(sorted({c for c, _ in table.values()}))
        have = ", ".join(list(columns)[:12]) + (" ..." if len(columns) > 12 else "")
        raise AnalysisError(
            f"{source}: no right-leg coordinate found (looked for {wanted}; the file has "
            f"{have}); give a --mapping file with an [angles] table"
        )
    return out, model


def _read_opensim(path: Path, mapping: ReferenceMapping) -> ReferenceKinematics:
    from legmocap.formats.mot import read_storage

    st = read_storage(path)
    cols: dict[str, np.ndarray] = {}
    for label in st.labels:
        name = _coordinate_name(label)
        if name is not None and name not in cols:
            cols[name] = st.degrees(label)
    angles, model = angles_from_opensim(cols, mapping, source=str(path), header_name=st.name)
    knee = OPENSIM_MODELS[model]["knee_flexion"]
    knee_txt = f"knee flexion = {'-' if knee[1] < 0 else ''}{knee[0]}"
    if "knee_flexion" in mapping.angles:
        col, sign = mapping.angles["knee_flexion"]
        knee_txt = f"knee flexion = {'-' if sign < 0 else ''}{col}"
    return ReferenceKinematics(
        times_s=st.times_s,
        angles_deg=angles,
        source=path,
        kind=f"opensim:{model}",
        description=f"{path.name}: OpenSim {model} coordinates ({knee_txt})",
    )


# ----------------------------------------------------------------------------- AnyBody
def _anybody_dof(label: str) -> str:
    return label.strip().rsplit(".", 1)[-1]


def angles_from_anybody(
    columns: Mapping[str, np.ndarray], mapping: ReferenceMapping | None = None, *, source: str = ""
) -> dict[str, np.ndarray]:
    """legmocap angles (degrees) from AnyMoCap right-leg DOFs (radians), by DOF name."""
    mapping = mapping or ReferenceMapping()
    by_dof = {_anybody_dof(k): np.asarray(v, float) for k, v in columns.items()}
    out = {}
    for dof, (angle, sign) in ANYBODY_ANGLES.items():
        if dof in by_dof:
            out[angle] = sign * np.degrees(by_dof[dof])
    for angle, (col, sign) in mapping.angles.items():
        key = col if col in columns else _anybody_dof(col)
        src = columns.get(key, by_dof.get(key))
        if src is not None:
            out[angle] = sign * np.degrees(np.asarray(src, float))
    if not out:
        raise AnalysisError(
            f"{source}: no AnyMoCap right-leg DOF found (looked for {', '.join(ANYBODY_ANGLES)})"
        )
    return out


def _read_anybody(path: Path, mapping: ReferenceMapping) -> ReferenceKinematics:
    from legmocap.formats import anybody

    times, columns = anybody.read_anymocap_angles(path)
    angles = angles_from_anybody(columns, mapping, source=str(path))
    return ReferenceKinematics(
        times_s=np.asarray(times, float),
        angles_deg=angles,
        source=path,
        kind="anybody",
        description=f"{path.name}: AnyBody AnyMoCap joint angles (AMMR signs mapped to ISB)",
    )


def _looks_like_anymocap(path: Path) -> bool:
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            head = fh.readline()
    except OSError:
        return False
    return any(f".{dof}" in head or head.startswith(dof) for dof in ANYBODY_ANGLES) or (
        "HipFlexion" in head
    )


# ----------------------------------------------------------------------------- angle CSV
def _read_angles_csv(path: Path, mapping: ReferenceMapping) -> ReferenceKinematics:
    from legmocap.formats.angles_csv import read_angles_csv

    times, cols = read_angles_csv(path)
    angles = {k: v for k, v in cols.items() if k in ANGLES}
    for angle, (col, sign) in mapping.angles.items():
        if col in cols:
            angles[angle] = sign * cols[col]
    if not angles:
        raise AnalysisError(
            f"{path}: no angle column (looked for {', '.join(ANGLES)}; the file has "
            f"{', '.join(cols) or 'none'})"
        )
    return ReferenceKinematics(
        times_s=times,
        angles_deg=angles,
        source=path,
        kind="angles-csv",
        description=f"{path.name}: legmocap angle CSV",
    )


# ----------------------------------------------------------------------------- markers
def angles_from_markers(
    names: tuple[str, ...] | list[str],
    positions_m: np.ndarray,
    mapping: ReferenceMapping | None = None,
    *,
    source: str = "",
) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    """The five angles (degrees) from marker trajectories that carry the landmark names.

    names : M marker names (renamed by ``mapping.markers`` first); positions_m : (T, M, 3)
    in any common frame (NaN where missing). RHJC, RKJC, RAJC are used when present.
    Returns (angle name -> (T,) degrees, the joint centres that were given).
    """
    mapping = mapping or ReferenceMapping()
    pos = np.asarray(positions_m, float)
    renamed = [mapping.markers.get(n, n) for n in names]
    index = {}
    for k, n in enumerate(renamed):
        index.setdefault(n, k)
    missing = [n for n in LANDMARKS if n not in index]
    if missing:
        have = ", ".join(names[:15]) + (" ..." if len(names) > 15 else "")
        raise AnalysisError(
            f"{source}: markers {', '.join(missing)} not found (the file has {have}); "
            "give a --mapping file that renames the lab's markers to the landmark names"
        )
    m = {n: pos[:, index[n]] for n in LANDMARKS}
    given = tuple(n for n in JOINT_CENTRES if n in index)
    m.update({n: pos[:, index[n]] for n in given})
    with np.errstate(invalid="ignore", divide="ignore"):
        rad = angles_from_landmarks(m, use_given_centres=True)
    deg = np.degrees(rad)
    return {name: deg[:, i] for i, name in enumerate(ANGLES)}, given


def _markers_reference(
    path: Path,
    kind: str,
    times: np.ndarray,
    names: tuple[str, ...],
    positions_m: np.ndarray,
    mapping: ReferenceMapping,
) -> ReferenceKinematics:
    angles, given = angles_from_markers(names, positions_m, mapping, source=str(path))
    centres = (
        f"joint centres {', '.join(given)} from the file" if given else "joint centres derived"
    )
    return ReferenceKinematics(
        times_s=np.asarray(times, float),
        angles_deg=angles,
        source=path,
        kind=f"markers:{kind}",
        description=f"{path.name}: {kind.upper()} markers, angles from landmark frames ({centres})",
    )


def _read_trc(path: Path, mapping: ReferenceMapping) -> ReferenceKinematics:
    from legmocap.formats.trc import read_trc

    d = read_trc(path)
    return _markers_reference(path, "trc", d.times_s, d.marker_names, d.positions_m, mapping)


def _read_c3d(path: Path, mapping: ReferenceMapping) -> ReferenceKinematics:
    from legmocap.formats.c3d import read_c3d

    d = read_c3d(path)
    return _markers_reference(path, "c3d", d.times_s, d.marker_names, d.positions_m, mapping)


# ----------------------------------------------------------------------------- truth
def _read_truth_npz(path: Path, mapping: ReferenceMapping) -> ReferenceKinematics:
    """Ground truth of a simulated trial (``legmocap.formats.sim_truth``, or the shared
    sample's ``truth/sample.npz``): ``times`` (T,) s, ``angles`` (T, 5) deg, ``angle_names``."""
    try:
        with np.load(path, allow_pickle=False) as d:
            missing = [k for k in ("times", "angles", "angle_names") if k not in d.files]
            if missing:
                raise AnalysisError(
                    f"{path}: not a legmocap truth file (no {', '.join(missing)}; "
                    f"it has {', '.join(d.files)})"
                )
            times = np.asarray(d["times"], float)
            values = np.asarray(d["angles"], float)
            names = [str(x) for x in d["angle_names"]]
    except (OSError, ValueError) as exc:
        raise FormatError(f"{path}: cannot read .npz ({exc})") from None
    if values.shape != (len(times), len(names)):
        raise FormatError(f"{path}: angles {values.shape} do not match {len(times)} times")
    cols = {n: values[:, i] for i, n in enumerate(names)}
    angles = {n: v for n, v in cols.items() if n in ANGLES}
    for angle, (col, sign) in mapping.angles.items():
        if col in cols:
            angles[angle] = sign * cols[col]
    if not angles:
        raise AnalysisError(f"{path}: no angle of {', '.join(ANGLES)} in {', '.join(names)}")
    return ReferenceKinematics(
        times_s=times,
        angles_deg=angles,
        source=path,
        kind="truth",
        description=f"{path.name}: simulation ground truth (angles from the true landmarks)",
    )


# ----------------------------------------------------------------------------- entry
def read_reference(
    path: str | Path, mapping: ReferenceMapping | str | Path | None = None
) -> ReferenceKinematics:
    """Read reference kinematics as legmocap angles in degrees.

    path : ``.mot``/``.sto`` (OpenSim), ``.csv`` (legmocap angles, or AnyMoCap when its
    header names AnyBody DOFs), ``.txt`` (AnyMoCap), ``.trc`` or ``.c3d`` (markers),
    ``.npz`` (a simulation's ground truth).
    mapping : a :class:`ReferenceMapping` or a mapping file path.
    """
    path = Path(path)
    if mapping is None:
        mapping = ReferenceMapping()
    elif not isinstance(mapping, ReferenceMapping):
        mapping = read_mapping(mapping)
    if not path.is_file():
        raise FormatError(f"{path}: reference file not found")
    suffix = path.suffix.lower()
    if suffix in (".mot", ".sto"):
        ref = _read_opensim(path, mapping)
    elif suffix == ".trc":
        ref = _read_trc(path, mapping)
    elif suffix == ".c3d":
        ref = _read_c3d(path, mapping)
    elif suffix == ".npz":
        ref = _read_truth_npz(path, mapping)
    elif suffix in (".csv", ".txt") and _looks_like_anymocap(path):
        ref = _read_anybody(path, mapping)
    elif suffix == ".csv":
        ref = _read_angles_csv(path, mapping)
    else:
        raise FormatError(
            f"{path}: unknown reference type {suffix or '(none)'} "
            "(use .mot, .sto, .trc, .c3d, an AnyMoCap .txt/.csv, a legmocap angle .csv or "
            "a simulation truth .npz)"
        )
    t = ref.times_s
    if t.size < 2 or not np.all(np.isfinite(t)):
        raise AnalysisError(f"{path}: the reference needs at least 2 samples with finite times")
    for name, v in ref.angles_deg.items():
        if not np.isfinite(v).any():
            log.warning("%s: %s has no finite value", path, name)
    log.info("%s", ref.description)
    return ref
