"""Run a study (``study.toml``) as a Dask task graph: resumable, one failure never sinks it.

Per subject one task builds the model; per trial one task tracks, exports and (with a
reference) compares, depending on its subject's model. Tasks take paths, never arrays:
workers read frames from the HDF5 files themselves and write their own outputs, atomically,
each with a provenance record (input hashes, config hash, legmocap version). A rerun skips
every unit whose provenance still matches and redoes what changed or failed. A trial that
fails is recorded with its error; a worker that dies mid-task has its task retried elsewhere
(the scheduler's ``allowed_failures``).

Output layout::

    OUTDIR/<subject>/model.h5, model.provenance.json
    OUTDIR/<subject>/<trial>/result.h5, export/, compare/, provenance.json
    OUTDIR/summary.csv
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from legmocap import __version__
from legmocap.config import config_hash
from legmocap.errors import LegmocapError
from legmocap.formats.atomic import atomic_write_text
from legmocap.pipeline.manifest import Study, SubjectSpec, TrialSpec

log = logging.getLogger(__name__)

__all__ = ["TrialOutcome", "run_study", "write_summary", "summary_table", "file_sha256"]

SUMMARY_FIELDS = ("trial", "status", "frames", "frames_tracked", "fit_rmse_mm", "seconds", "error")


@dataclass(frozen=True)
class TrialOutcome:
    """What happened to one trial: ``done``, ``skipped`` (up to date) or ``failed``."""

    trial: str
    status: str
    frames: int = 0
    frames_tracked: int = 0
    fit_rmse_mm: float = float("nan")
    seconds: float = 0.0
    error: str = ""


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _model_provenance(subject: SubjectSpec) -> dict[str, Any]:
    return {
        "legmocap_version": __version__,
        "scans": [file_sha256(p) for p in subject.scans],
        "landmarks": [file_sha256(p) for p in subject.landmarks],
        "config": config_hash(subject.config, ("model",)),
    }


def build_subject_model(subject: SubjectSpec, out_dir: str | Path) -> str:
    """Task: the subject's model file (skipped when its provenance matches). Returns its path."""
    from legmocap.pipeline.model_build import build_model_file

    folder = Path(out_dir) / subject.id
    folder.mkdir(parents=True, exist_ok=True)
    model_path = folder / "model.h5"
    prov_path = folder / "model.provenance.json"
    prov = _model_provenance(subject)
    if model_path.exists() and _read_json(prov_path) == prov:
        return str(model_path)
    build_model_file(list(subject.scans), list(subject.landmarks), model_path, subject.config)
    atomic_write_text(prov_path, json.dumps(prov, indent=1, sort_keys=True))
    return str(model_path)


def _trial_provenance(
    trial: TrialSpec, model_path: Path, body_mass_kg: float | None
) -> dict[str, Any]:
    return {
        "legmocap_version": __version__,
        "session": file_sha256(trial.session),
        "model": file_sha256(model_path),
        "reference": file_sha256(trial.reference) if trial.reference else None,
        "config": config_hash(trial.config, ("preprocess", "track", "export")),
        "body_mass_kg": body_mass_kg,
    }


def _summarise_result(result_path: Path, trial: str) -> tuple[int, int, float]:
    import numpy as np

    from legmocap.formats.result_file import read_result

    res = read_result(result_path).trials[trial]
    tracked = np.asarray(res.tracked, bool)
    rmse = np.asarray(res.rmse_m, float)[tracked]
    return (
        len(tracked),
        int(tracked.sum()),
        float(np.mean(rmse) * 1000) if len(rmse) else float("nan"),
    )


def process_trial(
    trial: TrialSpec,
    model_path: str | None,
    out_dir: str | Path,
    body_mass_kg: float | None = None,
    model_error: str = "",
) -> TrialOutcome:
    """Task: track, export and compare one trial. Never raises for bad data: a failure is
    returned as an outcome with its error, so the rest of the study goes on."""
    start = time.perf_counter()
    if model_path is None:
        return TrialOutcome(trial.key, "failed", error=f"model build failed: {model_error}")
    folder = Path(out_dir) / trial.subject_id / trial.name
    folder.mkdir(parents=True, exist_ok=True)
    result_path = folder / "result.h5"
    prov_path = folder / "provenance.json"
    try:
        prov = _trial_provenance(trial, Path(model_path), body_mass_kg)
        old = _read_json(prov_path)
        if (
            old is not None
            and old.get("inputs") == prov
            and old.get("status") == "done"
            and result_path.exists()
        ):
            frames, tracked, rmse = _summarise_result(result_path, trial.name)
            return TrialOutcome(trial.key, "skipped", frames, tracked, rmse, 0.0)
        from legmocap.pipeline.export import export_result
        from legmocap.pipeline.track import track_session

        track_session(trial.session, model_path, result_path, trial.config, trials=[trial.name])
        export_result(result_path, folder / "export", trial.config, body_mass_kg=body_mass_kg)
        if trial.reference is not None:
            from legmocap.pipeline.compare import compare_result

            compare_result(result_path, trial.reference, folder / "compare")
        frames, tracked, rmse = _summarise_result(result_path, trial.name)
        seconds = time.perf_counter() - start
        atomic_write_text(
            prov_path,
            json.dumps(
                {"inputs": prov, "status": "done", "seconds": seconds}, indent=1, sort_keys=True
            ),
        )
        return TrialOutcome(trial.key, "done", frames, tracked, rmse, seconds)
    except LegmocapError as exc:
        error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    except Exception as exc:  # noqa: BLE001 - a bug in one trial must not sink the study
        log.debug("trial %s failed:\n%s", trial.key, traceback.format_exc())
        error = f"{type(exc).__name__}: {exc}"
    seconds = time.perf_counter() - start
    atomic_write_text(prov_path, json.dumps({"status": "failed", "error": error}, indent=1))
    return TrialOutcome(trial.key, "failed", seconds=seconds, error=error)


