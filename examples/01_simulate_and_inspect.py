"""Simulate a Kinect v2 session of the thesis movement and look at what was recorded.

    python examples/01_simulate_and_inspect.py OUT [--fps 15]

Writes OUT/simulated/ (session.h5 with a background and the trial ``flex90``, the static
scan ``scan.ply`` with its landmarks ``scan.pp``, the ground truth ``truth/*.npz``) and
OUT/depth_peak.png, the depth image at the peak of the movement. Next: 02_build_model.py.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from legmocap.config import Config
from legmocap.formats.session import open_session
from legmocap.formats.sim_truth import read_trial_truth
from legmocap.pipeline.info import describe_file
from legmocap.pipeline.simulate import SimulationRequest, simulate_session


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="output folder (created)")
    parser.add_argument("--fps", type=float, default=30.0, choices=(15.0, 30.0))
    args = parser.parse_args()

    request = SimulationRequest(motions=("flex90",), level="realistic", fps=args.fps, seed=0)
    sim = simulate_session(args.out / "simulated", request, Config())
    print(describe_file(sim.session))
    print(describe_file(sim.scan_ply))

    # the truth: angles (deg) from the true landmarks, at every simulated frame time
    truth = read_trial_truth(sim.out_dir / "truth" / "flex90.npz")
    knee = truth.angles_deg[:, truth.angle_names.index("knee_flexion")]
    peak = int(np.argmax(knee))
    t_peak = truth.times_s[peak]
    print(f"true knee flexion {knee.min():.1f}..{knee.max():.1f} deg, peak at {t_peak:.2f} s")

    # the recorded depth image nearest the peak (0 = no reading)
    with open_session(sim.session) as session:
        rec = session.trials["flex90"]
        i = int(np.argmin(np.abs(rec.times_s - truth.times_s[peak])))
        depth_mm = rec.depth(i).astype(float)
        scale = session.intrinsics.depth_scale / 1000.0
    depth_mm[depth_mm == 0] = np.nan
    fig = Figure(figsize=(6, 4.5), layout="constrained")
    ax = fig.subplots()
    im = ax.imshow(depth_mm / scale, cmap="viridis")
    fig.colorbar(im, ax=ax, label="depth (mm)")
    ax.set_title(f"flex90, frame {i} ({rec.times_s[i]:.2f} s); white: no reading")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    fig.savefig(args.out / "depth_peak.png", dpi=100)
    print(f"wrote {args.out / 'simulated'}/ and {args.out / 'depth_peak.png'}")


if __name__ == "__main__":
    main()
