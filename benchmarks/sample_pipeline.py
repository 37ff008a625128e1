"""End-to-end check on the shared sample recording (``../shared/data/sample``).

The sample (a 90-frame hip-and-knee flexion trial at 15 Hz, its background, and the
subject's scan with landmarks) was made by a generator independent of legmocap; its truth
is ``../shared/data/truth/sample.npz``. This script runs the real command line, stage by
stage, in a temporary folder (or ``--workdir``)::

    legmocap import  ../shared/data/sample/flex90 --background .../flex90/background -o S.h5
    legmocap model build ../shared/data/sample/subject/scan.ply --landmarks .../scan.pp -o M.h5
    legmocap track   S.h5 --model M.h5 -o R.h5
    legmocap export  R.h5 -o OUT
    python ../shared/data/score.py ../shared/data/truth/sample.npz OUT/flex90.trc \\
        --angles OUT/flex90_angles.csv

and prints the time of each stage, one line per angle (RMS, mean, SD and peak of the
difference in degrees, Pearson r; from the angles CSV), the landmark RMSE and the tracked
fraction (both from ``score.py``), each against the targets of issue 4: RMS <= 3 deg,
SD <= 2 deg, landmark RMSE <= 10 mm, >= 99 % of frames tracked.

Usage::

    .venv/bin/python benchmarks/sample_pipeline.py [--workdir DIR] [--shared DIR] [--json]
        [--solver lm|complex]

Exit status: 0 when every target is met, 1 when a target is missed, 2 when ``../shared``
(or the sample in it) is absent or a stage fails.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SHARED = REPO.parent / "shared"
TRIAL = "flex90"
ANGLES = (
    "hip_flexion",
    "hip_adduction",
    "hip_internal_rotation",
    "knee_flexion",
    "ankle_dorsiflexion",
)
#: the targets of issue 4 (realistic level), which the sample must meet
TARGETS = {"rms_deg": 3.0, "sd_deg": 2.0, "landmark_rmse_mm": 10.0, "tracked": 0.99}


@dataclass
class SampleRun:
    """What one end-to-end run produced: stage times (s), the score JSON, the files."""

    workdir: Path
    shared: Path = DEFAULT_SHARED
    stage_s: dict[str, float] = field(default_factory=dict)
    score: dict = field(default_factory=dict)
    stdout: dict[str, str] = field(default_factory=dict)
    sanity: list[str] = field(default_factory=list)

    @property
    def session(self) -> Path:
        return self.workdir / "S.h5"

    @property
    def model(self) -> Path:
        return self.workdir / "M.h5"

    @property
    def result(self) -> Path:
        return self.workdir / "R.h5"

    @property
    def out_dir(self) -> Path:
        return self.workdir / "OUT"


class StageError(RuntimeError):
    """A stage exited non-zero (message: the command and the last lines of its output)."""


def sample_paths(shared: Path) -> dict[str, Path]:
    """The input files of the sample under ``shared``; raises FileNotFoundError if absent."""
    d = shared / "data"
    paths = {
        "trial": d / "sample" / TRIAL,
        "background": d / "sample" / TRIAL / "background",
        "scan": d / "sample" / "subject" / "scan.ply",
        "landmarks": d / "sample" / "subject" / "scan.pp",
        "truth": d / "truth" / "sample.npz",
        "score": d / "score.py",
    }
    missing = [str(p) for p in paths.values() if not p.exists()]
    if missing:
        raise FileNotFoundError(f"the shared sample is incomplete: missing {', '.join(missing)}")
    return paths


def _run(cmd: list[str], cwd: Path, name: str, run: SampleRun) -> str:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    run.stage_s[name] = time.perf_counter() - t0
    run.stdout[name] = proc.stdout
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-5:])
        raise StageError(f"stage {name!r} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")
    return proc.stdout


def run_sample(
    workdir: Path, shared: Path = DEFAULT_SHARED, *, extra_track_args: tuple[str, ...] = ()
) -> SampleRun:
    """Run import, model build, track, export and score.py in ``workdir`` (real CLI)."""
    p = sample_paths(shared)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    run = SampleRun(workdir, Path(shared))
    lm = [sys.executable, "-m", "legmocap", "-q"]
    stages = [
        ("import", lm + ["import", str(p["trial"]), "--background", str(p["background"])]
         + ["-o", "S.h5"]),
        ("model build", lm + ["model", "build", str(p["scan"]), "--landmarks", str(p["landmarks"])]
         + ["-o", "M.h5"]),
        ("track", lm + ["track", "S.h5", "--model", "M.h5", "-o", "R.h5", *extra_track_args]),
        ("export", lm + ["export", "R.h5", "-o", "OUT"]),
    ]  # fmt: skip
    for f in ("S.h5", "M.h5", "R.h5"):  # a fresh run: track must not resume stale outputs
        (workdir / f).unlink(missing_ok=True)
    shutil.rmtree(run.out_dir, ignore_errors=True)
    for name, cmd in stages:
        _run(cmd, workdir, name, run)
    trc = run.out_dir / f"{TRIAL}.trc"
    csv = run.out_dir / f"{TRIAL}_angles.csv"
    score_cmd = [sys.executable, str(p["score"]), str(p["truth"]), str(trc), "--angles", str(csv)]
    out = _run(score_cmd, workdir, "score", run)
    run.score = json.loads(out.strip().splitlines()[-1])
    run.sanity = sanity_lines(run)
    return run


def evaluate(score: dict) -> list[tuple[str, float | None, str, bool]]:
    """Score JSON -> rows (quantity, value, target text, met) for every target."""
    rows: list[tuple[str, float | None, str, bool]] = []
    af = score.get("angle_file", {})
    for a in ANGLES:
        s = af.get(a)
        ok_stats = isinstance(s, dict) and s.get("n", 0) > 0
        rms = s["rms"] if ok_stats else None
        sd = s["sd"] if ok_stats else None
        rows.append((f"{a} RMS deg", rms, f"<= {TARGETS['rms_deg']}",
                     rms is not None and rms <= TARGETS["rms_deg"]))  # fmt: skip
        rows.append((f"{a} SD deg", sd, f"<= {TARGETS['sd_deg']}",
                     sd is not None and sd <= TARGETS["sd_deg"]))  # fmt: skip
    lm = score.get("rmse_mm")
    rows.append(("landmark RMSE mm", lm, f"<= {TARGETS['landmark_rmse_mm']}",
                 lm is not None and lm <= TARGETS["landmark_rmse_mm"]))  # fmt: skip
    tr = score.get("tracked")
    rows.append(("tracked fraction", tr, f">= {TARGETS['tracked']}",
                 tr is not None and tr >= TARGETS["tracked"]))  # fmt: skip
    return rows


def sanity_lines(run: SampleRun) -> list[str]:
    """Checks score.py cannot make (its Kabsch fit hides a turned-over frame): the tracker's
    own status counts, the marker error in the camera frame without any alignment (the
    truth is in the camera frame), and whether the leg stands upright in the lab frame."""
    import numpy as np

    from legmocap.formats.result_file import read_result

    with np.load(sample_paths(run.shared)["truth"]) as z:
        truth = {k: z[k] for k in z.files}
    trial = read_result(run.result).trials[TRIAL]
    names = [str(n) for n in truth["names"]] + [str(n) for n in truth["jc_names"]]
    ref = np.concatenate([truth["landmarks"], truth["joint_centres"]], axis=1)
    est = trial.markers_camera_m[:, [trial.marker_names.index(n) for n in names]]
    err_mm = 1000 * np.sqrt(np.nanmean(np.sum((est - ref) ** 2, axis=-1)))
    lab = trial.markers_lab_m[trial.tracked]
    m = list(trial.marker_names)
    upright = bool(np.all(lab[:, m.index("RAJC"), 1] < lab[:, m.index("RASI"), 1]))
    counts = ", ".join(f"{k} {v}" for k, v in trial.status_counts().items())
    return [
        f"tracker status: {counts}",
        f"camera-frame marker RMSE (no alignment) {err_mm:.1f} mm; leg upright in the lab "
        f"frame in every tracked frame: {'yes' if upright else 'NO'}",
    ]


def format_report(run: SampleRun) -> str:
    """The stage times, the per-angle table and the target lines, as text."""
    lines = ["stage times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in run.stage_s.items())]
    lines.append(f"{'angle (angles CSV vs truth)':<26}{'RMS':>7}{'mean':>7}{'SD':>7}"
                 f"{'peak':>7}{'r':>8}{'n':>5}  target")  # fmt: skip
    af = run.score.get("angle_file", {})
    for a in ANGLES:
        s = af.get(a)
        if not isinstance(s, dict) or not s.get("n"):
            lines.append(f"{a:<26}  {s!r}")
            continue
        met = s["rms"] <= TARGETS["rms_deg"] and s["sd"] <= TARGETS["sd_deg"]
        r = "   n/a" if s.get("r") is None else f"{s['r']:8.4f}"
        lines.append(
            f"{a:<26}{s['rms']:7.2f}{s['mean']:7.2f}{s['sd']:7.2f}{s['peak']:7.2f}{r}{s['n']:5d}"
            f"  {'ok' if met else 'MISSED'} (RMS <= 3, SD <= 2)"
        )
    sc = run.score
    per = sc.get("rmse_mm_per_marker", {})
    worst = sorted(((v, k) for k, v in per.items() if v is not None), reverse=True)[:3]
    lm_ok = sc.get("rmse_mm", float("inf")) <= TARGETS["landmark_rmse_mm"]
    tr_ok = sc.get("tracked", 0.0) >= TARGETS["tracked"]
    lines.append(
        f"landmark RMSE {sc.get('rmse_mm', float('nan')):.1f} mm "
        f"({'ok' if lm_ok else 'MISSED'}, <= 10 mm; worst "
        + ", ".join(f"{k} {v:.1f}" for v, k in worst)
        + ")"
    )
    lines.append(
        f"tracked {100 * sc.get('tracked', 0.0):.1f} % of {sc.get('frames')} frames "
        f"({'ok' if tr_ok else 'MISSED'}, >= 99 %; within {sc.get('tracked_threshold_mm')} mm)"
    )
    lines.extend(run.sanity)
    missed = [q for q, _, _, ok in evaluate(sc) if not ok]
    lines.append("all targets met" if not missed else "targets missed: " + "; ".join(missed))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, help="keep the files here (default: a temp dir)")
    ap.add_argument("--shared", type=Path, default=DEFAULT_SHARED, help="the ../shared folder")
    ap.add_argument("--solver", choices=("lm", "complex"), help="passed to legmocap track")
    ap.add_argument("--json", action="store_true", help="also print the score JSON")
    a = ap.parse_args(argv)
    if not (a.shared / "README.md").exists():
        print(f"sample_pipeline: error: {a.shared} is absent (the shared sample data lives "
              "there); nothing to check", file=sys.stderr)  # fmt: skip
        return 2
    extra = ("--solver", a.solver) if a.solver else ()
    try:
        if a.workdir is not None:
            run = run_sample(a.workdir, a.shared, extra_track_args=extra)
        else:
            with tempfile.TemporaryDirectory(prefix="legmocap-sample-") as tmp:
                run = run_sample(Path(tmp), a.shared, extra_track_args=extra)
    except (FileNotFoundError, StageError) as exc:
        print(f"sample_pipeline: error: {exc}", file=sys.stderr)
        return 2
    print(format_report(run))
    if a.json:
        print(json.dumps(run.score))
    return 0 if all(ok for *_, ok in evaluate(run.score)) else 1


if __name__ == "__main__":
    sys.exit(main())