def _model_or_error(subject: SubjectSpec, out_dir: str) -> tuple[str | None, str]:
    try:
        return build_subject_model(subject, out_dir), ""
    except LegmocapError as exc:
        return None, str(exc).splitlines()[0]
    except Exception as exc:  # noqa: BLE001 - reported per trial, study goes on
        return None, f"{type(exc).__name__}: {exc}"


def _trial_task(
    trial: TrialSpec, model: tuple[str | None, str], out_dir: str, body_mass_kg: float | None
) -> TrialOutcome:
    return process_trial(trial, model[0], out_dir, body_mass_kg, model_error=model[1])


def run_study(
    study: Study,
    out_dir: str | Path,
    *,
    client: Any = None,
    progress: Callable[[TrialOutcome], None] | None = None,
    serial: bool = False,
) -> list[TrialOutcome]:
    """Run every trial of the study; returns the outcomes in manifest order.

    client : a ``distributed.Client`` (local cluster, ``--scheduler`` or dask-jobqueue);
    serial : run in this process without Dask (the reference for the parallel run).
    The summary table is written to ``OUTDIR/summary.csv``.
    """
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    order = [t.key for t in study.trials]
    outcomes: dict[str, TrialOutcome] = {}
    if serial or client is None:
        for subject in study.subjects:
            model = _model_or_error(subject, str(out_dir))
            for trial in subject.trials:
                outcome = _trial_task(trial, model, str(out_dir), subject.body_mass_kg)
                outcomes[trial.key] = outcome
                if progress:
                    progress(outcome)
    else:
        from distributed import as_completed

        futures = []
        for subject in study.subjects:
            model = client.submit(
                _model_or_error,
                subject,
                str(out_dir),
                key=f"model-{subject.id}-{time.time_ns()}",
                retries=2,
                pure=False,
            )
            for trial in subject.trials:
                futures.append(
                    client.submit(
                        _trial_task,
                        trial,
                        model,
                        str(out_dir),
                        subject.body_mass_kg,
                        retries=2,
                        pure=False,
                        key=f"trial-{trial.key}-{time.time_ns()}",
                    )
                )
        for future in as_completed(futures):
            try:
                outcome = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                key = str(future.key).split("-", 1)[1].rsplit("-", 1)[0]
                outcome = TrialOutcome(key, "failed", error=f"{type(exc).__name__}: {exc}")
            outcomes[outcome.trial] = outcome
            if progress:
                progress(outcome)
    result = [outcomes[k] for k in order]
    write_summary(out_dir / "summary.csv", result)
    return result


def write_summary(path: Path, outcomes: list[TrialOutcome]) -> None:
    """The final table as CSV (atomically)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_FIELDS, lineterminator="\n")
    w.writeheader()
    for o in outcomes:
        row = asdict(o)
        row["fit_rmse_mm"] = f"{o.fit_rmse_mm:.2f}"
        row["seconds"] = f"{o.seconds:.1f}"
        w.writerow(row)
    atomic_write_text(path, buf.getvalue())


def summary_table(outcomes: list[TrialOutcome]) -> str:
    """The final table as aligned text."""
    rows = [("trial", "status", "tracked", "fit RMS (mm)", "time (s)", "error")]
    for o in outcomes:
        rows.append(
            (
                o.trial,
                o.status,
                f"{o.frames_tracked}/{o.frames}",
                f"{o.fit_rmse_mm:.2f}",
                f"{o.seconds:.1f}",
                o.error[:60],
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
    )


def make_client(
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    cluster: str | None = None,
    resources: dict[str, Any] | None = None,
) -> Any:
    """A Dask client: join ``scheduler``, start a dask-jobqueue ``cluster`` (slurm, pbs, sge)
    with the manifest's resources, or a local cluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler)
    if cluster:
        import dask_jobqueue

        classes = {
            "slurm": dask_jobqueue.SLURMCluster,
            "pbs": dask_jobqueue.PBSCluster,
            "sge": dask_jobqueue.SGECluster,
        }
        if cluster not in classes:
            raise LegmocapError(f"unknown cluster kind {cluster!r} (slurm, pbs or sge)")
        res = dict(resources or {})
        jobs = int(res.pop("jobs", 1))
        jc = classes[cluster](**{"cores": 1, "memory": "4GB", "processes": 1, **res})
        jc.scale(jobs=jobs)
        return Client(jc)
    import os

    n = workers or max(1, len(os.sched_getaffinity(0)))
    lc = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(lc)
