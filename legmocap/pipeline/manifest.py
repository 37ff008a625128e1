"""The study manifest (``study.toml``): subjects, their files, trials and config overrides.

::

    [study]
    name = "knee-flexion pilot"

    [config]                      # study-level overrides, one table per stage
    track = { filter_cutoff_hz = 3.0 }

    [cluster]                     # resources of one job for --cluster slurm|pbs|sge
    jobs = 4                      # (dask-jobqueue keywords), and how many jobs to start
    cores = 1
    memory = "8GB"
    walltime = "02:00:00"
    queue = "normal"

    [[subjects]]
    id = "S01"
    sessions = ["S01/session.h5"] # or session = "..."; relative paths resolve against the manifest
    scans = ["S01/scan.ply"]
    landmarks = ["S01/scan.pp"]
    body_mass_kg = 72.0
    trials = ["flex90", "kick"]   # optional: every trial of the sessions
    config = { preprocess = { voxel_size_m = 0.003 } }    # subject-level overrides

    [subjects.trial_config.kick]  # trial-level overrides (later wins: study < subject < trial)
    track = { max_iterations = 40 }

    [subjects.references]         # optional reference kinematics per trial, for compare
    flex90 = "S01/flex90_reference.mot"

    [compare]                     # options of the comparison (study level; a subject may
    cycle = "knee10"              # have its own compare = {...}): cycle, align, offset_s,
    align = "timestamps"          # rate_hz, as in ``legmocap compare``
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from legmocap.config import Config, config_from_dict, config_to_dict
from legmocap.errors import ConfigError, FormatError, LegmocapError

__all__ = ["TrialSpec", "SubjectSpec", "Study", "read_manifest", "merge_tables"]


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a study: where its frames are and the configuration it runs with."""

    subject_id: str
    name: str
    session: Path
    config: Config
    reference: Path | None = None
    error: str = ""  # set when the trial cannot run at all (e.g. its session is unreadable)
    compare_options: tuple[tuple[str, Any], ...] = ()  # (name, value) pairs for compare

    @property
    def key(self) -> str:
        """``subject/trial``, unique in a study."""
        return f"{self.subject_id}/{self.name}"


@dataclass(frozen=True)
class SubjectSpec:
    """A subject: sessions, scans and landmarks, body mass, model config, trials."""

    id: str
    sessions: tuple[Path, ...]
    scans: tuple[Path, ...]
    landmarks: tuple[Path, ...]
    body_mass_kg: float | None
    config: Config
    trials: tuple[TrialSpec, ...]


@dataclass(frozen=True)
class Study:
    """A parsed and validated manifest."""

    name: str
    path: Path
    subjects: tuple[SubjectSpec, ...]
    cluster: dict[str, Any] = field(default_factory=dict)

    @property
    def trials(self) -> tuple[TrialSpec, ...]:
        """Every trial of every subject."""
        return tuple(t for s in self.subjects for t in s.trials)


def merge_tables(*tables: dict[str, Any]) -> dict[str, Any]:
    """Merge config tables stage by stage; later tables win key by key."""
    out: dict[str, dict[str, Any]] = {}
    for table in tables:
        for stage, values in (table or {}).items():
            if not isinstance(values, dict):
                raise ConfigError(f"config [{stage}] must be a table")
            out.setdefault(stage, {}).update(values)
    return out


def _paths(entry: dict, key: str, base: Path, where: str, required: bool) -> tuple[Path, ...]:
    value = entry.get(key, entry.get(key.rstrip("s")))
    if value is None:
        if required:
            raise FormatError(f"{where}: missing {key!r}")
        return ()
    values = [value] if isinstance(value, str) else value
    if not isinstance(values, list) or not all(isinstance(v, str) for v in values):
        raise FormatError(f"{where}: {key!r} must be a path or a list of paths")
    out = tuple((base / v).resolve() for v in values)
    for p in out:
        if not p.exists():
            raise FormatError(f"{where}: {key} file not found: {p}")
    return out


#: options of ``[compare]`` -> their types (those of legmocap.pipeline.compare.compare_result)
COMPARE_OPTIONS: dict[str, type | tuple[type, ...]] = {
    "cycle": str,
    "align": str,
    "offset_s": (int, float),
    "rate_hz": (int, float),
}


def _compare_options(table: Any, where: str) -> tuple[tuple[str, Any], ...]:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: compare must be a table")
    for key, value in table.items():
        if key not in COMPARE_OPTIONS:
            raise ConfigError(
                f"{where}: [compare] unknown key {key!r} (known: {', '.join(COMPARE_OPTIONS)})"
            )
        if isinstance(value, bool) or not isinstance(value, COMPARE_OPTIONS[key]):
            raise ConfigError(f"{where}: [compare] {key} has the wrong type: {value!r}")
    if "align" in table and table["align"] not in ("timestamps", "xcorr"):
        raise ConfigError(f"{where}: [compare] align must be timestamps or xcorr")
    if "cycle" in table:
        from legmocap.analysis.compare import parse_cycle

        try:
            parse_cycle(table["cycle"])
        except LegmocapError as exc:
            raise ConfigError(f"{where}: [compare] {exc}") from None
    return tuple(sorted((k, float(v) if k != "cycle" and k != "align" else v)
                        for k, v in table.items()))  # fmt: skip


def _session_trials(session: Path) -> list[str]:
    from legmocap.formats.session import open_session

    with open_session(session) as s:
        return sorted(s.trials)


