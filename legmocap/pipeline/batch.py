"""Run a study (``study.toml``) as a Dask task graph: resumable, one failure never sinks it.

Per subject one task builds the model; per trial one task tracks, exports and (with a
reference) compares, depending on its subject's model. Tasks take paths, never arrays:
workers read frames from the HDF5 files themselves, in chunks, and write their own outputs,
atomically, each unit with a provenance record (input hashes, config hash, legmocap
version). A rerun skips every unit whose provenance still matches and whose outputs all
exist, and redoes what changed or failed. A trial that fails is returned as an outcome with
its error (tasks never raise for bad data); a worker that dies mid-task has its task
retried on another worker by the scheduler (up to ``distributed.scheduler.allowed-failures``
deaths, after which the trial is reported failed with ``KilledWorker``).

Output layout::

    OUTDIR/<subject>/model.h5, model.provenance.json
    OUTDIR/<subject>/<trial>/result.h5, export/, compare/, provenance.json
    OUTDIR/summary.csv

A serial run (``serial=True``, ``legmocap batch --serial``) runs the same task functions in
this process, in manifest order, and writes the same files.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import logging
import os
import shutil
import tempfile
import time
import traceback
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from legmocap import __version__
from legmocap.config import config_hash
from legmocap.errors import ConfigError, LegmocapError
from legmocap.formats.atomic import atomic_write_text
from legmocap.pipeline.manifest import Study, SubjectSpec, TrialSpec

log = logging.getLogger(__name__)

__all__ = [
    "TrialOutcome",
    "run_study",
    "plan_study",
    "build_subject_model",
    "process_trial",
    "write_summary",
    "summary_table",
    "file_sha256",
    "make_client",
    "jobqueue_cluster",
    "close_client",
]

SUMMARY_FIELDS = ("trial", "status", "frames", "frames_tracked", "fit_rmse_mm", "seconds", "error")
#: the stages whose configuration a trial's outputs depend on (the model has its own hash)
TRIAL_STAGES = ("preprocess", "track", "export")
CLUSTER_KINDS = ("slurm", "pbs", "sge")


@dataclass(frozen=True)
class TrialOutcome:
    """What happened to one trial: ``done``, ``skipped`` (up to date) or ``failed``.

    frames : frames in the trial; frames_tracked : tracked or reinitialised ones;
    fit_rmse_mm : mean fit RMS over the tracked frames; seconds : wall time of this run.
    """

    trial: str
    status: str
    frames: int = 0
    frames_tracked: int = 0
    fit_rmse_mm: float = float("nan")
    seconds: float = 0.0
    error: str = ""


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _remove_stale_temporaries(folder: Path) -> None:
    """Temporary files of an earlier run that was killed (atomic writes, export staging)."""
    if not folder.is_dir():
        return
    for p in folder.rglob(".*"):
        if p.is_file() and p.name.endswith(".part"):
            p.unlink(missing_ok=True)
        elif p.is_dir() and (p.name.startswith((".legmocap-export-", ".staging-"))):
            shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def _replaced_folder(final: Path):
    """Yield a fresh staging folder that replaces ``final`` as a whole on success."""
    stage = Path(tempfile.mkdtemp(prefix=".staging-", dir=final.parent))
    try:
        yield stage
        old = final.with_name(f".staging-old-{uuid.uuid4().hex[:8]}")
        if final.exists():
            os.replace(final, old)
        os.replace(stage, final)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


# -- the model of a subject ---------------------------------------------------------------
def _model_provenance(subject: SubjectSpec) -> dict[str, Any]:
    return {
        "legmocap_version": __version__,
        "scans": [file_sha256(p) for p in subject.scans],
        "landmarks": [file_sha256(p) for p in subject.landmarks],
        "config": config_hash(subject.config, ("model",)),
    }


def build_subject_model(subject: SubjectSpec, out_dir: str | Path) -> tuple[str, bool]:
    """Task: the subject's model file, built unless its provenance still matches.

    Returns (model path, built) where ``built`` is False when the existing model was kept.
    """
    from legmocap.pipeline.model_build import build_model_file

    folder = Path(out_dir) / subject.id
    folder.mkdir(parents=True, exist_ok=True)
    model_path = folder / "model.h5"
    prov_path = folder / "model.provenance.json"
    prov = _model_provenance(subject)
    old = _read_json(prov_path)
    if model_path.exists() and old is not None and old.get("inputs") == prov:
        return str(model_path), False
    for p in folder.glob(".model.h5.*.part"):
        p.unlink(missing_ok=True)
    start = time.perf_counter()
    build_model_file(
        list(subject.scans), list(subject.landmarks), model_path, subject.config,
        subject_id=subject.id,
    )  # fmt: skip
    record = {
        "inputs": prov,
        "sha256": file_sha256(model_path),
        "seconds": round(time.perf_counter() - start, 3),
        "finished_utc": _utc_now(),
    }
    atomic_write_text(prov_path, json.dumps(record, indent=1, sort_keys=True) + "\n")
    return str(model_path), True


def _model_or_error(subject: SubjectSpec, out_dir: str) -> tuple[str | None, str]:
    """Task wrapper: (model path, "") or (None, error); never raises for bad data."""
    try:
        return build_subject_model(subject, out_dir)[0], ""
    except LegmocapError as exc:
        return None, _one_line(exc)
    except Exception as exc:  # noqa: BLE001 - reported per trial, the study goes on
        log.debug("model of %s failed:\n%s", subject.id, traceback.format_exc())
        return None, f"{type(exc).__name__}: {_one_line(exc)}"


# -- one trial ----------------------------------------------------------------------------
def _trial_provenance(
    trial: TrialSpec, model_path: Path, body_mass_kg: float | None
) -> dict[str, Any]:
    return {
        "legmocap_version": __version__,
        "trial": trial.name,
        "session": file_sha256(trial.session),
        "model": file_sha256(model_path),
        "reference": file_sha256(trial.reference) if trial.reference else None,
        "config": config_hash(trial.config, TRIAL_STAGES),
        "compare": dict(trial.compare_options) if trial.reference else None,
        "body_mass_kg": body_mass_kg,
    }


def _summarise_result(result_path: Path, trial: str) -> tuple[int, int, float]:
    import numpy as np

    from legmocap.formats.result_file import read_result

    res = read_result(result_path).trials[trial]
    tracked = np.asarray(res.tracked, bool)
    rmse = np.asarray(res.rmse_m, float)[tracked]
    rmse = rmse[np.isfinite(rmse)]
    return (
        len(tracked),
        int(tracked.sum()),
        float(np.mean(rmse) * 1000) if len(rmse) else float("nan"),
    )


def _up_to_date(old: dict[str, Any] | None, prov: dict[str, Any], folder: Path) -> bool:
    if old is None or old.get("status") != "done" or old.get("inputs") != prov:
        return False
    outputs = old.get("outputs")
    return isinstance(outputs, list) and all((folder / p).is_file() for p in outputs)


def process_trial(
    trial: TrialSpec,
    model_path: str | None,
    out_dir: str | Path,
    body_mass_kg: float | None = None,
    model_error: str = "",
) -> TrialOutcome:
    """Task: track, export and compare one trial (skipped when up to date).

    Never raises for bad data or a bug in a stage: a failure is returned as an outcome with
    its error (and recorded in the trial's ``provenance.json``), so the study goes on.
    """
    start = time.perf_counter()
    if trial.error:
        return TrialOutcome(trial.key, "failed", error=trial.error)
    if model_path is None:
        return TrialOutcome(trial.key, "failed", error=f"model build failed: {model_error}")
    folder = Path(out_dir) / trial.subject_id / trial.name
    prov_path = folder / "provenance.json"
    result_path = folder / "result.h5"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(folder)
        prov = _trial_provenance(trial, Path(model_path), body_mass_kg)
        old = _read_json(prov_path)
        if _up_to_date(old, prov, folder):
            s = old.get("summary", {})  # type: ignore[union-attr]
            return TrialOutcome(
                trial.key,
                "skipped",
                int(s.get("frames", 0)),
                int(s.get("frames_tracked", 0)),
                float(s.get("fit_rmse_mm", float("nan"))),
            )
        from legmocap.formats.session import open_session
        from legmocap.pipeline.export import export_result
        from legmocap.pipeline.track import track_session

        with open_session(trial.session):  # an unreadable session fails here, by name
            pass
        track_session(trial.session, model_path, result_path, trial.config, trials=[trial.name])
        with _replaced_folder(folder / "export") as stage:
            export_result(result_path, stage, trial.config, body_mass_kg=body_mass_kg)
        if trial.reference is not None:
            from legmocap.pipeline.compare import compare_result

            with _replaced_folder(folder / "compare") as stage:
                compare_result(
                    result_path, trial.reference, stage, trial=trial.name,
                    **dict(trial.compare_options),
                )  # fmt: skip
        elif (folder / "compare").exists():
            shutil.rmtree(folder / "compare")  # from an earlier run that had a reference
        frames, tracked, rmse = _summarise_result(result_path, trial.name)
        seconds = time.perf_counter() - start
        outputs = sorted(
            p.relative_to(folder).as_posix()
            for p in folder.rglob("*")
            if p.is_file() and p.name != "provenance.json"
        )
        record = {
            "status": "done",
            "inputs": prov,
            "outputs": outputs,
            "summary": {"frames": frames, "frames_tracked": tracked, "fit_rmse_mm": rmse},
            "seconds": round(seconds, 3),
            "finished_utc": _utc_now(),
        }
        atomic_write_text(prov_path, json.dumps(record, indent=1, sort_keys=True) + "\n")
        return TrialOutcome(trial.key, "done", frames, tracked, rmse, seconds)
    except LegmocapError as exc:
        error = _one_line(exc)
    except Exception as exc:  # noqa: BLE001 - a bug in one trial must not sink the study
        log.debug("trial %s failed:\n%s", trial.key, traceback.format_exc())
        error = f"{type(exc).__name__}: {_one_line(exc)}"
    seconds = time.perf_counter() - start
    with contextlib.suppress(OSError, LegmocapError):
        record = {"status": "failed", "error": error, "finished_utc": _utc_now()}
        atomic_write_text(prov_path, json.dumps(record, indent=1) + "\n")
    return TrialOutcome(trial.key, "failed", seconds=seconds, error=error)


def _trial_task(
    trial: TrialSpec, model: tuple[str | None, str], out_dir: str, body_mass_kg: float | None
) -> TrialOutcome:
    return process_trial(trial, model[0], out_dir, body_mass_kg, model_error=model[1])


# -- the study ----------------------------------------------------------------------------
def run_study(
    study: Study,
    out_dir: str | Path,
    *,
    client: Any = None,
    progress: Callable[[TrialOutcome], None] | None = None,
) -> list[TrialOutcome]:
    """Run every trial of the study; returns the outcomes in manifest order.

    Parameters
    ----------
    study : the parsed manifest (:func:`legmocap.pipeline.manifest.read_manifest`).
    out_dir : the output folder (created); what is up to date in it is skipped.
    client : a ``distributed.Client`` (local cluster, ``--scheduler`` or dask-jobqueue);
        None runs serially in this process, in manifest order (same files).
    progress : called with each trial's outcome as it completes.

    The summary table is written to ``OUTDIR/summary.csv``. On an interrupt
    (KeyboardInterrupt) the submitted tasks are cancelled and the interrupt re-raised;
    finished outputs stay, half-written ones never appear (atomic writes).
    """
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    order = [t.key for t in study.trials]
    outcomes: dict[str, TrialOutcome] = {}

    def record(outcome: TrialOutcome) -> None:
        outcomes[outcome.trial] = outcome
        if progress is not None:
            progress(outcome)

    if client is None:
        for subject in study.subjects:
            model = _model_or_error(subject, str(out))
            for trial in subject.trials:
                record(_trial_task(trial, model, str(out), subject.body_mass_kg))
    else:
        from distributed import as_completed

        run_id = uuid.uuid4().hex[:8]
        futures: dict[Any, TrialSpec] = {}
        try:
            for subject in study.subjects:
                model = client.submit(
                    _model_or_error, subject, str(out),
                    key=f"model-{subject.id}-{run_id}", pure=False,
                )  # fmt: skip
                for trial in subject.trials:
                    f = client.submit(
                        _trial_task, trial, model, str(out), subject.body_mass_kg,
                        key=f"trial-{trial.key}-{run_id}", pure=False,
                    )  # fmt: skip
                    futures[f] = trial
            for future in as_completed(list(futures)):
                trial = futures[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                    outcome = TrialOutcome(
                        trial.key, "failed", error=f"{type(exc).__name__}: {_one_line(exc)}"
                    )
                record(outcome)
        except BaseException:
            client.cancel(list(futures))
            raise
    result = [outcomes[k] for k in order]
    write_summary(out / "summary.csv", result)
    return result


def plan_study(study: Study, out_dir: str | Path) -> list[tuple[str, str]]:
    """What a run would do, without doing it: (trial key, "up to date" | "to do" |
    "cannot run: ...") per trial, in manifest order (hashes the inputs, nothing else)."""
    out = Path(out_dir).resolve()
    plan = []
    for subject in study.subjects:
        folder = out / subject.id
        model_path = folder / "model.h5"
        old = _read_json(folder / "model.provenance.json")
        model_ok = (
            model_path.exists()
            and old is not None
            and old.get("inputs") == _model_provenance(subject)
        )
        for trial in subject.trials:
            if trial.error:
                plan.append((trial.key, f"cannot run: {trial.error}"))
                continue
            state = "to do"
            if model_ok:
                tfolder = out / trial.subject_id / trial.name
                prov = _trial_provenance(trial, model_path, subject.body_mass_kg)
                if _up_to_date(_read_json(tfolder / "provenance.json"), prov, tfolder):
                    state = "up to date"
            plan.append((trial.key, state))
    return plan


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
    """The final table as aligned text: trial, status, frames tracked, fit RMS, time, error."""
    rows = [("trial", "status", "tracked", "fit RMS (mm)", "time (s)", "error")]
    for o in outcomes:
        rows.append(
            (
                o.trial,
                o.status,
                f"{o.frames_tracked}/{o.frames}",
                f"{o.fit_rmse_mm:.2f}",
                f"{o.seconds:.1f}",
                o.error[:80],
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
    )


# -- clusters -----------------------------------------------------------------------------
def jobqueue_cluster(kind: str, resources: dict[str, Any] | None = None) -> tuple[Any, int]:
    """A dask-jobqueue cluster (not yet scaled) from the manifest's ``[cluster]`` table.

    ``jobs`` (default 1) is how many batch jobs to start; every other key is passed to the
    dask-jobqueue class (``cores``, ``memory``, ``walltime``, ``queue``, ``account``,
    ``job_extra_directives``, ...). Defaults: one worker process of one core and 4 GB per
    job. Returns (cluster, jobs).
    """
    import dask_jobqueue

    classes = {
        "slurm": dask_jobqueue.SLURMCluster,
        "pbs": dask_jobqueue.PBSCluster,
        "sge": dask_jobqueue.SGECluster,
    }
    if kind not in classes:
        raise ConfigError(f"unknown cluster kind {kind!r} (use one of: {', '.join(classes)})")
    res = dict(resources or {})
    jobs = res.pop("jobs", 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"[cluster] jobs must be a positive integer, got {jobs!r}")
    import inspect

    from dask_jobqueue.core import Job, JobQueueCluster

    cls = classes[kind]
    known = {
        name
        for f in (cls.job_cls.__init__, Job.__init__, JobQueueCluster.__init__)
        for name in inspect.signature(f).parameters
    } - {"self", "scheduler", "name", "job_cls", "base_class_kwargs", "job_kwargs", "n_workers"}
    known.discard("dashboard_address")  # dask-jobqueue wants it in scheduler_options
    unknown = sorted(set(res) - known)
    if unknown:
        raise ConfigError(
            f"[cluster] unknown key {unknown[0]!r} for {kind} "
            f"(known: jobs, {', '.join(sorted(known))})"
        )
    options = {"cores": 1, "memory": "4GB", "processes": 1, **res}
    # the dashboard on a free port (8787 may be taken by another user of the login node)
    options["scheduler_options"] = {"dashboard_address": ":0", **res.get("scheduler_options", {})}
    # every worker runs one task at a time with single-threaded numerics
    env = [f"export {v}=1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")]
    options["job_script_prologue"] = [*env, *options.get("job_script_prologue", [])]
    try:
        return cls(**options), jobs
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[cluster] {exc}") from None


def make_client(
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    cluster: str | None = None,
    resources: dict[str, Any] | None = None,
) -> Any:
    """A Dask client: join ``scheduler``, start a dask-jobqueue ``cluster`` (slurm, pbs, sge)
    with the manifest's resources, or a local cluster of ``workers`` processes (default: one
    per core available), one thread each. Close it with :func:`close_client`."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler)
    if cluster:
        jc, jobs = jobqueue_cluster(cluster, resources)
        jc.scale(jobs=jobs)
        return Client(jc)
    n = workers or max(1, len(os.sched_getaffinity(0)))
    # the dashboard on a free port: 8787 may be taken (a warning, an error under pytest)
    lc = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(lc)
    client.register_plugin(_IgnoreInterrupt(), name="legmocap-ignore-sigint")
    return client


class _IgnoreInterrupt(WorkerPlugin):
    """Local workers ignore Ctrl-C (SIGINT reaches the whole process group): the client
    cancels the tasks and closes the cluster instead, without tracebacks from the workers.
    Applied again to a worker the nanny restarts."""

    def setup(self, worker: Any) -> None:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def close_client(client: Any) -> None:
    """Close a client from :func:`make_client`, and the cluster it started (if any)."""
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()
