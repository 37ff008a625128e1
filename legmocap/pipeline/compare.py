"""Compare result files with reference kinematics and write ``compare.json`` / CSV.

One pair (result, reference) gives, in ``out_dir``:

- ``compare.json``: ``{"angles": {name: {"rms", "mean_diff", "sd_diff", "peak_diff", "r",
  "mae", "rom_error"}}, "samples": N, "cycle": [t_start, t_end]}`` (degrees; result clock);
- ``compare.csv``: one row per angle: trial, angle, the statistics, samples used, the cycle
  and the time offset that was applied;
- ``<trial>_compare_samples.csv``: the common samples of both series (degrees).

Several pairs give the same files per pair (``compare.csv`` holds every row) and a
``compare.json`` of ``{"trials": [...], "summary": {...}}`` with the mean and SD of each
statistic across trials, also as ``compare_summary.csv``.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from legmocap.analysis.compare import (
    STATISTICS,
    Comparison,
    ComparisonSummary,
    compare_angles,
    summarise_comparisons,
)
from legmocap.analysis.references import ReferenceKinematics, ReferenceMapping, read_reference
from legmocap.errors import AnalysisError, FormatError
from legmocap.formats.atomic import atomic_write_text
from legmocap.kinematics.landmarks import ANGLES

__all__ = [
    "TrialComparison",
    "BatchComparison",
    "select_trial",
    "compare_trial",
    "compare_result",
    "compare_results",
    "write_comparisons",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrialComparison:
    """One result trial compared with one reference file."""

    result_path: Path
    trial: str
    reference: ReferenceKinematics
    comparison: Comparison

    @property
    def reference_path(self) -> Path:
        return self.reference.source


@dataclass(frozen=True)
class BatchComparison:
    """Several comparisons and their summary across trials (None for a single pair)."""

    trials: tuple[TrialComparison, ...]
    summary: ComparisonSummary | None
    files: tuple[Path, ...] = ()


def select_trial(trials: dict[str, Any], trial: str | None, reference_path: Path, source: Path):
    """The trial to compare: ``trial`` if given; the only one; or the one the reference's
    file name starts with (``flex90_angles.csv`` -> ``flex90``)."""
    names = list(trials)
    if not names:
        raise AnalysisError(f"{source}: the result holds no trial")
    if trial is not None:
        if trial not in trials:
            raise AnalysisError(f"{source}: no trial {trial!r} (trials: {', '.join(names)})")
        return trial
    if len(names) == 1:
        return names[0]
    stem = reference_path.name
    hits = [n for n in names if re.match(re.escape(n) + r"($|[^A-Za-z0-9])", stem)]
    if len(hits) >= 1:
        return max(hits, key=len)
    raise AnalysisError(f"{source}: holds trials {', '.join(names)}; say which one with --trial")


def compare_trial(
    times_s: np.ndarray,
    angles_rad: np.ndarray,
    reference: ReferenceKinematics,
    *,
    cycle: str = "knee10",
    offset_s: float | None = None,
    align: str = "timestamps",
    rate_hz: float | None = None,
) -> Comparison:
    """Compare a trial's filtered angles (T, 5) radians with reference kinematics."""
    angles_rad = np.asarray(angles_rad, float)
    deg = {name: np.degrees(angles_rad[:, i]) for i, name in enumerate(ANGLES)}
    try:
        return compare_angles(
            times_s,
            deg,
            reference.times_s,
            reference.angles_deg,
            cycle=cycle,
            offset_s=offset_s,
            align=align,
            rate_hz=rate_hz,
        )
    except AnalysisError as exc:
        raise AnalysisError(f"{reference.source}: {exc}") from None


def compare_result(
    result_path: str | Path,
    reference_path: str | Path,
    out_dir: str | Path | None = None,
    *,
    trial: str | None = None,
    cycle: str = "knee10",
    offset_s: float | None = None,
    align: str = "timestamps",
    mapping: ReferenceMapping | str | Path | None = None,
    rate_hz: float | None = None,
) -> TrialComparison:
    """Compare one trial of a result file with a reference file; write ``out_dir`` if given.

    Parameters are those of :func:`legmocap.analysis.compare.compare_angles`; ``trial``
    chooses the result's trial (see :func:`select_trial`); ``mapping`` renames the
    reference's markers or columns (a file or a ReferenceMapping).
    """
    from legmocap.formats.result_file import read_result

    result_path = Path(result_path)
    reference_path = Path(reference_path)
    reference = read_reference(reference_path, mapping)
    result = read_result(result_path)
    name = select_trial(result.trials, trial, reference_path, result_path)
    tr = result.trials[name]
    if not np.any(tr.tracked):
        raise AnalysisError(f"{result_path}: trial {name!r} has no tracked frame")
    comp = compare_trial(
        tr.times_s,
        tr.angles_rad,
        reference,
        cycle=cycle,
        offset_s=offset_s,
        align=align,
        rate_hz=rate_hz,
    )
    run = TrialComparison(result_path, name, reference, comp)
    if out_dir is not None:
        write_comparisons(out_dir, [run])
    return run


