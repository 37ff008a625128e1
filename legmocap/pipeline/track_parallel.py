"""``legmocap track --workers N``: the trials of one session tracked in parallel over Dask.

Each worker process tracks one trial into its own temporary result file (reading its frames
from the session itself); the results are then merged into the one result file, atomically.
The merged file equals a serial ``track_session`` of the same trials except for timings.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from legmocap.config import Config
from legmocap.errors import LegmocapError, TrackingError
from legmocap.pipeline.track import TrialSummary, track_session

__all__ = ["track_session_parallel"]


def _track_one(
    session: str, model: str, out: str, config: Config, trial: str, initial_pose: str | None
) -> tuple[str, TrialSummary | None, str]:
    summaries: list[TrialSummary] = []
    try:
        track_session(
            session,
            model,
            out,
            config,
            trials=[trial],
            initial_pose=initial_pose,
            summaries=summaries,
        )
    except LegmocapError as exc:
        return trial, None, str(exc).splitlines()[0]
    return trial, summaries[0] if summaries else None, ""


def track_session_parallel(
    session_path: str | Path,
    model_path: str | Path,
    out_path: str | Path,
    config: Config,
    trials: list[str],
    workers: int,
    *,
    initial_pose: str | None = None,
    on_trial: Callable[[str, TrialSummary | None], None] | None = None,
    summaries: list[TrialSummary] | None = None,
) -> Path:
    """Track ``trials`` on a local Dask cluster of ``workers`` processes; merge the results.

    Raises TrackingError naming the first trial that failed (no output is written then).
    """
    from distributed import Client, LocalCluster, as_completed

    from legmocap.formats.result_file import read_result, write_result

    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise TrackingError(f"{out_path.parent}: output folder does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_path.name}.", dir=out_path.parent))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        with (
            LocalCluster(
                n_workers=min(workers, len(trials)),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            ) as cluster,
            Client(cluster) as client,
        ):
            futures = [
                client.submit(
                    _track_one,
                    str(session_path),
                    str(model_path),
                    str(tmp / f"{k:03d}.h5"),
                    config,
                    name,
                    initial_pose,
                    pure=False,
                    retries=1,
                )
                for k, name in enumerate(trials)
            ]
            errors: dict[str, str] = {}
            by_trial: dict[str, TrialSummary | None] = {}
            for future in as_completed(futures):
                name, summary, error = future.result()
                by_trial[name] = summary
                if error:
                    errors[name] = error
                if on_trial is not None:
                    on_trial(name, summary)
        if errors:
            name = next(t for t in trials if t in errors)
            raise TrackingError(f"trial {name}: {errors[name]}")
        parts = [read_result(tmp / f"{k:03d}.h5") for k in range(len(trials))]
        provenance = dict(parts[0].provenance)
        provenance["trials"] = {
            n: p.provenance.get("trials", {}).get(n, {}) for n, p in zip(trials, parts, strict=True)
        }
        provenance["workers"] = workers
        merged = dataclasses.replace(
            parts[0],
            trials={n: p.trials[n] for n, p in zip(trials, parts, strict=True)},
            provenance=provenance,
        )
        write_result(out_path, merged)
        if summaries is not None:
            summaries.extend(s for s in (by_trial[n] for n in trials) if s is not None)
        return out_path
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
