"""Files for the AnyBody Modeling System (AMMR / AnyMoCap): SI units, radians, lab frame.

- :func:`write_point_file`: one ``t x y z`` text file per virtual marker or joint centre, for
  ``AnyKinEqInterPolDriver`` / ``AnyFunInterpol`` (``FileName = "..."``): tab separated,
  seconds and metres, one non-numeric header line (AnyBody skips a first line without
  numbers).
- :func:`write_anymocap_angles`: the joint-angle CSV in the layout AnyMoCap's own
  ``<trial>-euler-right_leg_tlem.txt`` uses (``Tools/AnyMocap/JointAngleOutputs.any``: comma
  separated, one header row of full object names, time first, radians), with the AMMR
  ``Interface`` degree-of-freedom names and signs (:data:`AMMR_RIGHT_LEG`).
- :func:`write_anyscript_include`: an AnyScript include that wires these files into a model.

The layouts follow the public AMMR/AnyMoCap files; they were not run in AnyBody itself.
See ``docs/anybody.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text

__all__ = [
    "AMMR_RIGHT_LEG",
    "ANYMOCAP_PREFIX",
    "ammr_right_leg_angles",
    "write_point_file",
    "read_point_file",
    "write_anymocap_angles",
    "read_anymocap_angles",
    "write_angle_table",
    "read_angle_table",
    "write_anyscript_include",
]

#: AMMR right-leg DOFs (``Body/AAUHuman/LegTLEM/Interface.any``), in AnyMoCap's file order.
AMMR_RIGHT_LEG: tuple[str, ...] = (
    "HipFlexion", "HipAbduction", "HipExternalRotation", "KneeFlexion",
    "AnklePlantarFlexion", "SubTalarEversion",
)  # fmt: skip
#: Object-name prefix of AnyMoCap's right-leg joint-angle output file.
ANYMOCAP_PREFIX = "Main.Studies.MarkerTracking.JointAngleOutputs.OutputFile_RightLeg."
_TIME_NAME = "Main.Studies.MarkerTracking.t"


def ammr_right_leg_angles(angles_rad: np.ndarray, inversion_rad: np.ndarray) -> np.ndarray:
    """The AMMR right-leg DOFs (T, 6) in radians from legmocap's angles.

    angles_rad : (T, 5) in ``ANGLES`` order (ISB / Grood-Suntay); inversion_rad : (T,) the
    ISB ankle inversion (floating-axis angle of the foot relative to the shank). Sign map
    (AMMR ``Interface.any``, right side): HipFlexion = flexion, HipAbduction = -adduction,
    HipExternalRotation = -internal rotation, KneeFlexion = flexion,
    AnklePlantarFlexion = -dorsiflexion, SubTalarEversion = -inversion (ISB axes, not AMMR's
    oblique subtalar axis: approximate).
    """
    a = np.asarray(angles_rad, float)
    inv = np.asarray(inversion_rad, float)
    return np.column_stack([a[:, 0], -a[:, 1], -a[:, 2], a[:, 3], -a[:, 4], -inv])


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(len(arrays[0]), bool)
    for a in arrays:
        ok &= np.all(np.isfinite(np.asarray(a, float).reshape(len(a), -1)), axis=1)
    return ok


def write_point_file(path: str | Path, times_s: np.ndarray, positions_m: np.ndarray) -> int:
    """``t x y z`` (seconds, metres), tab separated, one header line; NaN rows left out.

    times_s : (T,); positions_m : (T, 3). Returns the number of rows written. Atomic.
    """
    times_s = np.asarray(times_s, float)
    pos = np.asarray(positions_m, float)
    if pos.shape != (len(times_s), 3):
        raise FormatError(f"{path}: positions must be ({len(times_s)}, 3), got {pos.shape}")
    ok = _finite_rows(times_s, pos)
    lines = ["t\tx\ty\tz"]
    for t, (x, y, z) in zip(times_s[ok], pos[ok], strict=True):
        lines.append(f"{t:.6f}\t{x:.7f}\t{y:.7f}\t{z:.7f}")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return int(ok.sum())


def _read_numeric_table(path: Path, sep: str | None) -> tuple[list[str], np.ndarray]:
    try:
        lines = [s for s in path.read_text(encoding="utf-8").splitlines() if s.strip()]
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    if not lines:
        raise FormatError(f"{path}: empty file")
    head = [h.strip() for h in lines[0].split(sep)]
    try:
        rows = [[float(v) for v in s.split(sep)] for s in lines[1:]]
    except ValueError as exc:
        raise FormatError(f"{path}: bad number ({exc})") from None
    data = np.array(rows, float).reshape(len(rows), -1) if rows else np.zeros((0, len(head)))
    if data.shape[1] != len(head):
        raise FormatError(f"{path}: rows have {data.shape[1]} values, header {len(head)}")
    return head, data


def read_point_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a :func:`write_point_file` file: (times_s (T,), positions_m (T, 3))."""
    head, data = _read_numeric_table(Path(path), None)
    if len(head) != 4:
        raise FormatError(f"{path}: expected 4 columns t x y z, got {len(head)}")
    return data[:, 0], data[:, 1:4]