def compare_results(
    pairs: Sequence[tuple[str | Path, str | Path]],
    out_dir: str | Path | None = None,
    **options: Any,
) -> BatchComparison:
    """Compare several (result, reference) pairs; with more than one, summarise them."""
    if not pairs:
        raise AnalysisError("nothing to compare: give at least one result and reference")
    runs = [compare_result(r, ref, None, **options) for r, ref in pairs]
    summary = summarise_comparisons([r.comparison for r in runs]) if len(runs) > 1 else None
    files: list[Path] = []
    if out_dir is not None:
        files = write_comparisons(out_dir, runs)
    return BatchComparison(tuple(runs), summary, tuple(files))


# ----------------------------------------------------------------------------- writing
def _num(x: float, digits: int = 6) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


_CSV_HEAD = ["trial", "result", "reference", "angle", *STATISTICS, "n", "samples"] + [
    "cycle_start_s",
    "cycle_end_s",
    "offset_s",
]


def _rows(run: TrialComparison) -> list[str]:
    c = run.comparison
    out = []
    for a in c.angles:
        s = c.stats[a]
        cells = [run.trial, run.result_path.name, run.reference_path.name, a]
        cells += [_num(getattr(s, k)) for k in STATISTICS]
        cells += [str(s.n), str(c.samples), _num(c.cycle_s[0]), _num(c.cycle_s[1])]
        cells += [_num(c.offset_s)]
        out.append(",".join(_csv_cell(x) for x in cells))
    return out


def _csv_cell(x: str) -> str:
    return f'"{x}"' if ("," in x or '"' in x) else x


def _samples_csv(c: Comparison) -> str:
    head = ["time_s"] + [f"legmocap_{a}" for a in c.angles] + [f"reference_{a}" for a in c.angles]
    lines = [",".join(head)]
    for i, t in enumerate(c.times_s):
        vals = [c.legmocap_deg[a][i] for a in c.angles] + [c.reference_deg[a][i] for a in c.angles]
        lines.append(",".join([f"{t:.6f}"] + [_num(v) for v in vals]))
    return "\n".join(lines) + "\n"


def _trial_json(run: TrialComparison) -> dict:
    d = run.comparison.to_dict()
    return {
        "trial": run.trial,
        "result": str(run.result_path),
        "reference": str(run.reference_path),
        "offset_s": run.comparison.offset_s,
        **d,
    }


def write_comparisons(out_dir: str | Path, runs: Sequence[TrialComparison]) -> list[Path]:
    """Write the files of the module docstring into ``out_dir`` (created if needed)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FormatError(f"{out}: cannot create output folder ({exc.strerror})") from None
    files = []
    rows = [",".join(_CSV_HEAD)]
    used: set[str] = set()
    for run in runs:
        rows += _rows(run)
        stem = run.trial
        k = 2
        while stem in used:
            stem, k = f"{run.trial}_{k}", k + 1
        used.add(stem)
        p = out / f"{stem}_compare_samples.csv"
        atomic_write_text(p, _samples_csv(run.comparison))
        files.append(p)
    p = out / "compare.csv"
    atomic_write_text(p, "\n".join(rows) + "\n")
    files.append(p)
    if len(runs) == 1:
        doc: dict = runs[0].comparison.to_dict()
    else:
        summary = summarise_comparisons([r.comparison for r in runs])
        doc = {"trials": [_trial_json(r) for r in runs], "summary": summary.to_dict()}
        lines = [
            ",".join(
                ["angle", "n_trials"] + [f"{s}_{m}" for s in STATISTICS for m in ("mean", "sd")]
            )
        ]
        for a in summary.angles:
            cells = [a, str(summary.n_trials[a])]
            for s in STATISTICS:
                cells += [_num(summary.mean[a][s]), _num(summary.sd[a][s])]
            lines.append(",".join(cells))
        p = out / "compare_summary.csv"
        atomic_write_text(p, "\n".join(lines) + "\n")
        files.append(p)
    p = out / "compare.json"
    atomic_write_text(p, json.dumps(doc, indent=2) + "\n")
    files.append(p)
    log.info("wrote %s", ", ".join(str(f) for f in files))
    return files
