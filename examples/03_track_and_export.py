"""Track the simulated trial with the model and export it for OpenSim and AnyBody.

    python examples/03_track_and_export.py OUT

Needs OUT/simulated/ (01) and OUT/model.h5 (02). Writes OUT/result.h5 and OUT/export/
(<trial>.trc markers, <trial>.mot coordinates of model.osim, <trial>_angles.csv, anybody/).
Next: 04_compare_and_report.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from legmocap.config import Config
from legmocap.formats.angles_csv import read_angles_csv
from legmocap.formats.result_file import describe
from legmocap.pipeline.export import export_result
from legmocap.pipeline.track import track_session


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="output folder of examples 01 and 02")
    args = parser.parse_args()
    session, model = args.out / "simulated" / "session.h5", args.out / "model.h5"
    for path, example in ((session, "01_simulate_and_inspect.py"), (model, "02_build_model.py")):
        if not path.exists():
            sys.exit(f"{path} is missing; run examples/{example} {args.out} first")

    config = Config()
    result = track_session(session, model, args.out / "result.h5", config)
    print(describe(result))

    written = export_result(result, args.out / "export", config)
    for path in written:
        if path.parent == args.out / "export":
            print(f"  {path}")
    n_anybody = sum(1 for p in written if p.parent.name == "anybody")
    print(f"  {args.out / 'export' / 'anybody'}/ ({n_anybody} files for AnyBody)")
    times_s, angles_deg = read_angles_csv(args.out / "export" / "flex90_angles.csv")
    knee = angles_deg["knee_flexion"]
    print(f"tracked knee flexion {knee.min():.1f}..{knee.max():.1f} deg over {len(times_s)} frames")


if __name__ == "__main__":
    main()
