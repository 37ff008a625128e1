"""``legmocap batch init DIR``: write a study manifest for the sessions found in a folder."""

from __future__ import annotations

from pathlib import Path

from legmocap.errors import FormatError
from legmocap.formats.atomic import atomic_write_text

__all__ = ["find_subjects", "write_manifest"]


def _is_session(path: Path) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("legmocap_kind") == "session"
    except OSError:
        return False


def find_subjects(folder: Path) -> list[dict]:
    """One entry per folder holding session files, with the scans and landmarks beside them."""
    subjects = []
    by_dir: dict[Path, list[Path]] = {}
    for p in sorted(folder.rglob("*.h5")):
        if _is_session(p):
            by_dir.setdefault(p.parent, []).append(p)
    for d, sessions in sorted(by_dir.items()):
        scans = sorted(d.glob("*.ply"))
        landmarks = sorted(d.glob("*.pp")) or sorted(
            p for p in d.glob("*.csv") if "landmark" in p.name.lower()
        )
        sid = d.name if d != folder else folder.name
        subjects.append({"id": sid, "sessions": sessions, "scans": scans, "landmarks": landmarks})
    return subjects


def _q(path: Path, base: Path) -> str:
    return '"' + path.relative_to(base).as_posix().replace('"', '\\"') + '"'


def write_manifest(folder: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``FOLDER/study.toml`` listing every subject found; returns its path."""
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
        f'[study]\nname = "{folder.name}"\n',
        "# [config] study-level overrides, e.g. track = { filter_cutoff_hz = 2.0 }",
        "# [cluster] resources for --cluster slurm|pbs|sge, e.g. cores = 2, "
        'memory = "8GB", walltime = "02:00:00", jobs = 4\n',
    ]
    for s in subjects:
        lines.append("[[subjects]]")
        lines.append(f'id = "{s["id"]}"')
        for key in ("sessions", "scans", "landmarks"):
            items = ", ".join(_q(p, folder) for p in s[key])
            prefix = "" if s[key] else "# TODO: add "
            lines.append(f"{prefix}{key} = [{items}]")
        lines.append("# body_mass_kg = 70.0")
        lines.append("")
    atomic_write_text(out, "\n".join(lines))
    return out
