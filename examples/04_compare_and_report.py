"""Compare the tracked angles with the simulator's truth and write the HTML report.

    python examples/04_compare_and_report.py OUT

Needs OUT/result.h5 (03) and the truth of OUT/simulated/ (01). Writes OUT/compare/
(compare.json, compare.csv: RMS, mean and SD of the difference, peak difference, r per
angle over the movement cycle) and OUT/report.html with its figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from legmocap.pipeline.compare import compare_result
from legmocap.pipeline.report import make_report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="output folder of examples 01 to 03")
    args = parser.parse_args()
    result, truth = args.out / "result.h5", args.out / "simulated" / "truth" / "flex90.npz"
    for path, example in (
        (truth, "01_simulate_and_inspect.py"),
        (result, "03_track_and_export.py"),
    ):
        if not path.exists():
            sys.exit(f"{path} is missing; run examples/{example} {args.out} first")

    run = compare_result(result, truth, args.out / "compare")
    c = run.comparison
    print(f"{run.trial} against the truth, cycle {c.cycle_s[0]:.2f}-{c.cycle_s[1]:.2f} s:")
    for name in c.angles:
        s = c.stats[name]
        print(f"  {name:<22} RMS {s.rms:5.2f} deg  mean {s.mean_diff:+5.2f} deg  r {s.r:.3f}")

    report = make_report(result, args.out / "report.html", reference_path=truth)
    print(f"wrote {args.out / 'compare'}/ and {report}")


if __name__ == "__main__":
    main()
