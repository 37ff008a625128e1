"""Build the subject's articulated leg model from the simulated scan and picture it.

    python examples/02_build_model.py OUT

Needs OUT/simulated/ from 01_simulate_and_inspect.py. Writes OUT/model.h5 and
OUT/model.png, and prints how far the model's joint centres (Harrington et al. 2007 from
the placed landmarks, epicondyle and malleolus midpoints) are from the simulator's true
ones. Next: 03_track_and_export.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from legmocap.analysis.model_plot import plot_model
from legmocap.config import Config
from legmocap.formats.model_file import describe, read_model
from legmocap.formats.sim_truth import read_scan_truth
from legmocap.geometry.rotations import transform_points
from legmocap.pipeline.model_build import build_model_file


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="output folder of 01_simulate_and_inspect.py")
    args = parser.parse_args()
    sim = args.out / "simulated"
    if not (sim / "scan.ply").exists():
        sys.exit(f"{sim}: no scan.ply; run examples/01_simulate_and_inspect.py {args.out} first")

    model_path = build_model_file(
        sim / "scan.ply", sim / "scan.pp", args.out / "model.h5", Config()
    )
    print(describe(model_path))
    model = read_model(model_path)
    plot_model(model, args.out / "model.png")

    # joint centres of the model (scan frame) against the truth of the simulated scan
    truth = read_scan_truth(sim / "truth" / "scan.npz")
    for seg in model.segments:
        for name, x_segment in seg.landmarks_m.items():
            if name in truth.joint_centres_m:
                x_scan = transform_points(seg.T_scan_segment, x_segment[None])[0]
                error_mm = 1000 * np.linalg.norm(x_scan - truth.joint_centres_m[name])
                print(f"{name} of the {seg.name}: {error_mm:.1f} mm from the true centre")
    print(f"wrote {model_path} and {args.out / 'model.png'}")


if __name__ == "__main__":
    main()
