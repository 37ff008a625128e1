"""``legmocap batch init DIR``: write a study manifest for the sessions found in a folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text

__all__ = ["FoundSubject", "find_subjects", "write_manifest"]


@dataclass(frozen=True)
class FoundSubject:
    """A folder holding session files, with the scans and landmark files beside them."""

    id: str
    sessions: tuple[Path, ...]
    scans: tuple[Path, ...]
    landmarks: tuple[Path, ...]
    body_mass_kg: float | None
    trials: tuple[str, ...]


def _session_info(path: Path) -> tuple[float | None, tuple[str, ...]] | None:
    """(body mass, trial names) of a legmocap session file; None if it is not one."""
    import h5py

    from legmocap.formats.session import open_session

    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("legmocap_kind") != "session":
                return None
    except OSError:
        return None
    try:
        with open_session(path) as s:
            return s.body_mass_kg, tuple(sorted(s.trials))
    except (FormatError, OSError):
        return None, ()  # a session, but unreadable: listed, and reported when run


def find_subjects(folder: str | Path) -> list[FoundSubject]:
    """One subject per folder under ``folder`` holding session files (``*.h5``), with the
    scans (``*.ply``) and landmark files (``*.pp``, or CSV named ``*landmark*``) beside them.
    The id is the folder's path below ``folder`` ('/' written '_')."""
    folder = Path(folder)
    by_dir: dict[Path, list[tuple[Path, float | None, tuple[str, ...]]]] = {}
    for p in sorted(folder.rglob("*.h5")):
        info = _session_info(p)
        if info is not None:
            by_dir.setdefault(p.parent, []).append((p, *info))
    subjects = []
    for d, sessions in sorted(by_dir.items()):
        landmarks = sorted(d.glob("*.pp")) or sorted(
            p for p in d.glob("*.csv") if "landmark" in p.name.lower()
        )
        rel = d.relative_to(folder).as_posix()
        masses = [m for _, m, _ in sessions if m is not None]
        subjects.append(
            FoundSubject(
                id=rel.replace("/", "_") if rel != "." else folder.resolve().name,
                sessions=tuple(p for p, _, _ in sessions),
                scans=tuple(sorted(d.glob("*.ply"))),
                landmarks=tuple(landmarks),
                body_mass_kg=masses[0] if masses else None,
                trials=tuple(t for _, _, names in sessions for t in names),
            )
        )
    return subjects


def _toml_str(text: str) -> str:
    import tomli_w

    return tomli_w.dumps({"x": text}).split("=", 1)[1].strip()


def _toml_paths(paths: tuple[Path, ...], base: Path) -> str:
    return "[" + ", ".join(_toml_str(p.relative_to(base).as_posix()) for p in paths) + "]"


def write_manifest(folder: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``FOLDER/study.toml`` listing every subject found; returns its path.

    Scans, landmarks and body masses that were not found are left as commented TODO lines.
    """
    folder = Path(folder).resolve()
    if not folder.is_dir():
        raise FormatError(f"{folder}: not a folder")
    out = folder / "study.toml"
    if out.exists() and not overwrite:
        raise FormatError(f"{out}: exists already (use --force to overwrite)")
    subjects = find_subjects(folder)
    if not subjects:
        raise FormatError(f"{folder}: no legmocap session files (*.h5) found")
    lines = [
        "# legmocap study manifest (docs/cluster.md); paths are relative to this file",
        "[study]",
        f"name = {_toml_str(folder.name)}",
        "",
        "# [config]   study-level overrides, e.g. track = { filter_cutoff_hz = 2.0 }",
        "# [cluster]  resources for --cluster slurm|pbs|sge, e.g.",
        '#            jobs = 4, cores = 1, memory = "4GB", walltime = "02:00:00"',
        "",
    ]
    for s in subjects:
        lines += ["[[subjects]]", f"id = {_toml_str(s.id)}"]
        for key in ("sessions", "scans", "landmarks"):
            items: tuple[Path, ...] = getattr(s, key)
            prefix = "" if items else "# TODO: "
            lines.append(f"{prefix}{key} = {_toml_paths(items, folder)}")
        if s.body_mass_kg is not None:
            lines.append(f"body_mass_kg = {s.body_mass_kg:g}")
        else:
            lines.append("# TODO: body_mass_kg = 70.0")
        if s.trials:
            names = ", ".join(_toml_str(t) for t in s.trials)
            lines.append(f"# trials = [{names}]    (default: every trial of the sessions)")
        lines.append("")
    atomic_write_text(out, "\n".join(lines))
    return out
