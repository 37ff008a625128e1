"""``legmocap refilter``: a result's trials low-passed again at another cut-off, without
tracking again.

The result file holds the raw coordinates q and the model, so everything that follows from
q (filtered q, segment poses, markers, angles, lab frame; :func:`track.filter_trial`) is
recomputed and written to a new result file, atomically. The raw q and the fit statistics
are copied unchanged; the config records the new cut-off and the provenance where the
result came from. The file equals what ``legmocap track`` would have written with that
cut-off (``tests/test_refilter.py``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
from pathlib import Path

from legmocap.config import config_from_dict, config_hash
from legmocap.errors import LegmocapError, TrackingError
from legmocap.formats.h5attrs import utc_now
from legmocap.formats.hashing import file_sha256
from legmocap.formats.result_file import Result, read_result, write_result
from legmocap.pipeline.track import filter_trial

__all__ = ["refilter_result"]


def refilter_result(
    result_path: str | Path,
    out_path: str | Path,
    cutoff_hz: float,
    order: int | None = None,
) -> Result:
    """Write ``out_path``: the result at ``result_path`` with every trial low-passed at
    ``cutoff_hz`` (``order`` per pass; default: the one it was tracked with); returns what
    was written (its provenance's ``refiltered`` entry holds per-trial notes). Raises
    FormatError for an unreadable result, TrackingError for a cut-off that is not positive
    or an order below 1; nothing is written then."""
    result_path, out_path = Path(result_path), Path(out_path)
    if not cutoff_hz > 0:
        raise TrackingError(f"cut-off {cutoff_hz} Hz must be positive")
    result = read_result(result_path)
    config = copy.deepcopy(result.config)
    track_cfg = config.setdefault("track", {})
    order = int(track_cfg.get("filter_order", 2) if order is None else order)
    if order < 1:
        raise TrackingError(f"filter order {order} must be at least 1")
    frames = int(config.get("export", {}).get("lab_frame_frames", 10))
    if not out_path.parent.is_dir():
        raise TrackingError(f"{out_path.parent}: output folder does not exist")
    trials = {}
    notes: dict[str, dict] = {}
    for name, trial in result.trials.items():
        notes[name] = {}
        trials[name] = filter_trial(trial, result.model, cutoff_hz, order, result.floor_plane,
                                    frames, notes[name])  # fmt: skip
    track_cfg["filter_cutoff_hz"] = float(cutoff_hz)
    track_cfg["filter_order"] = order
    provenance = copy.deepcopy(result.provenance)
    provenance["refiltered"] = {
        "from_path": str(result_path.resolve()),
        "from_sha256": file_sha256(result_path),
        "previous_cutoff_hz": result.config.get("track", {}).get("filter_cutoff_hz"),
        "cutoff_hz": float(cutoff_hz),
        "filter_order": order,
        "utc": utc_now(),
        "notes": notes,
    }
    provenance["created_utc"] = provenance["refiltered"]["utc"]
    with contextlib.suppress(LegmocapError):  # a config this version cannot read keeps its hash
        provenance["config_hash"] = config_hash(config_from_dict(config),
                                                ("preprocess", "track", "export"))  # fmt: skip
    out = dataclasses.replace(result, trials=trials, config=config, provenance=provenance)
    write_result(out_path, out)
    return out
