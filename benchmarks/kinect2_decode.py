"""Kinect v2 depth decoding speed: decoded frames per second (target >= 30).

Synthesises a raw frame (a sphere in front of a tilted wall, with noise) with the forward
model of ``legmocap.capture.kinect2.synthetic`` and decodes it repeatedly with each
backend and filter setting; with ``--workers N`` also through a pool of N processes.

    .venv/bin/python benchmarks/kinect2_decode.py [--seconds 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from legmocap.capture.kinect2 import synthetic as S
from legmocap.capture.kinect2.decoder import DecoderParams, DepthDecoder, sensor_intrinsics

PARAMS = S.EXAMPLE_DEPTH_PARAMS
_WORKER: DepthDecoder | None = None


def make_frame() -> tuple[bytes, np.ndarray]:
    p0 = S.synthetic_p0_tables(0)
    cam = sensor_intrinsics(PARAMS)
    sphere = S.sphere_depth(cam, [100.0, 0.0, 1500.0], 300.0)
    truth = np.where(sphere > 0, sphere, S.plane_depth(cam, [0.2, -0.1, 1.0], 3000.0))
    raw = S.encode_raw_frame(truth, PARAMS, p0, noise_counts=6.0, rng=np.random.default_rng(0))
    return raw, p0


def rate(decoder: DepthDecoder, raw: bytes, seconds: float) -> tuple[float, float]:
    """(frames per second of wall time, CPU milliseconds per frame)."""
    decoder.decode(raw)  # warm-up (numba compile / cache load)
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        decoder.decode(raw)
        n += 1
    return n / (time.perf_counter() - t0), (time.process_time() - c0) / n * 1000


def _init(p0: np.ndarray, threads: int) -> None:
    global _WORKER
    import numba

    numba.set_num_threads(threads)
    _WORKER = DepthDecoder(PARAMS, p0, backend="numba")
    _WORKER.decode(bytes(2_984_960))


def _decode(raw: bytes) -> int:
    depth, _ = _WORKER.decode(raw)
    return int((depth > 0).sum())


def pool_rate(raw: bytes, p0: np.ndarray, workers: int, seconds: float) -> float:
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(workers, ctx, initializer=_init, initargs=(p0, 1)) as pool:
        list(pool.map(_decode, [raw] * workers * 2))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            list(pool.map(_decode, [raw] * workers * 4))
            n += workers * 4
        return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="timing per row")
    ap.add_argument("--workers", type=int, default=0, help="also time a process pool")
    args = ap.parse_args()
    raw, p0 = make_frame()
    rows = []
    for backend in ("numba", "numpy"):
        for label, params in (
            ("bilateral + edge", DecoderParams()),
            ("none", DecoderParams(bilateral_filter=False, edge_aware_filter=False)),
        ):
            dec = DepthDecoder(PARAMS, p0, params, backend=backend)
            rows.append((backend, label, rate(dec, raw, args.seconds)))
    if args.workers:
        fps = pool_rate(raw, p0, args.workers, args.seconds)
        rows.append((f"numba x{args.workers} processes", "bilateral + edge", (fps, float("nan"))))
    load = os.getloadavg()[0]
    print(f"Kinect v2 depth decode, 512 x 424, {os.cpu_count()} CPUs, load average {load:.1f}")
    print(f"{'backend':26} {'filters':18} {'frames/s':>9} {'cpu ms/frame':>13} {'>= 30':>6}")
    for backend, label, (fps, cpu_ms) in rows:
        print(
            f"{backend:26} {label:18} {fps:9.1f} {cpu_ms:13.1f} {'yes' if fps >= 30 else 'no':>6}"
        )
    print("frames/s is wall time (shared machine); cpu ms/frame sums all decoder threads.")


if __name__ == "__main__":
    main()