def write_anymocap_angles(path: str | Path, times_s: np.ndarray, ammr_rad: np.ndarray) -> int:
    """AnyMoCap's right-leg joint-angle CSV (radians), NaN rows left out. Atomic.

    ammr_rad : (T, 6) in ``AMMR_RIGHT_LEG`` order (see :func:`ammr_right_leg_angles`).
    """
    times_s = np.asarray(times_s, float)
    v = np.asarray(ammr_rad, float)
    if v.shape != (len(times_s), len(AMMR_RIGHT_LEG)):
        raise FormatError(f"{path}: angles must be ({len(times_s)}, 6), got {v.shape}")
    ok = _finite_rows(times_s, v)
    lines = [",".join([_TIME_NAME] + [ANYMOCAP_PREFIX + n for n in AMMR_RIGHT_LEG])]
    for t, row in zip(times_s[ok], v[ok], strict=True):
        lines.append(",".join(f"{x: .15e}" for x in (t, *row)))
    atomic_write_text(path, "\n".join(lines) + "\n")
    return int(ok.sum())


def write_angle_table(path: str | Path, times_s: np.ndarray, ammr_rad: np.ndarray) -> int:
    """The multi-DOF ``FileName`` table: ``t`` + the 6 AMMR DOFs (radians), tab separated,
    one header line, NaN rows left out. Atomic."""
    times_s = np.asarray(times_s, float)
    v = np.asarray(ammr_rad, float)
    if v.shape != (len(times_s), len(AMMR_RIGHT_LEG)):
        raise FormatError(f"{path}: angles must be ({len(times_s)}, 6), got {v.shape}")
    ok = _finite_rows(times_s, v)
    lines = ["\t".join(("t",) + AMMR_RIGHT_LEG)]
    for t, row in zip(times_s[ok], v[ok], strict=True):
        lines.append("\t".join([f"{t:.6f}"] + [f"{x:.9f}" for x in row]))
    atomic_write_text(path, "\n".join(lines) + "\n")
    return int(ok.sum())


def read_angle_table(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read a :func:`write_angle_table` file: (times_s, DOF name -> radians)."""
    head, data = _read_numeric_table(Path(path), None)
    return data[:, 0], {n: data[:, i] for i, n in enumerate(head) if i > 0}


def read_anymocap_angles(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read an AnyMoCap joint-angle CSV: (times_s, short DOF name -> radians).

    Short names are the last component of each column's object name (``HipFlexion``).
    """
    head, data = _read_numeric_table(Path(path), ",")
    names = [h.rsplit(".", 1)[-1] for h in head]
    return data[:, 0], {n: data[:, i] for i, n in enumerate(names) if i > 0}


def write_anyscript_include(
    path: str | Path,
    trial: str,
    point_files: dict[str, str],
    angle_file: str,
    anymocap_file: str,
    c3d_file: str,
) -> None:
    """An AnyScript include (``<trial>_drivers.any``) that wires the exported files.

    point_files : marker name -> file name (relative to the include); angle_file : the
    AnyMoCap joint-angle CSV; c3d_file : the C3D. Untested in AnyBody (no licence here).
    """
    ident = "".join(c if c.isalnum() else "_" for c in trial)
    out = [
        f"// legmocap export of trial '{trial}' for the AnyBody Modeling System.",
        "// UNTESTED in AnyBody itself. SI units, radians, lab frame Y up (gravity {0,-9.81,0}).",
        "// Recommended: drive the model by the joint-centre positions (RHJC, RKJC, RAJC) and",
        "// the segment markers, because AMMR's segment frames are not ISB frames; the joint",
        "// angles reproduce the same numbers, not the same segment poses.",
        "// #include this file inside Main (it defines the folder Main.legmocap_" + ident + ").",
        f'// AnyMoCap: Main.ModelSetup.C3DFileData.FileName = "{c3d_file}";',
        "//          PointsScaleFactor = 1/1000; LabSpecificData.Gravity = {0,-9.81,0};",
        "",
        f"AnyFolder legmocap_{ident} = {{",
        "  // One massless point per virtual marker, driven along its trajectory.",
    ]
    for name, fname in point_files.items():
        out += [
            f"  AnyFolder {name} = {{",
            "    AnySeg Point = { Mass = 0; Jii = {0, 0, 0}; };",
            "    AnyKinLinear Lin = { AnyRefFrame &ground = Main.Model.GlobalRef; "
            "AnyRefFrame &p = .Point; };",
            "    AnyKinEqInterPolDriver Driver = {",
            f'      Type = Bspline; BsplineOrder = 4; FileName = "{fname}";',
            "      AnyKinLinear &lin = .Lin; Reaction.Type = {Off, Off, Off};",
            "    };",
            "  };",
        ]
    out += [
        "",
        "  // Joint angles (AMMR Interface DOFs, radians) from the multi-DOF table, the",
        "  // tutorial's FileName mechanism. For AnyMoCap itself, point its JntDriverRightLeg",
        f"  // FileReader.FileName at {anymocap_file}.",
        "  AnyKinEqInterPolDriver JointAngleDriverRightLeg = {",
        f'    Type = Bspline; BsplineOrder = 4; FileName = "{angle_file}";',
    ]
    for dof in AMMR_RIGHT_LEG:
        out.append(f"    AnyKinMeasure& {dof} = Main.HumanModel.BodyModel.Interface.Right.{dof};")
    out += [
        "    Reaction.Type = repmat(6, Off);",
        "  };",
        "};",
        "",
    ]
    atomic_write_text(path, "\n".join(out))
