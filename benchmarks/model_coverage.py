"""How much of each segment's surface the sensor sees, and how much of that the model holds.

For a simulated trial (``track_accuracy.cached_case``), every few frames: the processed
cloud's points within ``--radius-mm`` of each true segment's surface (the simulated scan's
points of that segment, posed by the segment's true landmarks: the simulator's segment
ids, pelvis = trunk below the navel), and how many of those lie within the same radius of
the model's segment (its points at the scan pose, posed the same way). The gap is surface
the tracker cannot use: the thesis's oblique hip plane alone
(``hip_lateral_plane=false``) leaves most of the lateral hip, which a sensor at the
subject's side sees, to no segment (docs/tracking.md, "Measurements (session 16)"). The
model is built with each ``--model-set`` variant given.

Usage::

    .venv/bin/python benchmarks/model_coverage.py [--case abduction/medium] [--seed 0]
        [--level realistic] [--cache DIR] [--every 6] [--radius-mm 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
import track_accuracy as ta  # noqa: E402

from legmocap.config import ModelConfig  # noqa: E402
from legmocap.geometry.rotations import kabsch  # noqa: E402
from legmocap.models.articulated import SEGMENTS  # noqa: E402
from legmocap.simulate.body import build_body  # noqa: E402
from legmocap.simulate.effects import effects_preset  # noqa: E402
from legmocap.simulate.scan import simulate_scan  # noqa: E402


def coverage(case, scan, model, every: int, radius_m: float) -> list[tuple[int, list, list]]:
    """Per sampled frame: (index, cloud points on each true segment (4,), of those on the
    model's segment (4,))."""
    tl, ts = case.truth.landmark_dict, case.scan_landmarks_m
    ids, scan_pts = scan.truth.segment_ids, scan.points_m
    rows = []
    for i, cloud in case.clouds[::every]:
        seen, held = [], []
        for k, seg in enumerate(model.segments):
            names = [n for n in seg.landmarks_m if n in tl and n in ts]
            T = kabsch(np.stack([ts[n] for n in names]), np.stack([tl[n][i] for n in names]))
            true_surface = scan_pts[ids == k] @ T[:3, :3].T + T[:3, 3]
            d, _ = cKDTree(true_surface).query(cloud.points_m, distance_upper_bound=radius_m)
            on_true = cloud.points_m[np.isfinite(d)]
            W = T @ seg.T_scan_segment
            model_surface = seg.points_m @ W[:3, :3].T + W[:3, 3]
            dm, _ = cKDTree(model_surface).query(on_true, distance_upper_bound=radius_m)
            seen.append(len(on_true))
            held.append(int(np.isfinite(dm).sum()))
        rows.append((i, seen, held))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="abduction/medium", metavar="MOTION/SIZE")
    ap.add_argument("--level", default="realistic")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--every", type=int, default=6, help="every n-th frame")
    ap.add_argument("--radius-mm", type=float, default=8.0)
    ap.add_argument(
        "--model-set", action="append", default=["hip_lateral_plane=false",
                                                 "hip_lateral_plane=true"],
        metavar="KEY=VALUE", help="model variants (one [model] option each)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    motion, size = args.case.split("/")
    case = ta.cached_case(args.cache, motion, size, args.level, duration_s=None, seed=args.seed)
    scan = simulate_scan(build_body(size), effects_preset(args.level), seed=args.seed)
    print(f"{case.name}: of the cloud points within {args.radius_mm:g} mm of each true "
          f"segment's surface ({', '.join(SEGMENTS)}), those on the model's / all")  # fmt: skip
    for variant in args.model_set:
        config = dataclasses.replace(ta.MODEL_CONFIG, **ta.overrides(ModelConfig, [variant]))
        _, model = ta.scan_model(build_body(size), size, effects_preset(args.level),
                                 args.seed, config)  # fmt: skip
        sizes = " ".join(f"{s.name} {len(s.points_m)}" for s in model.segments)
        print(f"\n{variant} (model points: {sizes})")
        print("  frame  " + "  ".join(f"{s:>14}" for s in SEGMENTS))
        for i, seen, held in coverage(case, scan, model, args.every, 1e-3 * args.radius_mm):
            cells = (f"{h:6d} / {s:5d}" for s, h in zip(seen, held, strict=True))
            print(f"  {i:5d}  " + "  ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