def read_manifest(
    path: str | Path, *, check_trials: bool = True, base_config: Config | None = None
) -> Study:
    """Read and validate ``study.toml``; relative paths resolve against its folder.

    Every config override is validated against the stage configs (the key is named on error);
    trials not listed are taken from the sessions; listed trials must exist in a session
    (``check_trials=False`` skips opening the sessions). ``base_config`` is the configuration the
    overrides apply to (default: the defaults; the CLI passes its ``--config`` file).
    A session that cannot be read does not fail the manifest: its trials are reported
    failed at run time (one entry named after the file when its trials are not listed).
    """
    path = Path(path).resolve()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(f"{path}: manifest not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"{path}: not valid TOML ({exc})") from None
    base = path.parent
    known = {"study", "config", "cluster", "compare", "subjects"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise FormatError(f"{path}: unknown table [{unknown[0]}] (known: {', '.join(known)})")
    study_table = data.get("config", {})
    try:
        config_from_dict(study_table, base_config)
    except ConfigError as exc:
        raise ConfigError(f"{path}: study config: {exc}") from None
    subjects_data = data.get("subjects")
    if not subjects_data:
        raise FormatError(f"{path}: no [[subjects]]")
    subjects = []
    seen: set[str] = set()
    for k, entry in enumerate(subjects_data):
        sid = entry.get("id")
        where = f"{path}: subject {sid or k + 1}"
        if not isinstance(sid, str) or not sid or "/" in sid:
            raise FormatError(f"{where}: 'id' must be a non-empty name without '/'")
        if sid in seen:
            raise FormatError(f"{where}: duplicate subject id")
        seen.add(sid)
        allowed = {
            "id",
            "session",
            "sessions",
            "scan",
            "scans",
            "landmarks",
            "body_mass_kg",
            "trials",
            "config",
            "trial_config",
            "references",
            "compare",
        }
        bad = sorted(set(entry) - allowed)
        if bad:
            raise FormatError(f"{where}: unknown key {bad[0]!r}")
        sessions = _paths(entry, "sessions", base, where, required=True)
        scans = _paths(entry, "scans", base, where, required=True)
        landmarks = _paths(entry, "landmarks", base, where, required=True)
        mass = entry.get("body_mass_kg")
        if mass is not None and (not isinstance(mass, int | float) or not 0 < mass < 500):
            raise FormatError(f"{where}: body_mass_kg must be a positive number, got {mass!r}")
        subject_table = merge_tables(study_table, entry.get("config", {}))
        try:
            subject_config = config_from_dict(subject_table, base_config)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        trial_config = entry.get("trial_config", {})
        references = entry.get("references", {})
        compare_options = _compare_options(
            {**data.get("compare", {}), **entry.get("compare", {})}, where
        )
        wanted = entry.get("trials")
        by_session: dict[str, Path] = {}
        unreadable: dict[str, str] = {}  # session -> error, when its trials cannot be listed
        if check_trials:
            for session in sessions:
                try:
                    names = _session_trials(session)
                except (FormatError, OSError) as exc:
                    # a corrupted session is reported as a failed trial, not a failed study
                    unreadable[str(session)] = str(exc).splitlines()[0] or type(exc).__name__
                    names = []
                for name in names:
                    by_session.setdefault(name, session)
        if wanted is None:
            names = sorted(by_session)
        else:
            if not isinstance(wanted, list) or not all(isinstance(t, str) for t in wanted):
                raise FormatError(f"{where}: 'trials' must be a list of names")
            names = list(wanted)
        trials = []
        for name in names:
            if name in by_session or not check_trials:
                session = by_session.get(name, sessions[0])
            elif unreadable:  # maybe in the unreadable session: fails there, at run time
                session = Path(next(iter(unreadable)))
            else:
                raise FormatError(
                    f"{where}: no trial {name!r} in its sessions "
                    f"(trials: {', '.join(sorted(by_session)) or 'none'})"
                )
            table = merge_tables(subject_table, trial_config.get(name, {}))
            try:
                cfg = config_from_dict(table, base_config)
            except ConfigError as exc:
                raise ConfigError(f"{where}: trial {name}: {exc}") from None
            ref = references.get(name)
            ref_path = (base / ref).resolve() if ref else None
            if ref_path is not None and not ref_path.exists():
                raise FormatError(f"{where}: reference of trial {name} not found: {ref_path}")
            trials.append(TrialSpec(sid, name, session, cfg, ref_path, "", compare_options))
        if wanted is None:
            # trials of an unreadable session are unknown: one failed entry per session
            for session_name, error in unreadable.items():
                session = Path(session_name)
                trials.append(TrialSpec(sid, session.name, session, subject_config, error=error))
        unknown_cfg = sorted(set(trial_config) - set(names))
        if unknown_cfg:
            raise FormatError(f"{where}: trial_config for unknown trial {unknown_cfg[0]!r}")
        subjects.append(
            SubjectSpec(
                sid,
                sessions,
                scans,
                landmarks,
                float(mass) if mass is not None else None,
                subject_config,
                tuple(trials),
            )
        )
    study = data.get("study", {})
    return Study(
        name=str(study.get("name", path.stem)),
        path=path,
        subjects=tuple(subjects),
        cluster=dict(data.get("cluster", {})),
    )


def config_table(config: Config, stages: tuple[str, ...]) -> dict[str, Any]:
    """The given stages of a config as plain tables (for provenance hashes)."""
    d = config_to_dict(config)
    return {k: d[k] for k in stages}
